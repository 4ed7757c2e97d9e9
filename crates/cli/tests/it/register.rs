//! `anchorreg register` end to end on rendered frames: the JSON report, the aligned-cloud
//! PLY, the matches PNG, a TUM trajectory of a sequence against the rendered poses, and
//! the exit code and message of bad inputs.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use anchorreg_geometry::{PinholeCamera, Se3};
use anchorreg_rgbd::RgbdFrame;
use anchorreg_rgbd::loaders::text::parse_tum_trajectory;
use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence};
use anchorreg_rgbd::writer::{SequenceWriter, encode_color_png, encode_depth_png};
use approx::assert_relative_eq;
use serde_json::Value;

/// Rendered frames 0, GAP, 2 GAP, ... of one sequence.
const GAP: usize = 15;
/// Frames written to the sequence directory.
const FRAMES: usize = 4;

struct Fixture {
    dir: PathBuf,
    /// The written frames, in order.
    frames: Vec<RgbdFrame>,
    /// The 3DMatch-layout sequence of `frames`.
    sequence: PathBuf,
    /// `frames[0]` and `frames[1]` as plain files, and a JSON intrinsics file.
    source: [PathBuf; 2],
    target: [PathBuf; 2],
    intrinsics: PathBuf,
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        // One folder under cargo's scratch directory, replaced by each run, so runs leave
        // no trail.
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("register-cli");
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let settings = RenderSettings::square(128).unwrap();
        let scene = SyntheticSequence::generate(
            21,
            (FRAMES - 1) * GAP + 1,
            &settings,
            &SequenceConfig::for_image(128, 128),
            None,
        )
        .unwrap();
        let frames: Vec<RgbdFrame> = (0..FRAMES).map(|k| scene.frame(k * GAP).unwrap()).collect();
        let sequence = dir.join("sequence");
        let writer = SequenceWriter::create(&sequence, &settings.camera).unwrap();
        for (k, frame) in frames.iter().enumerate() {
            writer.write_frame(k, frame).unwrap();
        }
        let write = |frame: &RgbdFrame, stem: &str| {
            let (w, h) = (frame.camera.width, frame.camera.height);
            let color = dir.join(format!("{stem}-color.png"));
            let depth = dir.join(format!("{stem}-depth.png"));
            std::fs::write(
                &color,
                encode_color_png(&color, &frame.color, w, h).unwrap(),
            )
            .unwrap();
            std::fs::write(
                &depth,
                encode_depth_png(&depth, &frame.depth, w, h).unwrap(),
            )
            .unwrap();
            [color, depth]
        };
        let source = write(&frames[0], "source");
        let target = write(&frames[1], "target");
        let c = &settings.camera;
        let intrinsics = dir.join("camera.json");
        std::fs::write(
            &intrinsics,
            format!(
                r#"{{"fx": {}, "fy": {}, "cx": {}, "cy": {}, "width": {}, "height": {}}}"#,
                c.fx, c.fy, c.cx, c.cy, c.width, c.height
            ),
        )
        .unwrap();
        Fixture {
            dir,
            frames,
            sequence,
            source,
            target,
            intrinsics,
        }
    })
}

