//! The 3DMatch-layout loader on the real SUN3D fragment. Reads `data/samples/`
//! (sun3d-office-fragment).

use anchorreg_rgbd::loaders::threedmatch;
use anchorreg_rgbd::preprocess::{ColorFilter, PreprocessConfig, center_crop_resize, preprocess};
use approx::assert_relative_eq;

use crate::common;

#[test]
fn sun3d_frames_load_with_intrinsics_and_poses() {
    let seq = threedmatch::open(&common::sun3d_dir()).unwrap();
    assert_eq!(seq.len(), 50);
    assert_eq!(seq.name(), "sun3d-office-fragment");
    assert_eq!(seq.entries()[0].frame_id, 3160);
    assert_eq!(seq.entries()[49].name, "frame-003209");
    let cam = seq.camera();
    assert_eq!((cam.width, cam.height), (640, 480));
    assert_relative_eq!(cam.fx, 570.342205, epsilon = 1e-6);
    assert_relative_eq!(cam.cx, 320.0);
    assert_eq!(seq.position_of(3170), Some(10));

    let f = seq.load(0).unwrap();
    assert_eq!(f.color.len(), 3 * 640 * 480);
    assert_eq!(f.depth.len(), 640 * 480);
    let valid = f.depth.iter().filter(|&&d| d > 0.0).count();
    assert!(valid > 640 * 480 / 2, "{valid} valid depths");
    assert!(
        f.depth
            .iter()
            .all(|&d| d == 0.0 || (0.2..20.0).contains(&d))
    );
    let pose = f.pose.unwrap();
    assert_relative_eq!(pose.translation.x, -3.537549, epsilon = 1e-9);
    assert_eq!(f.timestamp, 3160.0);
    assert!(seq.load(50).is_err());
}

#[test]
fn sun3d_ground_truth_explains_depth() {
    let seq = threedmatch::open(&common::sun3d_dir()).unwrap();
    for (i, j) in [(0, 20), (25, 49)] {
        let pair = seq.load_pair(i, j).unwrap();
        let t_ij = pair.ground_truth().unwrap();
        common::assert_pose_explains_depth(&pair.source, &pair.target, &t_ij);
    }
}

#[test]
fn sun3d_ground_truth_explains_depth_after_preprocessing() {
    // The crop/resize intrinsics must keep the geometry consistent at network size.
    let seq = threedmatch::open(&common::sun3d_dir()).unwrap();
    let pair = seq.load_pair(0, 20).unwrap();
    let t_ij = pair.ground_truth().unwrap();
    for size in [128, 256] {
        let cfg = PreprocessConfig::new(size).with_depth_range(0.1, 6.0);
        let a = preprocess(&pair.source, &cfg).unwrap();
        let b = preprocess(&pair.target, &cfg).unwrap();
        assert_eq!(a.camera.width, size);
        assert_relative_eq!(
            a.camera.fx,
            570.342205 * f64::from(size) / 480.0,
            epsilon = 1e-9
        );
        let (good, n) = common::reprojection_median(&a, &b, &t_ij, 1);
        assert!(
            n > 1000 && good < 0.05,
            "size {size}: median {good} over {n}"
        );
    }
}

#[test]
fn preprocessed_colour_matches_a_direct_crop() {
    // Cropping to 480x480 without resizing must be a plain copy of the centre columns.
    let seq = threedmatch::open(&common::sun3d_dir()).unwrap();
    let f = seq.load(3).unwrap();
    let c = center_crop_resize(&f, 480, ColorFilter::Bilinear).unwrap();
    for v in [0usize, 100, 479] {
        for u in [0usize, 240, 479] {
            let src = 3 * (v * 640 + u + 80);
            assert_eq!(
                &c.color[3 * (v * 480 + u)..3 * (v * 480 + u) + 3],
                &f.color[src..src + 3]
            );
            assert_eq!(c.depth[v * 480 + u], f.depth[v * 640 + u + 80]);
        }
    }
    assert_relative_eq!(c.camera.cx, 240.0);
}

#[test]
fn clip_loading_keeps_order() {
    let seq = threedmatch::open(&common::sun3d_dir()).unwrap();
    let clip = seq.load_clip(&[0, 20, 40]).unwrap();
    let names: Vec<&str> = clip.frames.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["frame-003160", "frame-003180", "frame-003200"]);
}

#[test]
fn scene_with_sequences_and_scene_level_intrinsics() {
    // The 3DMatch zip layout: camera-intrinsics.txt at scene level, frames in seq-XX.
    let src = common::sun3d_dir();
    let scene = common::temp_dir("scene").join("sun3d-office");
    for (seq, frames) in [("seq-01", 3160..3163), ("seq-02", 3170..3172)] {
        std::fs::create_dir_all(scene.join(seq)).unwrap();
        for k in frames {
            for kind in ["color.png", "depth.png", "pose.txt"] {
                let name = format!("frame-{k:06}.{kind}");
                std::fs::copy(src.join(&name), scene.join(seq).join(&name)).unwrap();
            }
        }
    }
    std::fs::copy(
        src.join("camera-intrinsics.txt"),
        scene.join("camera-intrinsics.txt"),
    )
    .unwrap();
    let seqs = threedmatch::open_scene(&scene).unwrap();
    let names: Vec<&str> = seqs.iter().map(|s| s.name()).collect();
    assert_eq!(names, ["sun3d-office/seq-01", "sun3d-office/seq-02"]);
    assert_eq!((seqs[0].len(), seqs[1].len()), (3, 2));
    assert_eq!(seqs[1].entries()[0].frame_id, 3170);
    assert!(seqs[1].load(1).is_ok());
    std::fs::remove_dir_all(scene.parent().unwrap()).ok();
}
