//! Feeds arbitrary bytes to every text parser of the RGB-D loaders (pose and intrinsics
//! matrices, TUM file lists and trajectories, pair lists). None may panic, and whatever
//! they accept must satisfy the invariants the loaders rely on.

#![no_main]

use std::path::Path;

use anchorreg_rgbd::loaders::text::{
    parse_intrinsics3, parse_intrinsics4, parse_intrinsics_user, parse_pose, parse_tum_list,
    parse_tum_trajectory,
};
use anchorreg_rgbd::sampling::parse_pair_list;
use libfuzzer_sys::fuzz_target;
use nalgebra::Matrix3;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let path = Path::new("fuzz-input.txt");

    if let Ok(Some(pose)) = parse_pose(&text, path) {
        let r = pose.rotation.matrix();
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-9);
        assert!(pose.translation.iter().all(|v| v.is_finite()));
    }
    for parsed in [
        parse_intrinsics3(&text, path),
        parse_intrinsics4(&text, path),
        parse_intrinsics_user(&text, path),
    ] {
        if let Ok(k) = parsed {
            assert!(k.fx > 0.0 && k.fy > 0.0 && k.cx.is_finite() && k.cy.is_finite());
        }
    }
    if let Ok(rows) = parse_tum_list(&text, path) {
        assert!(rows.iter().all(|r| r.timestamp.is_finite() && !r.file.is_empty()));
    }
    if let Ok(rows) = parse_tum_trajectory(&text, path) {
        for (t, pose) in rows {
            assert!(t.is_finite());
            let r = pose.rotation.matrix();
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-6);
        }
    }
    let _ = parse_pair_list(&text, path);
});
