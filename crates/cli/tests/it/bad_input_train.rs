//! Bad inputs of `anchorreg train --config FILE --out RUN_DIR`: a missing or corrupt
//! configuration, a value out of range, a dataset that is not there, an unwritable run
//! directory. Each exits with 1 before any training step, names the file or value and
//! the reason, and creates no run directory.

use std::path::Path;

use anchorreg_trainer::TrainConfig;

use crate::fixture::{Case, arg, args, run_cases, set, truncate, unwritable};

const MODULE: &str = "bad_input_train";

/// `config.toml` in `dir` with `text`, and the arguments training it into `dir/out/run`.
fn with_text(dir: &Path, text: &str) -> Vec<String> {
    let config = dir.join("config.toml");
    std::fs::write(&config, text).unwrap();
    args(&[
        "--config",
        &arg(&config),
        "--out",
        &arg(&dir.join("out").join("run")),
        "--device",
        "cpu",
        "--validation-clips",
        "0",
        "--no-progress",
    ])
}

/// The tiny preset changed by `change`.
fn with_config(dir: &Path, change: impl Fn(&mut TrainConfig)) -> Vec<String> {
    let mut config = TrainConfig::tiny();
    change(&mut config);
    with_text(dir, &config.to_toml())
}

/// The tiny preset's TOML with `from` replaced by `to` (the text must contain `from`).
fn edited(dir: &Path, from: &str, to: &str) -> Vec<String> {
    let text = TrainConfig::tiny().to_toml();
    assert!(text.contains(from), "{from:?} not in\n{text}");
    with_text(dir, &text.replacen(from, to, 1))
}

fn cases() -> Vec<Case> {
    vec![
        Case::new(
            "config_missing",
            &["no-such-config.toml", "No such file"],
            |d| {
                let mut a = with_config(d, |_| {});
                set(&mut a, "--config", arg(&d.join("no-such-config.toml")));
                a
            },
        ),
        Case::new(
            "config_not_toml",
            &["config.toml", "TOML parse error"],
            |d| with_text(d, "this is [not toml\n"),
        ),
        Case::new("config_truncated", &["config.toml", "missing field"], |d| {
            let mut a = with_config(d, |_| {});
            truncate(&d.join("config.toml"));
            // Cut at a line end, so that the error is the missing section, not the syntax.
            let path = d.join("config.toml");
            let text = std::fs::read_to_string(&path).unwrap();
            let cut = text.rfind('\n').unwrap_or(0);
            std::fs::write(&path, &text[..cut + 1]).unwrap();
            set(&mut a, "--config", arg(&path));
            a
        }),
        Case::new("config_unknown_key", &["config.toml", "vews"], |d| {
            edited(d, "views = ", "vews = ")
        }),
        Case::new("config_wrong_type", &["config.toml", "invalid type"], |d| {
            edited(d, "views = 3", "views = \"three\"")
        }),
        Case::new("views_out_of_range", &["data.views", "got 1"], |d| {
            with_config(d, |c| c.data.views = 1)
        }),
        Case::new("image_size_too_small", &["data.image_size", "got 8"], |d| {
            with_config(d, |c| c.data.image_size = 8)
        }),
        Case::new("window_even", &["pipeline.window", "got 4"], |d| {
            with_config(d, |c| c.pipeline.window = 4)
        }),
        Case::new(
            "learning_rate_negative",
            &["optim.learning_rate", "got -0.001"],
            |d| with_config(d, |c| c.optim.learning_rate = -1e-3),
        ),
        Case::new(
            "loss_decay_out_of_range",
            &["pipeline.loss_decay", "got 1.5"],
            |d| with_config(d, |c| c.pipeline.loss_decay = 1.5),
        ),
        Case::new("max_depth_negative", &["data.max_depth", "got -2"], |d| {
            with_config(d, |c| c.data.max_depth = -2.0)
        }),
        Case::new(
            "dataset_missing",
            &["data.dataset", "no-such-dataset", "does not exist"],
            |d| {
                let missing = d.join("no-such-dataset");
                with_config(d, move |c| c.data.dataset = Some(arg(&missing)))
            },
        ),
        Case::new("unwritable_out", &["afile/run", "not a directory"], |d| {
            let mut a = with_config(d, |_| {});
            set(&mut a, "--out", unwritable(d, "run"));
            a
        }),
        Case::new("out_is_a_file", &["run-file", "not a directory"], |d| {
            let mut a = with_config(d, |_| {});
            let p = d.join("run-file");
            std::fs::write(&p, "x").unwrap();
            set(&mut a, "--out", arg(&p));
            a
        }),
        Case::new(
            "resume_without_a_checkpoint",
            &["--resume", "holds no checkpoint"],
            |d| {
                let mut a = with_config(d, |_| {});
                a.push("--resume".into());
                a
            },
        ),
    ]
}

#[test]
fn every_bad_input_is_named_and_leaves_no_output() {
    run_cases(MODULE, "train", &cases());
}
