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

#[test]
fn configs_real_toml_keeps_its_validation_frames_out_of_training() {
    let config = TrainConfig::from_toml_file(&config_file("real.toml")).unwrap();
    let back: TrainConfig = toml::from_str(&config.to_toml()).unwrap();
    assert_eq!(back, config, "the mixed-source configuration round-trips");
    assert_eq!(config.data.image_size, 256);
    assert!(config.data.augmentation.is_some());
    let validation = config.data.validation.as_ref().unwrap();
    let [v0, v1] = validation.frames.unwrap();
    for source in &config.data.sources {
        if source.optional == validation.optional && source.path == validation.path {
            let [t0, t1] = source.frames.expect("a shared video is split by frames");
            // Clips lie inside their source's range, so disjoint ranges keep them apart.
            assert!(t1 <= v0 || v1 <= t0, "{source:?} overlaps {validation:?}");
        }
    }
}

#[test]
fn a_configuration_without_the_anchor_table_means_the_anchors_it_trained_with() {
    use anchorreg_trainer::config::AnchorConfig;
    let text = std::fs::read_to_string(config_file("cpu.toml")).unwrap();
    let start = text
        .find("[pipeline.anchors]")
        .expect("cpu.toml has the table");
    let end = text[start..]
        .find("\n[")
        .map_or(text.len(), |k| start + k + 1);
    let without: TrainConfig =
        toml::from_str(&format!("{}{}", &text[..start], &text[end..])).unwrap();
    assert_eq!(without.pipeline.anchors, AnchorConfig::before_the_field());
    assert_eq!(
        TrainConfig::cpu().pipeline.anchors,
        AnchorConfig::measured()
    );
    assert_eq!(TrainConfig::paper().pipeline.anchors, AnchorConfig::paper());
    let real = TrainConfig::from_toml_file(&config_file("real.toml")).unwrap();
    assert_eq!(real.pipeline.anchors, AnchorConfig::measured());
}
