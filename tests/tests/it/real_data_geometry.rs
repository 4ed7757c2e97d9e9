//! The data and geometry crates together on the real SUN3D fragment (the repository's
//! sample `data/samples/sun3d-office-fragment`): correspondences from the
//! ground-truth pose, Kabsch on their depth points, metrics and synchronization.

use std::path::PathBuf;

use anchorreg_geometry::Se3;
use anchorreg_geometry::kabsch::kabsch;
use anchorreg_geometry::metrics::pose_error;
use anchorreg_geometry::sync::{PairwisePose, SyncOptions, synchronize};
use anchorreg_rgbd::RgbdFrame;
use anchorreg_rgbd::loaders::threedmatch;
use nalgebra::Point3;

fn fragment() -> PathBuf {
    anchorreg_rgbd::samples::sample_dir(anchorreg_rgbd::samples::SUN3D_OFFICE_FRAGMENT)
}

/// Pixels of `source` whose depth point, moved by the true `T_ij`, lands on a pixel of
/// `target` with depth agreeing within 3 cm: their point pairs.
fn true_correspondences(
    source: &RgbdFrame,
    target: &RgbdFrame,
    t_ij: &Se3,
) -> (Vec<Point3<f64>>, Vec<Point3<f64>>) {
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    for v in (0..source.height()).step_by(8) {
        for u in (0..source.width()).step_by(8) {
            let z = f64::from(source.depth_at(u, v));
            if z <= 0.0 {
                continue;
            }
            let x = source.camera.backproject(u as f64, v as f64, z);
            let y = t_ij.transform_point(&x);
            let Some(px) = target.camera.project(&y) else {
                continue;
            };
            let (tu, tv) = (px.x.round(), px.y.round());
            if tu < 0.0 || tv < 0.0 || tu >= target.width() as f64 || tv >= target.height() as f64 {
                continue;
            }
            let zt = f64::from(target.depth_at(tu as usize, tv as usize));
            if zt > 0.0 && (zt - y.z).abs() < 0.03 {
                src.push(x);
                dst.push(target.camera.backproject(tu, tv, zt));
            }
        }
    }
    (src, dst)
}

#[test]
fn kabsch_on_depth_correspondences_recovers_the_ground_truth_pose() {
    let sequence = threedmatch::open(&fragment()).expect("the SUN3D fragment loads");
    let pair = sequence.load_pair(0, 20).unwrap();
    let truth = pair.ground_truth().unwrap();
    let (src, dst) = true_correspondences(&pair.source, &pair.target, &truth);
    assert!(src.len() > 500, "only {} correspondences", src.len());
    let estimate = kabsch(&src, &dst, &vec![1.0; src.len()]).unwrap().pose;
    let error = pose_error(&estimate, &truth).unwrap();
    // Pixel rounding and depth noise of a real sensor bound what Kabsch can recover.
    assert!(
        error.rotation_deg < 1.0 && error.translation_cm < 2.0,
        "{error:?}"
    );
    let identity = pose_error(&Se3::identity(), &truth).unwrap();
    assert!(error.translation_cm < identity.translation_cm / 5.0);
}

#[test]
fn synchronizing_kabsch_estimates_of_a_real_sequence_keeps_them_consistent() {
    let sequence = threedmatch::open(&fragment()).unwrap();
    let indices = [0usize, 10, 20, 30];
    let frames: Vec<RgbdFrame> = indices.iter().map(|&k| sequence.load(k).unwrap()).collect();
    let mut edges = Vec::new();
    for i in 0..frames.len() {
        for j in (i + 1)..frames.len() {
            let truth = Se3::relative(
                frames[i].pose.as_ref().unwrap(),
                frames[j].pose.as_ref().unwrap(),
            );
            let (src, dst) = true_correspondences(&frames[i], &frames[j], &truth);
            if src.len() < 100 {
                continue;
            }
            let t_ij = kabsch(&src, &dst, &vec![1.0; src.len()]).unwrap().pose;
            edges.push(PairwisePose {
                i,
                j,
                t_ij,
                confidence: src.len() as f64,
            });
        }
    }
    assert!(edges.len() >= 3);
    let poses = synchronize(frames.len(), &edges, &SyncOptions::default())
        .unwrap()
        .poses;
    let gauge = frames[0].pose.unwrap();
    for (k, frame) in frames.iter().enumerate() {
        // Synchronized poses put view 0 at the identity: inv(T_wc_0) T_wc_k.
        let truth = Se3::relative(&frame.pose.unwrap(), &gauge);
        let error = pose_error(&poses[k], &truth).unwrap();
        assert!(
            error.rotation_deg < 1.5 && error.translation_cm < 3.0,
            "view {k}: {error:?}"
        );
    }
}
