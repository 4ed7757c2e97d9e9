//! `.log` trajectories (Redwood / Open3D camera trajectories, 3DMatch `gt.log`):
//! `parse_log`, then `trajectory_from_log` and `pairs_from_gt_log` on what it accepts.
//! None may panic. Accepted blocks must be rigid (so both conversions succeed, except
//! `pairs_from_gt_log` on negative metadata), and `format_log` of them must read back
//! to the same ids and, to its eight decimals, the same matrices.

#![no_main]

use std::path::Path;

use anchorreg_rgbd::loaders::logfile::{
    LogEntry, ROTATION_TOLERANCE, format_log, log_from_trajectory, pairs_from_gt_log,
    parse_log, trajectory_from_log,
};
use libfuzzer_sys::fuzz_target;
use nalgebra::Matrix3;

/// Whether a block is far enough inside the rotation tolerance that rounding to eight
/// decimals (at most `5e-9` per entry) cannot push it out.
fn well_inside(entry: &LogEntry) -> bool {
    let r: Matrix3<f64> = entry.matrix.fixed_view::<3, 3>(0, 0).into_owned();
    let orthogonality = (r.transpose() * r - Matrix3::identity()).norm();
    let det = r.determinant();
    orthogonality < 0.5 * ROTATION_TOLERANCE && (det - 1.0).abs() < 0.5 * ROTATION_TOLERANCE
}

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let path = Path::new("fuzz.log");

    let Ok(entries) = parse_log(&text, path) else {
        return;
    };
    let poses = trajectory_from_log(&entries)
        .unwrap_or_else(|e| panic!("parse_log accepted a block that is not rigid: {e}"));
    assert_eq!(poses.len(), entries.len());
    for pose in &poses {
        let r = pose.rotation.matrix();
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-9);
        assert!(pose.translation.iter().all(|v| v.is_finite()));
    }
    let negative = entries.iter().any(|e| e.ids.iter().any(|&id| id < 0));
    match pairs_from_gt_log(&entries) {
        Ok(pairs) => {
            assert!(!negative);
            assert_eq!(pairs.len(), entries.len());
            for p in &pairs {
                assert!(p.t_ij.translation.iter().all(|v| v.is_finite()));
            }
        }
        Err(e) => assert!(negative, "pairs_from_gt_log failed on rigid blocks: {e}"),
    }

    // Writing the poses back as a trajectory must read again.
    let rewritten = format_log(&log_from_trajectory(&poses));
    let again = parse_log(&rewritten, path)
        .unwrap_or_else(|e| panic!("log_from_trajectory output does not read back: {e}"));
    assert_eq!(again.len(), poses.len());

    if entries.iter().all(well_inside) {
        let written = format_log(&entries);
        let back = parse_log(&written, path)
            .unwrap_or_else(|e| panic!("format_log output does not read back: {e}\n{written}"));
        assert_eq!(back.len(), entries.len());
        for (a, b) in entries.iter().zip(&back) {
            assert_eq!(a.ids, b.ids);
            for (x, y) in a.matrix.iter().zip(b.matrix.iter()) {
                assert!((x - y).abs() <= 1e-8 + 1e-15 * x.abs(), "{x} became {y}");
            }
        }
    }
});
