//! Bad input gives a typed error naming the file, never a panic: fixtures are written to
//! temp dirs, most from a copy of the real SUN3D frames (reads `data/samples/`,
//! sun3d-office-fragment).

use std::path::{Path, PathBuf};

use anchorreg_rgbd::RgbdError;
use anchorreg_rgbd::loaders::tum::{self, TumIntrinsics, TumOptions};
use anchorreg_rgbd::loaders::{scannet, threedmatch};

use crate::common;

/// A 3DMatch-layout copy of the first `n` SUN3D frames.
fn sun3d_copy(tag: &str, n: usize) -> PathBuf {
    let src = common::sun3d_dir();
    let dst = common::temp_dir(tag);
    std::fs::copy(
        src.join("camera-intrinsics.txt"),
        dst.join("camera-intrinsics.txt"),
    )
    .unwrap();
    for k in 3160..3160 + n {
        for kind in ["color.png", "depth.png", "pose.txt"] {
            let name = format!("frame-{k:06}.{kind}");
            std::fs::copy(src.join(&name), dst.join(&name)).unwrap();
        }
    }
    dst
}

fn names_file(err: &RgbdError, file: &Path) -> bool {
    let path = match err {
        RgbdError::Io { path, .. }
        | RgbdError::BadImage { path, .. }
        | RgbdError::Parse { path, .. }
        | RgbdError::SizeMismatch { path, .. }
        | RgbdError::EmptySequence { path } => path,
        _ => return false,
    };
    path == file && err.to_string().contains(&*file.to_string_lossy())
}

