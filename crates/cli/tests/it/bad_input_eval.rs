//! Bad inputs of `anchorreg eval --dataset DIR` on a copy of a rendered 3DMatch-layout
//! sequence: each exits with 1, names the file or value and the reason, and writes no
//! `--out` directory (`pairs.json`, `summary.json`, `summary.md`).

use std::path::{Path, PathBuf};

use crate::fixture::{
    Case, NAN_TENSOR, SIDE, SIZE, arg, args, copy_default_model, copy_sequence, frame_file,
    intrinsics_cases, nan_checkpoint, not_an_image, run_cases, set, shrink_sequence, truncate,
    unwritable, write_depth, write_depth_8bit,
};

const MODULE: &str = "bad_input_eval";

/// The pairs (0, 2) and (2, 4) of `sequence`, the tables to `dir/out/eval`.
fn base(dir: &Path, sequence: &Path) -> Vec<String> {
    args(&[
        "--dataset",
        &arg(sequence),
        "--gap",
        "2",
        "--size",
        SIZE,
        "--device",
        "cpu",
        "--checkpoint",
        "default",
        "--out",
        &arg(&dir.join("out").join("eval")),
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

fn file(sequence: &Path, k: usize, kind: &str) -> PathBuf {
    sequence.join(frame_file(k, kind))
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
            "dataset_empty",
            &["empty-dataset", "no 3DMatch, ScanNet or TUM sequence"],
            |d| {
                let empty = d.join("empty-dataset");
                std::fs::create_dir_all(&empty).unwrap();
                base(d, &empty)
            },
        ),
        Case::new(
            "missing_colour_in_the_middle",
            &["frame-000002.color.png"],
            |d| {
                broken(d, |s| {
                    std::fs::remove_file(file(s, 2, "color.png")).unwrap()
                })
            },
        ),
        Case::new("truncated_colour_png", &["frame-000002.color.png"], |d| {
            broken(d, |s| truncate(&file(s, 2, "color.png")))
        }),
        Case::new("depth_not_an_image", &["frame-000004.depth.png"], |d| {
            broken(d, |s| not_an_image(&file(s, 4, "depth.png")))
        }),
        Case::new("depth_8_bit", &["frame-000000.depth.png", "16-bit"], |d| {
            broken(d, |s| {
                write_depth_8bit(&file(s, 0, "depth.png"), SIDE, SIDE)
            })
        }),
        Case::new(
            "depth_size_differs",
            &["frame-000004.depth.png", "(96, 96)", "(64, 48)"],
            |d| {
                broken(d, |s| {
                    write_depth(&file(s, 4, "depth.png"), &[1.5; 64 * 48], 64, 48)
                })
            },
        ),
        Case::new(
            "depth_all_zero",
            &["frame-000002.depth.png", "no valid pixel"],
            |d| {
                broken(d, |s| {
                    let n = (SIDE * SIDE) as usize;
                    write_depth(&file(s, 2, "depth.png"), &vec![0.0; n], SIDE, SIDE);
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
        Case::new("max_depth_negative", &["--max-depth", "-1"], |d| {
            let mut a = broken(d, |_| {});
            a.push("--max-depth=-1".into());
            a
        }),
        Case::new("network_size_too_small", &["--size", "8"], |d| {
            with(d, "--size", "8")
        }),
        Case::new("gap_too_large", &["gap 9"], |d| with(d, "--gap", "9")),
        Case::new("pair_list_missing", &["no-such-pairs.txt"], |d| {
            with(d, "--pairs", arg(&d.join("no-such-pairs.txt")))
        }),
        Case::new("pair_list_frame_missing", &["pairs.txt", "99"], |d| {
            let list = d.join("pairs.txt");
            std::fs::write(&list, "sequence 0 99\n").unwrap();
            with(d, "--pairs", arg(&list))
        }),
        Case::new("peers_missing", &["no-such-summary.json"], |d| {
            with(d, "--peers", arg(&d.join("no-such-summary.json")))
        }),
        Case::new("checkpoint_missing", &["no-such-model"], |d| {
            with(d, "--checkpoint", arg(&d.join("no-such-model")))
        }),
        Case::new("checkpoint_truncated", &["network.safetensors"], |d| {
            let p = copy_default_model(d);
            truncate(&p);
            with(d, "--checkpoint", arg(&p))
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
        Case::new("unwritable_out", &["afile/eval", "not a directory"], |d| {
            with(d, "--out", unwritable(d, "eval"))
        }),
        Case::new("out_is_a_file", &["summary-file", "not a directory"], |d| {
            let p = d.join("summary-file");
            std::fs::write(&p, "x").unwrap();
            with(d, "--out", arg(&p))
        }),
    ];
    cases.extend(intrinsics_cases(broken_sequence, "500"));
    cases
}

#[test]
fn every_bad_input_is_named_and_leaves_no_output() {
    run_cases(MODULE, "eval", &cases());
}
