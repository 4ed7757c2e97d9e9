//! The ScanNet loader on a fixture in ScanNet's SensReader layout written from the real
//! SUN3D frames (reads `data/samples/`, sun3d-office-fragment): colour re-rendered at
//! 1296x968 through its own intrinsics, depth kept at 640x480 with its own intrinsics.

use std::path::{Path, PathBuf};

use anchorreg_geometry::PinholeCamera;
use anchorreg_rgbd::RgbdError;
use anchorreg_rgbd::loaders::{scannet, threedmatch};
use anchorreg_rgbd::preprocess::{AxisMap, ColorFilter, resample_rgb};

use crate::common;

/// The fixture's colour camera: focal ratio and principal point chosen unlike a plain
/// 1296/640 scaling, so that a naive resize visibly misregisters.
fn color_camera() -> PinholeCamera {
    PinholeCamera::new(1130.0, 1125.0, 655.0, 480.0, 1296, 968).unwrap()
}

/// SUN3D frames used, and the ScanNet ids they get.
const FRAMES: [(usize, u64); 3] = [(0, 0), (10, 40), (20, 80)];

/// Bilinear sample of an RGB image at continuous pixel coordinates (centres at integers).
fn bilinear(img: &[u8], w: usize, h: usize, x: f64, y: f64) -> [u8; 3] {
    let x = x.clamp(0.0, (w - 1) as f64);
    let y = y.clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let mut out = [0u8; 3];
    for c in 0..3 {
        let p = |xx: usize, yy: usize| f64::from(img[3 * (yy * w + xx) + c]);
        let top = p(x0, y0) * (1.0 - fx) + p(x1, y0) * fx;
        let bottom = p(x0, y1) * (1.0 - fx) + p(x1, y1) * fx;
        out[c] = (top * (1.0 - fy) + bottom * fy).round() as u8;
    }
    out
}

fn write_matrix4(path: &Path, k: &PinholeCamera) {
    let text = format!(
        "{} 0 {} 0\n0 {} {} 0\n0 0 1 0\n0 0 0 1\n",
        k.fx, k.cx, k.fy, k.cy
    );
    std::fs::write(path, text).unwrap();
}

/// Writes the fixture scene `scene0000_00` with the given SUN3D frames and returns its
/// directory; one extra frame (id 100) gets ScanNet's all `-inf` invalid pose and an
/// undecodable colour and depth files (they must never be read).
fn write_fixture(frames: &[(usize, u64)]) -> PathBuf {
    let sun3d = threedmatch::open(&common::sun3d_dir()).unwrap();
    let depth_cam = *sun3d.camera();
    let cc = color_camera();
    let root = common::temp_dir("scannet").join("scene0000_00");
    for sub in ["color", "depth", "pose", "intrinsic"] {
        std::fs::create_dir_all(root.join(sub)).unwrap();
    }
    write_matrix4(&root.join("intrinsic/intrinsic_color.txt"), &cc);
    write_matrix4(&root.join("intrinsic/intrinsic_depth.txt"), &depth_cam);
    std::fs::write(root.join("color/100.jpg"), b"not an image").unwrap();
    std::fs::write(root.join("depth/100.png"), b"not an image").unwrap();
    std::fs::write(root.join("pose/100.txt"), "-inf -inf -inf -inf\n".repeat(4)).unwrap();
    for &(k, id) in frames {
        let f = sun3d.load(k).unwrap();
        let entry = &sun3d.entries()[k];
        let (w, h) = (cc.width as usize, cc.height as usize);
        let mut color = vec![0u8; 3 * w * h];
        for v in 0..h {
            for u in 0..w {
                // The colour pixel's ray, seen by the depth camera.
                let x = (u as f64 - cc.cx) / cc.fx;
                let y = (v as f64 - cc.cy) / cc.fy;
                let px = bilinear(
                    &f.color,
                    640,
                    480,
                    depth_cam.fx * x + depth_cam.cx,
                    depth_cam.fy * y + depth_cam.cy,
                );
                color[3 * (v * w + u)..3 * (v * w + u) + 3].copy_from_slice(&px);
            }
        }
        let file = std::fs::File::create(root.join(format!("color/{id}.jpg"))).unwrap();
        image::codecs::jpeg::JpegEncoder::new_with_quality(std::io::BufWriter::new(file), 95)
            .encode(&color, w as u32, h as u32, image::ExtendedColorType::Rgb8)
            .unwrap();
        std::fs::copy(&entry.depth_path, root.join(format!("depth/{id}.png"))).unwrap();
        let pose_src = entry
            .depth_path
            .to_string_lossy()
            .replace(".depth.png", ".pose.txt");
        std::fs::copy(pose_src, root.join(format!("pose/{id}.txt"))).unwrap();
    }
    root
}