fn anchorreg(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_anchorreg"))
        .arg("register")
        .args(args)
        .output()
        .unwrap()
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The frame-file arguments of the fixture's pair.
fn file_args(f: &Fixture) -> Vec<String> {
    [
        "--source-color",
        path(&f.source[0]),
        "--source-depth",
        path(&f.source[1]),
        "--target-color",
        path(&f.target[0]),
        "--target-depth",
        path(&f.target[1]),
        "--intrinsics",
        path(&f.intrinsics),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn run_ok(args: &[String]) -> String {
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = anchorreg(&refs);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "anchorreg failed: {stderr}");
    String::from_utf8(out.stdout).unwrap()
}

/// Runs a command that must fail; returns its stderr.
fn run_err(args: &[String]) -> String {
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = anchorreg(&refs);
    assert!(!out.status.success(), "expected a failure for {args:?}");
    assert_ne!(out.status.code(), Some(101), "a panic for {args:?}");
    String::from_utf8(out.stderr).unwrap()
}

fn pose_from_report(t: &Value) -> Se3 {
    let m = nalgebra::Matrix4::from_fn(|r, c| t["matrix"][r][c].as_f64().unwrap());
    Se3::from_matrix4(&m).unwrap()
}

/// Rotation (degrees) and translation (metres) error of an estimated `T_ij`.
fn errors(estimate: &Se3, truth: &Se3) -> (f64, f64) {
    let dr = truth.rotation.inverse() * estimate.rotation;
    (
        dr.angle().to_degrees(),
        (estimate.translation - truth.translation).norm(),
    )
}

mod pair {
    use super::*;

    /// Reads a PLY header: the format line and the vertex count; returns the body offset.
    fn ply_header(bytes: &[u8]) -> (String, usize, usize) {
        let marker = b"end_header\n";
        let end = bytes
            .windows(marker.len())
            .position(|w| w == marker)
            .expect("no end_header")
            + marker.len();
        let header = std::str::from_utf8(&bytes[..end]).unwrap();
        let mut lines = header.lines();
        assert_eq!(lines.next(), Some("ply"));
        let format = lines.next().unwrap().to_string();
        let vertices = header
            .lines()
            .find_map(|l| l.strip_prefix("element vertex "))
            .unwrap()
            .parse()
            .unwrap();
        let properties: Vec<&str> = header
            .lines()
            .filter(|l| l.starts_with("property"))
            .collect();
        assert_eq!(
            properties,
            [
                "property float x",
                "property float y",
                "property float z",
                "property uchar red",
                "property uchar green",
                "property uchar blue"
            ]
        );
        (format, vertices, end)
    }

    #[test]
    fn frame_files_give_a_report_a_ply_and_a_png() {
        let f = fixture();
        let ply = f.dir.join("aligned.ply");
        let png = f.dir.join("matches.png");
        let json_path = f.dir.join("pair.json");
        let mut args = file_args(f);
        for a in [
            "--ply",
            path(&ply),
            "--matches",
            path(&png),
            "--matches-top",
            "40",
            "--out",
            path(&json_path),
        ] {
            args.push(a.to_string());
        }
        let stdout = run_ok(&args);
        assert!(stdout.trim().is_empty(), "--out prints nothing: {stdout}");
        let report: Value =
            serde_json::from_str(&std::fs::read_to_string(&json_path).unwrap()).unwrap();
        assert!(
            report["convention"]
                .as_str()
                .unwrap()
                .contains("x_target = T_ij * x_source")
        );
        let t = &report["t_ij"];
        let pose = pose_from_report(t);
        let q: Vec<f64> = (0..4)
            .map(|k| t["quaternion_xyzw"][k].as_f64().unwrap())
            .collect();
        let from_q = anchorreg_geometry::So3::from_quaternion(q[3], q[0], q[1], q[2]).unwrap();
        assert_relative_eq!(from_q.matrix(), pose.rotation.matrix(), epsilon = 1e-9);
        for k in 0..3 {
            assert_relative_eq!(t["translation_m"][k].as_f64().unwrap(), pose.translation[k]);
        }
        let confidence = report["confidence"].as_f64().unwrap();
        let inliers = report["inlier_fraction"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&confidence) && (0.0..=1.0).contains(&inliers));
        let n = report["correspondences"].as_u64().unwrap() as usize;
        assert!(n > 0);
        for stage in [
            "load", "model", "prepare", "features", "coarse", "fine", "pose", "register", "total",
        ] {
            let s = report["times_s"][stage].as_f64().unwrap_or(-1.0);
            assert!(s >= 0.0, "stage {stage}: {}", report["times_s"]);
        }
        // Frames from files have no ground truth, but the rendered poses give one here.
        assert!(report.get("ground_truth").is_none());
        let truth = Se3::relative(&f.frames[0].pose.unwrap(), &f.frames[1].pose.unwrap());
        let (rot, trans) = errors(&pose, &truth);
        eprintln!("file pair: rotation error {rot:.2} deg, translation error {trans:.3} m");
        assert!(
            rot < 5.0 && trans < 0.10,
            "rotation {rot} deg, translation {trans} m"
        );

        // The PLY: every valid depth pixel of both frames, the source's first.
        let bytes = std::fs::read(&ply).unwrap();
        let (format, vertices, body) = ply_header(&bytes);
        assert_eq!(format, "format binary_little_endian 1.0");
        let valid = |frame: &RgbdFrame| frame.depth.iter().filter(|&&z| z > 0.0).count();
        assert_eq!(vertices, valid(&f.frames[0]) + valid(&f.frames[1]));
        assert_eq!(bytes.len() - body, 15 * vertices);
        // The first vertex is the source's first valid pixel, mapped into the target camera.
        let camera: &PinholeCamera = &f.frames[0].camera;
        let k = f.frames[0].depth.iter().position(|&z| z > 0.0).unwrap();
        let (u, v) = (k % camera.width as usize, k / camera.width as usize);
        // Depth went through millimetre PNGs.
        let z = (f64::from(f.frames[0].depth[k]) * 1000.0).round() / 1000.0;
        let expected = pose.transform_point(&camera.backproject(u as f64, v as f64, z));
        let read = |o: usize| f32::from_le_bytes(bytes[body + o..body + o + 4].try_into().unwrap());
        assert_relative_eq!(f64::from(read(0)), expected.x, epsilon = 1e-4);
        assert_relative_eq!(f64::from(read(4)), expected.y, epsilon = 1e-4);
        assert_relative_eq!(f64::from(read(8)), expected.z, epsilon = 1e-4);
        assert_eq!(
            &bytes[body + 12..body + 15],
            &f.frames[0].color[3 * k..3 * k + 3]
        );

        // The PNG: both images side by side, enlarged twice (128 px frames), the source's
        // pixels where no line passes.
        let img = image::open(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (512, 256));
        let same = (0..128u32)
            .flat_map(|v| (0..128u32).map(move |u| (u, v)))
            .filter(|&(u, v)| {
                let k = 3 * (v as usize * 128 + u as usize);
                img.get_pixel(2 * u + 1, 2 * v + 1).0 == f.frames[0].color[k..k + 3]
            })
            .count();
        assert!(same > 128 * 128 / 2, "{same} source pixels unchanged");
        assert!(
            img.pixels().any(|p| p.0 == [0, 255, 0]),
            "no green (strongest) line"
        );
    }

    #[test]
    fn a_dataset_pair_reports_its_ground_truth_error() {
        let f = fixture();
        let args: Vec<String> = [
            "--dataset",
            path(&f.sequence),
            "--layout",
            "3dmatch",
            "--frames",
            "1",
            "2",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let report: Value = serde_json::from_str(&run_ok(&args)).unwrap();
        assert_eq!(report["source"]["index"], 1);
        assert_eq!(report["target"]["index"], 2);
        let truth = Se3::relative(&f.frames[1].pose.unwrap(), &f.frames[2].pose.unwrap());
        let gt = pose_from_report(&report["ground_truth"]["t_ij"]);
        assert_relative_eq!(gt.to_matrix4(), truth.to_matrix4(), epsilon = 1e-6);
        let (rot, trans) = errors(&pose_from_report(&report["t_ij"]), &truth);
        assert_relative_eq!(
            report["ground_truth"]["rotation_error_deg"]
                .as_f64()
                .unwrap(),
            rot,
            epsilon = 1e-6
        );
        assert_relative_eq!(
            report["ground_truth"]["translation_error_m"]
                .as_f64()
                .unwrap(),
            trans,
            epsilon = 1e-6
        );
    }
}

mod sequence {
    use super::*;

    #[test]
    fn the_trajectory_follows_the_rendered_poses() {
        let f = fixture();
        let trajectory = f.dir.join("trajectory.txt");
        let args: Vec<String> = [
            "--dataset",
            path(&f.sequence),
            "--layout",
            "3dmatch",
            "--sequence",
            "--trajectory",
            path(&trajectory),
            "--origin",
            "ground-truth",
            "--trajectory-log",
            path(&f.dir.join("trajectory.log")),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let report: Value = serde_json::from_str(&run_ok(&args)).unwrap();
        assert_eq!(report["edges"].as_array().unwrap().len(), 2 * FRAMES - 3);
        let text = std::fs::read_to_string(&trajectory).unwrap();
        let poses = parse_tum_trajectory(&text, &trajectory).unwrap();
        assert_eq!(poses.len(), FRAMES);
        // --origin ground-truth: the first pose is the dataset's; timestamps are frame ids.
        assert_relative_eq!(
            poses[0].1.to_matrix4(),
            f.frames[0].pose.unwrap().to_matrix4(),
            epsilon = 1e-6
        );
        for (k, (t, _)) in poses.iter().enumerate() {
            assert_relative_eq!(*t, k as f64);
        }
        // Measured with seed 21 (frames 15 apart: 3-9 deg, 8-13 cm of motion): rotation
        // errors 1.4-4.9 deg, translation 2-6 cm. Every consecutive pose must be within
        // 6 deg / 10 cm and beat the identity (rotation error below the motion).
        for k in 0..FRAMES - 1 {
            let truth = Se3::relative(&f.frames[k].pose.unwrap(), &f.frames[k + 1].pose.unwrap());
            let estimate = Se3::relative(&poses[k].1, &poses[k + 1].1);
            let (rot, trans) = errors(&estimate, &truth);
            let motion = truth.rotation.angle().to_degrees();
            eprintln!(
                "frames {k}->{}: motion {motion:.2} deg {:.3} m, error {rot:.2} deg {trans:.3} m",
                k + 1,
                truth.translation.norm()
            );
            assert!(
                rot < 6.0 && trans < 0.10,
                "frames {k}->{}: {rot} deg, {trans} m",
                k + 1
            );
            assert!(
                rot < motion,
                "frames {k}->{}: {rot} deg against {motion} deg of motion",
                k + 1
            );
        }
        let median = report["ground_truth"]["median_rotation_error_deg"]
            .as_f64()
            .unwrap();
        assert!(median < 6.0, "median rotation error {median} deg");
        // The dataset's own poses of the same frames beside it (TUM, for evo_ape), and
        // the estimate again as a Redwood .log, camera-to-world.
        let gt_path = f.dir.join("trajectory-gt.txt");
        assert_eq!(report["ground_truth_trajectory"], path(&gt_path));
        let gt_text = std::fs::read_to_string(&gt_path).unwrap();
        let gt = parse_tum_trajectory(&gt_text, &gt_path).unwrap();
        assert_eq!(gt.len(), FRAMES);
        for (k, (t, pose)) in gt.iter().enumerate() {
            assert_relative_eq!(*t, poses[k].0);
            assert_relative_eq!(
                pose.to_matrix4(),
                f.frames[k].pose.unwrap().to_matrix4(),
                epsilon = 1e-6
            );
        }
        let log =
            anchorreg_rgbd::loaders::logfile::read_trajectory_log(&f.dir.join("trajectory.log"))
                .unwrap();
        assert_eq!(log.len(), FRAMES);
        for (a, (_, b)) in log.iter().zip(&poses) {
            assert_relative_eq!(a.to_matrix4(), b.to_matrix4(), epsilon = 1e-6);
        }
    }
}

mod bad_input {
    use super::*;

    fn with(f: &Fixture, flag: &str, value: &Path) -> Vec<String> {
        let mut args = file_args(f);
        let k = args.iter().position(|a| a == flag).unwrap();
        args[k + 1] = path(value).to_string();
        args
    }

    #[test]
    fn a_missing_file_is_named() {
        let f = fixture();
        let missing = f.dir.join("no-such-depth.png");
        let err = run_err(&with(f, "--target-depth", &missing));
        assert!(err.contains("no-such-depth.png"), "{err}");
        let err = run_err(&with(f, "--intrinsics", &f.dir.join("no-such-camera.json")));
        assert!(err.contains("no-such-camera.json"), "{err}");
        let args: Vec<String> = [
            "--dataset",
            path(&f.dir.join("no-such-dir")),
            "--frames",
            "0",
            "1",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        assert!(run_err(&args).contains("no-such-dir"));
    }

    #[test]
    fn bad_intrinsics_are_named() {
        let f = fixture();
        for (name, text, expected) in [
            ("nan.txt", "nan 100 64 64\n", "non-finite"),
            (
                "negative.json",
                r#"{"fx": -100, "fy": 100, "cx": 64, "cy": 64}"#,
                "fx=-100",
            ),
            (
                "size.json",
                r#"{"fx": 100, "fy": 100, "cx": 64, "cy": 64, "width": 640, "height": 480}"#,
                "640x480",
            ),
            ("short.txt", "100 100\n", "fx fy cx cy"),
        ] {
            let file = f.dir.join(name);
            std::fs::write(&file, text).unwrap();
            let err = run_err(&with(f, "--intrinsics", &file));
            assert!(
                err.contains(name) && err.contains(expected),
                "{name}: {err}"
            );
        }
    }

    #[test]
    fn unusable_images_are_named() {
        let f = fixture();
        let empty = f.dir.join("empty-depth.png");
        std::fs::write(
            &empty,
            encode_depth_png(&empty, &[0.0; 128 * 128], 128, 128).unwrap(),
        )
        .unwrap();
        let err = run_err(&with(f, "--source-depth", &empty));
        assert!(
            err.contains("empty-depth.png") && err.contains("no valid pixel"),
            "{err}"
        );
        // A colour image given as depth is not single-channel 16-bit.
        let err = run_err(&with(f, "--source-depth", &f.source[0]));
        assert!(
            err.contains("source-color.png") && err.contains("16-bit"),
            "{err}"
        );
        let corrupt = f.dir.join("corrupt.png");
        std::fs::write(&corrupt, b"\x89PNG\r\n\x1a\n\0\0\0\rIHDRtruncated").unwrap();
        let err = run_err(&with(f, "--target-color", &corrupt));
        assert!(err.contains("corrupt.png"), "{err}");
    }

    #[test]
    fn a_frame_out_of_range_is_named() {
        let f = fixture();
        let args: Vec<String> = ["--dataset", path(&f.sequence), "--frames", "0", "9"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let err = run_err(&args);
        assert!(
            err.contains("frame 9 out of range") && err.contains(&format!("{FRAMES} frames")),
            "{err}"
        );
    }
}
