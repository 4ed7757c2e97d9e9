//! Helpers shared by the loader tests: paths of the shared real samples, unique temp
//! directories, and the depth reprojection check.
#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use anchorreg_geometry::Se3;
use anchorreg_rgbd::RgbdFrame;
use nalgebra::Point3;

/// The SUN3D fragment in the 3DMatch layout (the repository's `data/samples/`).
pub fn sun3d_dir() -> PathBuf {
    anchorreg_rgbd::samples::sample_dir(anchorreg_rgbd::samples::SUN3D_OFFICE_FRAGMENT)
}

/// The first 10 frames of TUM fr1/xyz (the repository's `data/samples/`).
pub fn tum_dir() -> PathBuf {
    anchorreg_rgbd::samples::sample_dir(anchorreg_rgbd::samples::TUM_FR1_XYZ_10)
}

/// A fresh, empty directory under the system temp dir, unique per process and call.
pub fn temp_dir(tag: &str) -> PathBuf {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, Ordering::SeqCst);
    let dir = std::env::temp_dir().join(format!("anchorreg-rgbd-{tag}-{}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Median `|z_pred - z_j|` over frame `i`'s valid pixels (every `step`-th), where
/// `z_pred` is the depth of the back-projected pixel moved by `t_ij` (camera `i` into
/// camera `j`) and `z_j` frame `j`'s depth at the projected pixel; also the number of
/// points compared.
pub fn reprojection_median(i: &RgbdFrame, j: &RgbdFrame, t_ij: &Se3, step: usize) -> (f64, usize) {
    let mut residuals = Vec::new();
    for v in (0..i.height()).step_by(step) {
        for u in (0..i.width()).step_by(step) {
            let z = f64::from(i.depth_at(u, v));
            if z <= 0.0 {
                continue;
            }
            let p: Point3<f64> = t_ij.transform_point(&i.camera.backproject(u as f64, v as f64, z));
            let Some(px) = j.camera.project(&p) else {
                continue;
            };
            let (uj, vj) = (px.x.round(), px.y.round());
            if uj < 0.0 || vj < 0.0 || uj >= j.width() as f64 || vj >= j.height() as f64 {
                continue;
            }
            let zj = f64::from(j.depth_at(uj as usize, vj as usize));
            if zj > 0.0 {
                residuals.push((p.z - zj).abs());
            }
        }
    }
    if residuals.is_empty() {
        return (f64::INFINITY, 0);
    }
    residuals.sort_by(f64::total_cmp);
    (residuals[residuals.len() / 2], residuals.len())
}

/// Asserts the reprojection check: the ground-truth `T_ij` explains frame `j`'s depth
/// to a median under 5 cm, at least twice better than the inverted pose.
pub fn assert_pose_explains_depth(i: &RgbdFrame, j: &RgbdFrame, t_ij: &Se3) {
    let (good, n_good) = reprojection_median(i, j, t_ij, 4);
    let (bad, n_bad) = reprojection_median(i, j, &t_ij.inverse(), 4);
    eprintln!(
        "{} -> {}: median residual {good:.4} m over {n_good} points, inverted pose {bad:.4} m",
        i.name, j.name
    );
    assert!(n_good > 1000, "only {n_good} points overlap");
    assert!(good < 0.05, "median residual {good} m with T_ij");
    assert!(
        n_bad == 0 || bad >= 2.0 * good,
        "inverted pose residual {bad} m is not 2x worse than {good} m"
    );
}
