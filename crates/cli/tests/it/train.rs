//! `anchorreg train` end to end: two steps on the tiny preset, a resumed third, and a clear
//! error for a missing configuration.

use std::path::PathBuf;

use anchorreg_trainer::TrainConfig;
use anchorreg_trainer::train::checkpoint;
use anchorreg_trainer::train::log::read_steps;

fn scratch(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("anchorreg-cli-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The tiny preset, two steps, validated and checkpointed after each.
fn tiny_config() -> TrainConfig {
    let mut config = TrainConfig::tiny();
    config.pipeline.anchor_warmup_steps = 0;
    config.optim.steps = 2;
    config.optim.validate_every = 1;
    config.optim.checkpoint_every = 1;
    config
}

fn train(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_anchorreg"))
        .arg("train")
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn the_binary_trains_two_steps_and_resumes() {
    let dir = scratch("binary");
    let config_path = dir.join("tiny.toml");
    std::fs::write(&config_path, tiny_config().to_toml()).unwrap();
    let out = dir.join("run");
    let (c, o) = (config_path.to_str().unwrap(), out.to_str().unwrap());
    let common = [
        "--config",
        c,
        "--out",
        o,
        "--validation-clips",
        "2",
        "--no-progress",
    ];
    let first = train(&[&common[..], &["--steps", "2"]].concat());
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let steps = read_steps(&out.join("steps.jsonl")).unwrap();
    assert_eq!(steps.iter().map(|r| r.step).collect::<Vec<_>>(), [0, 1]);
    assert!(
        steps
            .iter()
            .all(|r| r.loss.is_some() && r.seconds.total > 0.0)
    );
    let validation = std::fs::read_to_string(out.join("validation.jsonl")).unwrap();
    // Step 0 (the untrained network) and after each of the two steps.
    assert_eq!(validation.lines().count(), 3);
    assert!(validation.starts_with("{\"step\":0,"));
    assert!(validation.contains("rotation_median_deg"));
    let plot = image::open(out.join("loss.png")).unwrap();
    assert!(plot.width() > 100);
    let latest = checkpoint::latest(&out).unwrap().unwrap();
    assert!(latest.ends_with("step-00000002"));

    let resumed = train(&[&common[..], &["--steps", "3", "--resume"]].concat());
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    let steps = read_steps(&out.join("steps.jsonl")).unwrap();
    assert_eq!(steps.iter().map(|r| r.step).collect::<Vec<_>>(), [0, 1, 2]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_missing_config_file_is_a_clear_error() {
    let output = train(&["--config", "/nonexistent/anchorreg.toml", "--out", "/tmp/x"]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("/nonexistent/anchorreg.toml"), "{stderr}");
}
