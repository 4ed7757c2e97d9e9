//! The TUM loader on the real fr1/xyz excerpt. Reads `data/samples/` (tum-fr1-xyz-10).

use anchorreg_rgbd::loaders::tum::{self, TumIntrinsics, TumOptions};
use approx::assert_relative_eq;

use crate::common;

fn fr1() -> TumOptions {
    TumOptions::new(TumIntrinsics::Freiburg1)
}

#[test]
fn tum_frames_associate_and_load() {
    let seq = tum::open(&common::tum_dir(), &fr1()).unwrap();
    assert_eq!(seq.len(), 10);
    let cam = seq.camera();
    assert_eq!((cam.width, cam.height), (640, 480));
    assert_relative_eq!(cam.fx, 517.3);
    assert_relative_eq!(cam.cy, 255.3);
    let e = &seq.entries()[0];
    assert_eq!(e.name, "1");
    assert!(e.depth_path.ends_with("depth/1.png"));
    assert_relative_eq!(e.timestamp, 1305031102.1658, epsilon = 1e-6);
    // Timestamps increase through the association.
    assert!(
        seq.entries()
            .windows(2)
            .all(|w| w[0].timestamp < w[1].timestamp)
    );

    let f = seq.load(0).unwrap();
    let valid: Vec<f32> = f.depth.iter().copied().filter(|&d| d > 0.0).collect();
    assert!(valid.len() > 640 * 480 / 2);
    // fr1/xyz looks at a desk about a metre away: depth / 5000 gives metres.
    let mean = valid.iter().sum::<f32>() / valid.len() as f32;
    assert!((0.5..3.0).contains(&mean), "mean depth {mean}");
    let pose = f.pose.unwrap();
    assert_relative_eq!(pose.translation.x, 1.3434, epsilon = 1e-9);
}

#[test]
fn tum_ground_truth_explains_depth() {
    let seq = tum::open(&common::tum_dir(), &fr1()).unwrap();
    let pair = seq.load_pair(0, 9).unwrap();
    let t_ij = pair.ground_truth().unwrap();
    common::assert_pose_explains_depth(&pair.source, &pair.target, &t_ij);
}

#[test]
fn tum_intrinsics_presets_and_user_file() {
    let dir = common::tum_dir();
    let ros = tum::open(&dir, &TumOptions::new(TumIntrinsics::RosDefault)).unwrap();
    assert_relative_eq!(ros.camera().cx, 319.5);
    let fr3 = tum::open(&dir, &TumOptions::new(TumIntrinsics::Freiburg3)).unwrap();
    assert_relative_eq!(fr3.camera().fy, 539.2);
    let fr2 = tum::open(&dir, &TumOptions::new(TumIntrinsics::Freiburg2)).unwrap();
    assert_relative_eq!(fr2.camera().cx, 325.1);

    let tmp = common::temp_dir("tum-intrinsics");
    let file = tmp.join("calib.txt");
    std::fs::write(&file, "# fx fy cx cy d0 d1 d2 d3 d4\n517.3 516.5 318.6 255.3 0.2624 -0.9531 -0.0054 0.0026 1.1633\n").unwrap();
    let user = tum::open(&dir, &TumOptions::new(TumIntrinsics::File(file))).unwrap();
    assert_eq!(*user.camera(), fr1_camera(&dir));
    std::fs::remove_dir_all(tmp).ok();
}

fn fr1_camera(dir: &std::path::Path) -> anchorreg_geometry::PinholeCamera {
    *tum::open(dir, &fr1()).unwrap().camera()
}

#[test]
fn tum_association_window_and_missing_ground_truth() {
    // A copy of the lists with the depth clock shifted: a 0.02 s window then finds no
    // pairs, and an equal offset restores them; without groundtruth.txt poses are None.
    let src = common::tum_dir();
    let tmp = common::temp_dir("tum-assoc");
    let shift = |text: &str, by: f64| -> String {
        text.lines()
            .map(|l| match l.split_once(' ') {
                Some((t, rest)) if !l.starts_with('#') => {
                    format!(
                        "{:.4} {}",
                        t.parse::<f64>().unwrap() + by,
                        src.join(rest).display()
                    )
                }
                _ => l.to_string(),
            })
            .collect::<Vec<_>>()
            .join("\n")
    };
    let rgb = std::fs::read_to_string(src.join("rgb.txt")).unwrap();
    let depth = std::fs::read_to_string(src.join("depth.txt")).unwrap();
    std::fs::write(tmp.join("rgb.txt"), shift(&rgb, 0.0)).unwrap();
    std::fs::write(tmp.join("depth.txt"), shift(&depth, 0.5)).unwrap();
    let err = tum::open(&tmp, &fr1()).unwrap_err();
    assert!(
        matches!(err, anchorreg_rgbd::RgbdError::EmptySequence { .. }),
        "{err}"
    );
    let mut opts = fr1();
    opts.offset = -0.5;
    let seq = tum::open(&tmp, &opts).unwrap();
    assert_eq!(seq.len(), 10);
    assert!(seq.entries().iter().all(|e| e.pose.is_none()));
    assert!(seq.load(3).unwrap().pose.is_none());
    std::fs::remove_dir_all(tmp).ok();
}