fn mean_abs_diff(a: &[u8], b: &[u8], w: usize, h: usize, border: usize) -> f64 {
    let mut sum = 0.0;
    let mut n = 0usize;
    for v in border..h - border {
        for u in border..w - border {
            for c in 0..3 {
                let i = 3 * (v * w + u) + c;
                sum += (f64::from(a[i]) - f64::from(b[i])).abs();
                n += 1;
            }
        }
    }
    sum / n as f64
}

#[test]
fn scannet_colour_lands_in_register_with_depth() {
    let root = write_fixture(&FRAMES);
    let seq = scannet::open(&root).unwrap();
    // Frame 100 has an invalid pose and is dropped.
    let ids: Vec<u64> = seq.entries().iter().map(|e| e.frame_id).collect();
    assert_eq!(ids, [0, 40, 80]);
    assert_eq!(seq.position_of(100), None);
    assert_eq!(seq.entries()[1].name, "scene0000_00/40");
    let cam = seq.camera();
    assert_eq!((cam.width, cam.height), (640, 480));

    let sun3d = threedmatch::open(&common::sun3d_dir()).unwrap();
    for (pos, &(k, _)) in FRAMES.iter().enumerate() {
        let loaded = seq.load(pos).unwrap();
        let original = sun3d.load(k).unwrap();
        assert_eq!(loaded.depth, original.depth);
        let registered = mean_abs_diff(&loaded.color, &original.color, 640, 480, 4);
        // A naive resize of the colour image to the depth size ignores both calibrations.
        let color = image::open(&seq.entries()[pos].color_path)
            .unwrap()
            .to_rgb8()
            .into_raw();
        let naive = resample_rgb(
            &color,
            1296,
            968,
            640,
            480,
            AxisMap::crop_resize(0, 1296, 640),
            AxisMap::crop_resize(0, 968, 480),
            ColorFilter::Area,
        )
        .unwrap();
        let naive = mean_abs_diff(&naive, &original.color, 640, 480, 4);
        eprintln!("frame {k}: registered colour error {registered:.2}, naive resize {naive:.2}");
        assert!(
            registered < 4.0,
            "registered colour differs by {registered}"
        );
        assert!(
            naive > 2.0 * registered,
            "naive {naive} vs registered {registered}"
        );
    }
    std::fs::remove_dir_all(root.parent().unwrap()).ok();
}

#[test]
fn scannet_ground_truth_explains_depth() {
    let root = write_fixture(&[(0, 0), (20, 80)]);
    let seq = scannet::open(&root).unwrap();
    let pair = seq.load_pair(0, 1).unwrap();
    let t_ij = pair.ground_truth().unwrap();
    common::assert_pose_explains_depth(&pair.source, &pair.target, &t_ij);
    std::fs::remove_dir_all(root.parent().unwrap()).ok();
}

#[test]
fn scannet_colour_of_the_wrong_size_is_rejected() {
    let root = write_fixture(&[(0, 0)]);
    // Frame 40's colour has the depth image's size instead of the colour camera's.
    let small = vec![128u8; 3 * 640 * 480];
    image::save_buffer(
        root.join("color/40.jpg"),
        &small,
        640,
        480,
        image::ExtendedColorType::Rgb8,
    )
    .unwrap();
    let sun3d = threedmatch::open(&common::sun3d_dir()).unwrap();
    std::fs::copy(&sun3d.entries()[10].depth_path, root.join("depth/40.png")).unwrap();
    std::fs::copy(root.join("pose/0.txt"), root.join("pose/40.txt")).unwrap();
    let seq = scannet::open(&root).unwrap();
    match seq.load(1) {
        Err(RgbdError::SizeMismatch {
            path,
            expected,
            found,
        }) => {
            assert!(path.ends_with("color/40.jpg"));
            assert_eq!(expected, (1296, 968));
            assert_eq!(found, (640, 480));
        }
        other => panic!("expected a size mismatch, got {other:?}"),
    }
    assert!(seq.load(0).is_ok());
    std::fs::remove_dir_all(root.parent().unwrap()).ok();
}
