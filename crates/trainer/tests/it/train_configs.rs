//! The shipped configuration files are the presets.

use std::path::Path;

use anchorreg_trainer::TrainConfig;

fn config_file(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../configs")
        .join(name)
}

#[test]
fn configs_cpu_toml_is_the_cpu_preset() {
    let config = TrainConfig::from_toml_file(&config_file("cpu.toml")).unwrap();
    assert_eq!(config, TrainConfig::cpu());
}

#[test]
fn configs_paper_toml_is_the_paper_preset() {
    let config = TrainConfig::from_toml_file(&config_file("paper.toml")).unwrap();
    assert_eq!(config, TrainConfig::paper());
}
