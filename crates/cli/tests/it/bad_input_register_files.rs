//! Bad inputs of `anchorreg register` with frames from files (`--source-color
//! --source-depth --target-color --target-depth --intrinsics`): each exits with 1, names
//! the file or value and the reason, and writes none of `--out`, `--ply`, `--matches`.

use std::path::Path;

use crate::fixture::{
    Case, NAN_TENSOR, SIDE, SIZE, arg, args, copy_default_model, fixture, nan_checkpoint,
    not_an_image, run_cases, set, truncate, unwritable, write_color_16bit, write_crop, write_depth,
    write_depth_8bit,
};

const MODULE: &str = "bad_input_register_files";

/// The fixture's pair with every output in `dir/out`.
fn base(dir: &Path) -> Vec<String> {
    let f = fixture();
    let out = dir.join("out");
    args(&[
        "--source-color",
        &arg(&f.source[0]),
        "--source-depth",
        &arg(&f.source[1]),
        "--target-color",
        &arg(&f.target[0]),
        "--target-depth",
        &arg(&f.target[1]),
        "--intrinsics",
        &arg(&f.intrinsics),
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

/// The base arguments with `flag` set to `value`.
fn with(dir: &Path, flag: &str, value: impl Into<String>) -> Vec<String> {
    let mut a = base(dir);
    set(&mut a, flag, value);
    a
}

/// A copy of a fixture file in `dir` under `name`, broken by `break_it`.
fn broken_copy(dir: &Path, from: &Path, name: &str, break_it: fn(&Path)) -> String {
    let to = dir.join(name);
    std::fs::copy(from, &to).unwrap();
    break_it(&to);
    arg(&to)
}

/// An intrinsics file `name` with `text`.
fn intrinsics(dir: &Path, name: &str, text: &str) -> Vec<String> {
    let file = dir.join(name);
    std::fs::write(&file, text).unwrap();
    with(dir, "--intrinsics", arg(&file))
}

fn cases() -> Vec<Case> {
    vec![
        Case::new(
            "missing_colour",
            &["no-such-colour.png", "No such file"],
            |d| with(d, "--source-color", arg(&d.join("no-such-colour.png"))),
        ),
        Case::new(
            "missing_depth",
            &["no-such-depth.png", "No such file"],
            |d| with(d, "--target-depth", arg(&d.join("no-such-depth.png"))),
        ),
        Case::new(
            "missing_intrinsics",
            &["no-such-camera.json", "No such file"],
            |d| with(d, "--intrinsics", arg(&d.join("no-such-camera.json"))),
        ),
        Case::new("truncated_colour_png", &["cut-colour.png"], |d| {
            let p = broken_copy(d, &fixture().source[0], "cut-colour.png", truncate);
            with(d, "--source-color", p)
        }),
        Case::new("truncated_depth_png", &["cut-depth.png"], |d| {
            let p = broken_copy(d, &fixture().target[1], "cut-depth.png", truncate);
            with(d, "--target-depth", p)
        }),
        Case::new("colour_not_an_image", &["text-colour.png"], |d| {
            let p = broken_copy(d, &fixture().target[0], "text-colour.png", not_an_image);
            with(d, "--target-color", p)
        }),
        Case::new("depth_not_an_image", &["text-depth.png"], |d| {
            let p = broken_copy(d, &fixture().source[1], "text-depth.png", not_an_image);
            with(d, "--source-depth", p)
        }),
        Case::new("depth_8_bit", &["depth-8bit.png", "16-bit"], |d| {
            let p = d.join("depth-8bit.png");
            write_depth_8bit(&p, SIDE, SIDE);
            with(d, "--source-depth", arg(&p))
        }),
        Case::new(
            "colour_given_as_depth",
            &["source-color.png", "16-bit"],
            |d| with(d, "--source-depth", arg(&fixture().source[0])),
        ),
        Case::new("colour_16_bit", &["colour-16bit.png", "8-bit"], |d| {
            let p = d.join("colour-16bit.png");
            write_color_16bit(&p, SIDE, SIDE);
            with(d, "--target-color", arg(&p))
        }),
        Case::new(
            "colour_and_depth_sizes_differ",
            &["source-color.png", "small-depth.png", "96x96", "64x48"],
            |d| {
                let p = d.join("small-depth.png");
                write_depth(&p, &[1.5; 64 * 48], 64, 48);
                with(d, "--source-depth", arg(&p))
            },
        ),
        Case::new("intrinsics_nan", &["nan.txt", "non-finite"], |d| {
            intrinsics(d, "nan.txt", "nan 80 48 48\n")
        }),
        Case::new("intrinsics_zero_focal", &["zero.json", "fx=0"], |d| {
            intrinsics(d, "zero.json", r#"{"fx": 0, "fy": 80, "cx": 48, "cy": 48}"#)
        }),
        Case::new(
            "intrinsics_negative_focal",
            &["negative.json", "fy=-80"],
            |d| {
                intrinsics(
                    d,
                    "negative.json",
                    r#"{"fx": 80, "fy": -80, "cx": 48, "cy": 48}"#,
                )
            },
        ),
        Case::new(
            "principal_point_outside_the_images",
            &["outside.json", "cx=500", "96x96"],
            |d| {
                intrinsics(
                    d,
                    "outside.json",
                    r#"{"fx": 80, "fy": 80, "cx": 500, "cy": 48}"#,
                )
            },
        ),
        Case::new(
            "principal_point_outside_the_stated_size",
            &["outside-stated.json", "cy=-3", "96x96"],
            |d| {
                intrinsics(
                    d,
                    "outside-stated.json",
                    r#"{"fx": 80, "fy": 80, "cx": 48, "cy": -3, "width": 96, "height": 96}"#,
                )
            },
        ),
        Case::new(
            "intrinsics_size_differs_from_the_images",
            &["vga.json", "640x480", "96x96"],
            |d| {
                intrinsics(
                    d,
                    "vga.json",
                    r#"{"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}"#,
                )
            },
        ),
        Case::new(
            "intrinsics_malformed",
            &["broken.json", "expected JSON"],
            |d| intrinsics(d, "broken.json", r#"{"fx": 80, "fy": "#),
        ),
        Case::new(
            "images_too_small_for_the_network",
            &["tiny-colour.png", "8x8", "32x32"],
            |d| {
                let (c, z) = (d.join("tiny-colour.png"), d.join("tiny-depth.png"));
                write_crop(0, &c, &z, 8, 8);
                let k = d.join("tiny.json");
                std::fs::write(&k, r#"{"fx": 80, "fy": 80, "cx": 4, "cy": 4}"#).unwrap();
                let mut a = with(d, "--source-color", arg(&c));
                set(&mut a, "--source-depth", arg(&z));
                let (tc, tz) = (
                    d.join("tiny-target-colour.png"),
                    d.join("tiny-target-depth.png"),
                );
                write_crop(1, &tc, &tz, 8, 8);
                set(&mut a, "--target-color", arg(&tc));
                set(&mut a, "--target-depth", arg(&tz));
                set(&mut a, "--intrinsics", arg(&k));
                a
            },
        ),
        Case::new(
            "no_valid_depth_within_max_depth",
            &["source-depth.png", "--max-depth 0.01"],
            |d| with(d, "--max-depth", "0.01"),
        ),
        Case::new(
            "depth_all_zero",
            &["zero-depth.png", "no valid pixel"],
            |d| {
                let p = d.join("zero-depth.png");
                write_depth(&p, &[0.0; (SIDE * SIDE) as usize], SIDE, SIDE);
                with(d, "--target-depth", arg(&p))
            },
        ),
        Case::new("max_depth_negative", &["--max-depth", "-1"], |d| {
            let mut a = base(d);
            a.push("--max-depth=-1".into());
            a
        }),
        Case::new("max_depth_nan", &["--max-depth", "NaN"], |d| {
            with(d, "--max-depth", "nan")
        }),
        Case::new("network_size_too_small", &["--size", "8"], |d| {
            with(d, "--size", "8")
        }),
        Case::new("depth_scale_zero", &["depth scale", "got 0"], |d| {
            with(d, "--depth-scale", "0")
        }),
        Case::new(
            "checkpoint_missing",
            &["no-such-model.safetensors", "no such file"],
            |d| with(d, "--checkpoint", arg(&d.join("no-such-model.safetensors"))),
        ),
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
            "checkpoint_without_its_metadata",
            &["network.json", "No such file"],
            |d| {
                let p = copy_default_model(d);
                std::fs::remove_file(d.join("network.json")).unwrap();
                with(d, "--checkpoint", arg(&p))
            },
        ),
        Case::new(
            "checkpoint_wrong_extension",
            &["model.bin", ".safetensors"],
            |d| {
                let p = d.join("model.bin");
                std::fs::copy(
                    crate::fixture::default_model_dir().join("network.safetensors"),
                    &p,
                )
                .unwrap();
                with(d, "--checkpoint", arg(&p))
            },
        ),
        Case::new(
            "checkpoint_nan_weights",
            &["nan-model/network.safetensors", NAN_TENSOR, "non-finite"],
            |d| with(d, "--checkpoint", arg(nan_checkpoint())),
        ),
        Case::new(
            "unwritable_out",
            &["afile/report.json", "not a directory"],
            |d| with(d, "--out", unwritable(d, "report.json")),
        ),
        Case::new(
            "unwritable_ply",
            &["afile/aligned.ply", "not a directory"],
            |d| with(d, "--ply", unwritable(d, "aligned.ply")),
        ),
        Case::new(
            "unwritable_matches",
            &["afile/matches.png", "not a directory"],
            |d| with(d, "--matches", unwritable(d, "matches.png")),
        ),
        Case::new("out_is_a_directory", &["is a directory"], |d| {
            let p = d.join("report.json");
            std::fs::create_dir_all(&p).unwrap();
            with(d, "--out", arg(&p))
        }),
    ]
}

#[test]
fn every_bad_input_is_named_and_leaves_no_output() {
    run_cases(MODULE, "register", &cases());
}