#[test]
fn missing_images() {
    let dir = sun3d_copy("missing", 3);
    // Listing names a missing depth or colour image of a frame.
    let depth = dir.join("frame-003161.depth.png");
    std::fs::rename(&depth, dir.join("moved")).unwrap();
    let err = threedmatch::open(&dir).unwrap_err();
    assert!(
        matches!(err, RgbdError::Io { .. }) && names_file(&err, &depth),
        "{err}"
    );
    std::fs::rename(dir.join("moved"), &depth).unwrap();
    let color = dir.join("frame-003162.color.png");
    std::fs::rename(&color, dir.join("moved")).unwrap();
    let err = threedmatch::open(&dir).unwrap_err();
    assert!(
        matches!(err, RgbdError::Io { .. }) && names_file(&err, &color),
        "{err}"
    );
    std::fs::rename(dir.join("moved"), &color).unwrap();
    // A file deleted after listing is named when the frame is loaded.
    let seq = threedmatch::open(&dir).unwrap();
    std::fs::remove_file(&depth).unwrap();
    let err = seq.load(1).unwrap_err();
    assert!(
        matches!(err, RgbdError::Io { .. }) && names_file(&err, &depth),
        "{err}"
    );
    assert!(seq.load(0).is_ok());
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn corrupt_images() {
    let dir = sun3d_copy("corrupt", 2);
    // Truncated PNG: a valid header, missing data.
    let color = dir.join("frame-003160.color.png");
    let bytes = std::fs::read(&color).unwrap();
    std::fs::write(&color, &bytes[..bytes.len() / 3]).unwrap();
    // Not an image at all.
    let depth = dir.join("frame-003161.depth.png");
    std::fs::write(&depth, b"this is not a png").unwrap();
    let seq = threedmatch::open(&dir).unwrap();
    let err = seq.load(0).unwrap_err();
    assert!(
        matches!(err, RgbdError::BadImage { .. }) && names_file(&err, &color),
        "{err}"
    );
    let err = seq.load(1).unwrap_err();
    assert!(
        matches!(err, RgbdError::BadImage { .. }) && names_file(&err, &depth),
        "{err}"
    );
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn eight_bit_depth() {
    let dir = sun3d_copy("depth8", 1);
    let depth = dir.join("frame-003160.depth.png");
    image::save_buffer(
        &depth,
        &vec![100u8; 640 * 480],
        640,
        480,
        image::ExtendedColorType::L8,
    )
    .unwrap();
    let err = threedmatch::open(&dir).unwrap().load(0).unwrap_err();
    assert!(
        matches!(err, RgbdError::BadImage { .. }) && names_file(&err, &depth),
        "{err}"
    );
    assert!(err.to_string().contains("8-bit"), "{err}");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn colour_and_depth_sizes_differ() {
    let dir = sun3d_copy("size", 2);
    let color = dir.join("frame-003161.color.png");
    image::save_buffer(
        &color,
        &vec![7u8; 3 * 320 * 240],
        320,
        240,
        image::ExtendedColorType::Rgb8,
    )
    .unwrap();
    let seq = threedmatch::open(&dir).unwrap();
    match seq.load(1) {
        Err(RgbdError::SizeMismatch {
            path,
            expected,
            found,
        }) => {
            assert_eq!(path, color);
            assert_eq!((expected, found), ((640, 480), (320, 240)));
        }
        other => panic!("expected SizeMismatch, got {other:?}"),
    }
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn malformed_pose_and_intrinsics() {
    let dir = sun3d_copy("pose", 2);
    let pose = dir.join("frame-003161.pose.txt");
    std::fs::write(&pose, "1 0 0 0\n0 1 0 0\n0 0 one 0\n0 0 0 1\n").unwrap();
    let err = threedmatch::open(&dir).unwrap_err();
    assert!(
        matches!(err, RgbdError::Parse { line: 3, .. }) && names_file(&err, &pose),
        "{err}"
    );

    std::fs::write(&pose, "1 0 0 0\n0 1 0 0\n").unwrap();
    let err = threedmatch::open(&dir).unwrap_err();
    assert!(
        matches!(err, RgbdError::Parse { .. }) && names_file(&err, &pose),
        "{err}"
    );

    std::fs::write(&pose, [0xff, 0xfe, 0x00]).unwrap();
    let err = threedmatch::open(&dir).unwrap_err();
    assert!(
        matches!(err, RgbdError::Parse { .. }) && names_file(&err, &pose),
        "{err}"
    );

    std::fs::copy(dir.join("frame-003160.pose.txt"), &pose).unwrap();
    let k = dir.join("camera-intrinsics.txt");
    std::fs::write(&k, "570 0 320\n0 570\n").unwrap();
    let err = threedmatch::open(&dir).unwrap_err();
    assert!(
        matches!(err, RgbdError::Parse { .. }) && names_file(&err, &k),
        "{err}"
    );
    std::fs::write(&k, "0 0 320\n0 570 240\n0 0 1\n").unwrap();
    let err = threedmatch::open(&dir).unwrap_err();
    assert!(
        matches!(err, RgbdError::Parse { .. }) && names_file(&err, &k),
        "{err}"
    );
    std::fs::remove_file(&k).unwrap();
    let err = threedmatch::open(&dir).unwrap_err();
    assert!(matches!(err, RgbdError::Io { .. }), "{err}");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn empty_sequences() {
    let dir = common::temp_dir("empty");
    std::fs::write(
        dir.join("camera-intrinsics.txt"),
        "570 0 320\n0 570 240\n0 0 1\n",
    )
    .unwrap();
    let err = threedmatch::open(&dir).unwrap_err();
    assert!(
        matches!(err, RgbdError::EmptySequence { .. }) && names_file(&err, &dir),
        "{err}"
    );

    // Every pose invalid: nothing left after dropping them.
    let scan = common::temp_dir("empty-scannet");
    for sub in ["color", "depth", "pose", "intrinsic"] {
        std::fs::create_dir_all(scan.join(sub)).unwrap();
    }
    let k4 = "577 0 320 0\n0 577 240 0\n0 0 1 0\n0 0 0 1\n";
    std::fs::write(scan.join("intrinsic/intrinsic_color.txt"), k4).unwrap();
    std::fs::write(scan.join("intrinsic/intrinsic_depth.txt"), k4).unwrap();
    std::fs::write(scan.join("color/0.jpg"), b"x").unwrap();
    std::fs::write(scan.join("depth/0.png"), b"x").unwrap();
    std::fs::write(scan.join("pose/0.txt"), "-inf -inf -inf -inf\n".repeat(4)).unwrap();
    let err = scannet::open(&scan).unwrap_err();
    assert!(matches!(err, RgbdError::EmptySequence { .. }), "{err}");
    // A colour image without depth is named.
    std::fs::write(scan.join("color/5.jpg"), b"x").unwrap();
    let err = scannet::open(&scan).unwrap_err();
    assert!(
        matches!(err, RgbdError::Io { .. }) && names_file(&err, &scan.join("depth/5.png")),
        "{err}"
    );
    // A missing pose file is named.
    std::fs::write(scan.join("depth/5.png"), b"x").unwrap();
    let err = scannet::open(&scan).unwrap_err();
    assert!(
        matches!(err, RgbdError::Io { .. }) && names_file(&err, &scan.join("pose/5.txt")),
        "{err}"
    );

    // TUM lists with only comments.
    let tum_dir = common::temp_dir("empty-tum");
    std::fs::write(tum_dir.join("rgb.txt"), "# nothing\n").unwrap();
    std::fs::write(tum_dir.join("depth.txt"), "# nothing\n").unwrap();
    let err = tum::open(&tum_dir, &TumOptions::new(TumIntrinsics::Freiburg1)).unwrap_err();
    assert!(matches!(err, RgbdError::EmptySequence { .. }), "{err}");
    for d in [dir, scan, tum_dir] {
        std::fs::remove_dir_all(d).ok();
    }
}

#[test]
fn malformed_tum_files() {
    let dir = common::temp_dir("tum-bad");
    let rgb = dir.join("rgb.txt");
    std::fs::write(&rgb, "# ok\n1.0 rgb/1.png\n1.x rgb/2.png\n").unwrap();
    std::fs::write(dir.join("depth.txt"), "1.0 depth/1.png\n").unwrap();
    let opts = TumOptions::new(TumIntrinsics::Freiburg1);
    let err = tum::open(&dir, &opts).unwrap_err();
    assert!(
        matches!(err, RgbdError::Parse { line: 3, .. }) && names_file(&err, &rgb),
        "{err}"
    );

    std::fs::write(&rgb, "1.0 rgb/1.png\n").unwrap();
    let gt = dir.join("groundtruth.txt");
    std::fs::write(&gt, "1.0 0 0 0 0 0 0\n").unwrap();
    let err = tum::open(&dir, &opts).unwrap_err();
    assert!(
        matches!(err, RgbdError::Parse { line: 1, .. }) && names_file(&err, &gt),
        "{err}"
    );

    // Missing list.
    std::fs::remove_file(&rgb).unwrap();
    let err = tum::open(&dir, &opts).unwrap_err();
    assert!(
        matches!(err, RgbdError::Io { .. }) && names_file(&err, &rgb),
        "{err}"
    );

    // Missing user intrinsics file.
    let missing = dir.join("nope.txt");
    let err = tum::open(&dir, &TumOptions::new(TumIntrinsics::File(missing.clone()))).unwrap_err();
    assert!(
        matches!(err, RgbdError::Io { .. }) && names_file(&err, &missing),
        "{err}"
    );

    let mut bad = opts.clone();
    bad.max_difference = f64::NAN;
    assert!(matches!(
        tum::open(&dir, &bad),
        Err(RgbdError::InvalidArgument { .. })
    ));
    std::fs::remove_dir_all(dir).ok();
}
