//! Pose files: the 4x4 camera-to-world matrices of 3DMatch `frame-*.pose.txt` and ScanNet
//! `pose/N.txt` (`parse_pose`, `parse_matrix4`) and TUM `groundtruth.txt` trajectories
//! (the loaders' `parse_tum_trajectory` and the geometry crate's). None may panic;
//! accepted poses must be rigid (orthonormal rotation with det +1, finite translation),
//! and a pose written back as a 4x4 matrix, or a trajectory written back in TUM form,
//! must read again.

#![no_main]

use std::path::Path;

use anchorreg_geometry::Se3;
use anchorreg_geometry::quaternion::{self, format_tum_trajectory};
use anchorreg_rgbd::loaders::text::{parse_matrix4, parse_pose, parse_tum_trajectory};
use libfuzzer_sys::fuzz_target;
use nalgebra::Matrix3;

fn check_rigid(pose: &Se3, what: &str) {
    let r = pose.rotation.matrix();
    assert!(r.iter().all(|v| v.is_finite()), "{what}: non-finite rotation {r}");
    assert!(
        (r.transpose() * r - Matrix3::identity()).norm() < 1e-6,
        "{what}: rotation not orthonormal {r}"
    );
    assert!((r.determinant() - 1.0).abs() < 1e-6, "{what}: det != 1 {r}");
    assert!(
        pose.translation.iter().all(|v| v.is_finite()),
        "{what}: non-finite translation"
    );
}

fn matrix_text(pose: &Se3) -> String {
    let m = pose.to_matrix4();
    let mut out = String::new();
    for row in 0..4 {
        for col in 0..4 {
            out.push_str(&format!("{:e} ", m[(row, col)]));
        }
        out.push('\n');
    }
    out
}

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let path = Path::new("fuzz.pose.txt");

    let _ = parse_matrix4(&text, path);
    if let Ok(Some(pose)) = parse_pose(&text, path) {
        check_rigid(&pose, "parse_pose");
        let written = matrix_text(&pose);
        let back = parse_pose(&written, path)
            .unwrap_or_else(|e| panic!("written pose does not read back: {e}\n{written}"))
            .expect("a finite pose reads back as finite");
        check_rigid(&back, "parse_pose round trip");
        let dr = (back.rotation.matrix() - pose.rotation.matrix()).norm();
        assert!(dr < 1e-9, "rotation changed by {dr} on a round trip");
        assert_eq!(back.translation, pose.translation);
    }

    if let Ok(rows) = parse_tum_trajectory(&text, path) {
        for (t, pose) in &rows {
            assert!(t.is_finite());
            check_rigid(pose, "loaders::text::parse_tum_trajectory");
        }
    }

    if let Ok(rows) = quaternion::parse_tum_trajectory(&text) {
        for p in &rows {
            assert!(p.timestamp.is_finite());
            check_rigid(&p.pose, "geometry::quaternion::parse_tum_trajectory");
        }
        let written = format_tum_trajectory(&rows);
        let back = quaternion::parse_tum_trajectory(&written)
            .unwrap_or_else(|e| panic!("written trajectory does not read back: {e}\n{written}"));
        assert_eq!(back.len(), rows.len());
    }
});
