//! Bad inputs of `anchorreg register --dataset DIR --frames I J` on a copy of a rendered
//! 3DMatch-layout sequence: each exits with 1, names the file or value and the reason,
//! and writes none of `--out`, `--ply`, `--matches`.

use std::path::{Path, PathBuf};

use crate::fixture::{
    Case, FRAMES, NAN_TENSOR, SIDE, SIZE, arg, args, copy_default_model, copy_sequence, frame_file,
    intrinsics_cases, k_file, nan_checkpoint, not_an_image, run_cases, set, shrink_sequence,
    truncate, unwritable, write_depth, write_depth_8bit,
};

const MODULE: &str = "bad_input_register_dataset";

/// Frames 1 and 2 of `sequence` with every output in `dir/out`.
fn base(dir: &Path, sequence: &Path) -> Vec<String> {
    let out = dir.join("out");
    args(&[
        "--dataset",
        &arg(sequence),
        "--layout",
        "3dmatch",
        "--frames",
        "1",
        "2",
        "--size",
        SIZE,
        "--device",
        "cpu",
        "--out",
        &arg(&out.join("report.json")),
        "--ply",
        &arg(&out.join("aligned.ply")),
        "--matches",
        &arg(&out.join("matches.png")),
    ])
}

/// A copy of the sequence, broken by `break_it`, and the base arguments on it.
fn broken(dir: &Path, break_it: impl Fn(&Path)) -> Vec<String> {
    let sequence = copy_sequence(dir);
    break_it(&sequence);
    base(dir, &sequence)
}

/// A file of frame `k` of a sequence.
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
        Case::new("dataset_empty", &["empty-dataset"], |d| {
            let empty = d.join("empty-dataset");
            std::fs::create_dir_all(&empty).unwrap();
            base(d, &empty)
        }),
        Case::new("intrinsics_missing", &["camera-intrinsics.txt"], |d| {
            broken(d, |s| std::fs::remove_file(k_file(s)).unwrap())
        }),
        Case::new("colour_missing", &["frame-000001.color.png"], |d| {
            broken(d, |s| {
                std::fs::remove_file(file(s, 1, "color.png")).unwrap()
            })
        }),
        Case::new("depth_missing", &["frame-000002.depth.png"], |d| {
            broken(d, |s| {
                std::fs::remove_file(file(s, 2, "depth.png")).unwrap()
            })
        }),
        Case::new("pose_missing", &["frame-000001.pose.txt"], |d| {
            broken(d, |s| std::fs::remove_file(file(s, 1, "pose.txt")).unwrap())
        }),
        Case::new("truncated_colour_png", &["frame-000001.color.png"], |d| {
            broken(d, |s| truncate(&file(s, 1, "color.png")))
        }),
        Case::new("truncated_depth_png", &["frame-000002.depth.png"], |d| {
            broken(d, |s| truncate(&file(s, 2, "depth.png")))
        }),
        Case::new("colour_not_an_image", &["frame-000002.color.png"], |d| {
            broken(d, |s| not_an_image(&file(s, 2, "color.png")))
        }),
        Case::new("depth_8_bit", &["frame-000001.depth.png", "16-bit"], |d| {
            broken(d, |s| {
                write_depth_8bit(&file(s, 1, "depth.png"), SIDE, SIDE)
            })
        }),
        Case::new(
            "depth_size_differs",
            &["frame-000002.depth.png", "(96, 96)", "(64, 48)"],
            |d| {
                broken(d, |s| {
                    write_depth(&file(s, 2, "depth.png"), &[1.5; 64 * 48], 64, 48);
                })
            },
        ),
        Case::new(
            "colour_size_differs",
            &["frame-000001.color.png", "(96, 96)", "(48, 48)"],
            |d| {
                broken(d, |s| {
                    crate::fixture::write_color(
                        &file(s, 1, "color.png"),
                        &[90; 3 * 48 * 48],
                        48,
                        48,
                    );
                })
            },
        ),
        Case::new(
            "images_too_small_for_the_network",
            &["frame-000001.color.png", "8x8", "32x32"],
            |d| broken(d, |s| shrink_sequence(s, 8)),
        ),
        Case::new(
            "no_valid_depth_within_max_depth",
            &["frame-000001.depth.png", "--max-depth 0.01"],
            |d| {
                let mut a = broken(d, |_| {});
                set(&mut a, "--max-depth", "0.01");
                a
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
            "frame_out_of_range",
            &["frame 9 out of range", &format!("{FRAMES} frames")],
            |d| {
                let mut a = broken(d, |_| {});
                let k = a.iter().position(|x| x == "--frames").unwrap();
                a[k + 2] = "9".into();
                a
            },
        ),
        Case::new("checkpoint_truncated", &["network.safetensors"], |d| {
            let mut a = broken(d, |_| {});
            let p = copy_default_model(d);
            truncate(&p);
            set(&mut a, "--checkpoint", arg(&p));
            a
        }),
        Case::new(
            "checkpoint_nan_weights",
            &["nan-model/network.safetensors", NAN_TENSOR, "non-finite"],
            |d| {
                let mut a = broken(d, |_| {});
                set(&mut a, "--checkpoint", arg(nan_checkpoint()));
                a
            },
        ),
        Case::new(
            "unwritable_out",
            &["afile/report.json", "not a directory"],
            |d| {
                let mut a = broken(d, |_| {});
                set(&mut a, "--out", unwritable(d, "report.json"));
                a
            },
        ),
        Case::new(
            "unwritable_ply",
            &["afile/aligned.ply", "not a directory"],
            |d| {
                let mut a = broken(d, |_| {});
                set(&mut a, "--ply", unwritable(d, "aligned.ply"));
                a
            },
        ),
    ];
    cases.extend(intrinsics_cases(broken_sequence, "500"));
    cases
}

#[test]
fn every_bad_input_is_named_and_leaves_no_output() {
    run_cases(MODULE, "register", &cases());
}
