//! Bad inputs of `anchorreg register --dataset DIR --sequence --trajectory OUT` on a copy
//! of a rendered 3DMatch-layout sequence, a frame in the middle broken or missing: each
//! exits with 1, names the file or value and the reason, and writes none of
//! `--trajectory`, its ground-truth twin, `--trajectory-log` and `--out`.

use std::path::{Path, PathBuf};

use crate::fixture::{
    Case, NAN_TENSOR, SIDE, SIZE, arg, args, copy_default_model, copy_sequence, frame_file,
    intrinsics_cases, nan_checkpoint, not_an_image, run_cases, set, shrink_sequence, truncate,
    unwritable, write_depth, write_depth_8bit,
};

const MODULE: &str = "bad_input_sequence";

/// The middle frame of the rendered sequence.
const MIDDLE: usize = 2;

/// The whole of `sequence`, every output in `dir/out`.
fn base(dir: &Path, sequence: &Path) -> Vec<String> {
    let out = dir.join("out");
    args(&[
        "--dataset",
        &arg(sequence),
        "--layout",
        "3dmatch",
        "--sequence",
        "--trajectory",
        &arg(&out.join("trajectory.txt")),
        "--trajectory-log",
        &arg(&out.join("trajectory.log")),
        "--out",
        &arg(&out.join("report.json")),
        "--size",
        SIZE,
        "--device",
        "cpu",
    ])
}

/// A copy of the sequence, broken by `break_it`, and the base arguments on it.
fn broken(dir: &Path, break_it: impl Fn(&Path)) -> Vec<String> {
    let sequence = copy_sequence(dir);
    break_it(&sequence);
    base(dir, &sequence)
}

/// An intact copy with `flag` set to `value`.
fn with(dir: &Path, flag: &str, value: impl Into<String>) -> Vec<String> {
    let mut a = broken(dir, |_| {});
    set(&mut a, flag, value);
    a
}

/// A file of the middle frame.
fn middle(sequence: &Path, kind: &str) -> PathBuf {
    sequence.join(frame_file(MIDDLE, kind))
}

/// [`broken`] as the shared cases take it.
fn broken_sequence(dir: &Path, break_it: &dyn Fn(&Path)) -> Vec<String> {
    broken(dir, break_it)
}

fn cases() -> Vec<Case> {
    let mut cases = vec![
        Case::new("dataset_missing", &["no-such-dataset"], |d| {
            base(d, &d.join("no-such-dataset"))
        }),
        Case::new(
            "missing_colour_in_the_middle",
            &["frame-000002.color.png"],
            |d| broken(d, |s| std::fs::remove_file(middle(s, "color.png")).unwrap()),
        ),
        Case::new(
            "missing_depth_in_the_middle",
            &["frame-000002.depth.png"],
            |d| broken(d, |s| std::fs::remove_file(middle(s, "depth.png")).unwrap()),
        ),
        Case::new(
            "missing_pose_in_the_middle",
            &["frame-000002.pose.txt"],
            |d| broken(d, |s| std::fs::remove_file(middle(s, "pose.txt")).unwrap()),
        ),
        Case::new(
            "truncated_colour_in_the_middle",
            &["frame-000002.color.png"],
            |d| broken(d, |s| truncate(&middle(s, "color.png"))),
        ),
        Case::new(
            "depth_not_an_image_in_the_middle",
            &["frame-000002.depth.png"],
            |d| broken(d, |s| not_an_image(&middle(s, "depth.png"))),
        ),
        Case::new(
            "depth_8_bit_in_the_middle",
            &["frame-000002.depth.png", "16-bit"],
            |d| broken(d, |s| write_depth_8bit(&middle(s, "depth.png"), SIDE, SIDE)),
        ),
        Case::new(
            "depth_size_differs_in_the_middle",
            &["frame-000002.depth.png", "(96, 96)", "(64, 48)"],
            |d| {
                broken(d, |s| {
                    write_depth(&middle(s, "depth.png"), &[1.5; 64 * 48], 64, 48)
                })
            },
        ),
        Case::new(
            "depth_all_zero_in_the_middle",
            &["frame-000002.depth.png", "no valid pixel"],
            |d| {
                broken(d, |s| {
                    let n = (SIDE * SIDE) as usize;
                    write_depth(&middle(s, "depth.png"), &vec![0.0; n], SIDE, SIDE);
                })
            },
        ),
        Case::new(
            "images_too_small_for_the_network",
            &["frame-000000.color.png", "8x8", "32x32"],
            |d| broken(d, |s| shrink_sequence(s, 8)),
        ),
        Case::new(
            "no_valid_depth_within_max_depth",
            &["frame-000000.depth.png", "--max-depth 0.01"],
            |d| with(d, "--max-depth", "0.01"),
        ),
        Case::new(
            "end_past_the_sequence",
            &["--end", "frame 6 out of range"],
            |d| with(d, "--end", "7"),
        ),
        Case::new("stride_zero", &["--stride", "at least 1"], |d| {
            with(d, "--stride", "0")
        }),
        Case::new("one_frame_left", &["--start 4", "leave 1 frame(s)"], |d| {
            with(d, "--start", "4")
        }),
        Case::new(
            "checkpoint_not_safetensors",
            &["network.safetensors"],
            |d| {
                let p = copy_default_model(d);
                not_an_image(&p);
                with(d, "--checkpoint", arg(&p))
            },
        ),
        Case::new(
            "checkpoint_nan_weights",
            &["nan-model/network.safetensors", NAN_TENSOR, "non-finite"],
            |d| with(d, "--checkpoint", arg(nan_checkpoint())),
        ),
        Case::new(
            "unwritable_trajectory",
            &["afile/trajectory.txt", "not a directory"],
            |d| with(d, "--trajectory", unwritable(d, "trajectory.txt")),
        ),
        Case::new(
            "unwritable_trajectory_log",
            &["afile/trajectory.log", "not a directory"],
            |d| with(d, "--trajectory-log", unwritable(d, "trajectory.log")),
        ),
        Case::new(
            "unwritable_ground_truth_trajectory",
            &["afile/gt.txt", "not a directory"],
            |d| with(d, "--ground-truth-trajectory", unwritable(d, "gt.txt")),
        ),
        Case::new(
            "unwritable_out",
            &["afile/report.json", "not a directory"],
            |d| with(d, "--out", unwritable(d, "report.json")),
        ),
    ];
    cases.extend(intrinsics_cases(broken_sequence, "-20"));
    cases
}

#[test]
fn every_bad_input_is_named_and_leaves_no_output() {
    run_cases(MODULE, "register", &cases());
}
