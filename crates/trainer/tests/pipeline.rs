//! One forward and backward pass of the paper's method on a rendered clip.

use anchorreg_network::{FeatureNetwork, NetworkConfig};
use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence};
use anchorreg_trainer::pipeline::clip::PreparedClip;
use anchorreg_trainer::pipeline::forward;
use anchorreg_trainer::{Tape, TrainConfig};
use tch::{Device, Kind, Tensor};

fn tiny_config() -> TrainConfig {
    let mut config = TrainConfig::cpu();
    config.data.image_size = 64;
    config.data.views = 3;
    config.data.frame_gap = 10;
    config.pipeline.anchor_warmup_steps = 0;
    config.pipeline.inner_iterations = 2;
    config.pipeline.coarse_sinkhorn_iterations = 20;
    config.pipeline.fine_sinkhorn_iterations = 10;
    config.pipeline.max_anchors = 12;
    config.pipeline.universe_size = 32;
    config
}

fn rendered_clip(config: &TrainConfig) -> PreparedClip {
    let settings = RenderSettings::square(128).unwrap();
    let sequence =
        SyntheticSequence::generate(3, 30, &settings, &SequenceConfig::for_image(128, 128), None)
            .unwrap();
    let gap = config.data.frame_gap;
    let clip = sequence.clip(&[0, gap, 2 * gap]).unwrap();
    PreparedClip::new(
        &clip,
        config.data.image_size,
        config.data.max_depth,
        Device::Cpu,
    )
    .unwrap()
}

fn network(config: &NetworkConfig) -> FeatureNetwork {
    FeatureNetwork::with_seed(config, Device::Cpu, 0).unwrap()
}

#[test]
fn one_step_gives_gradients_to_the_gru_the_attention_and_every_learned_scalar() {
    let config = tiny_config();
    let clip = rendered_clip(&config);
    let net = network(&NetworkConfig::default());
    let mut tape = Tape::new();
    let out = forward(&net, &config, &clip, 0, true, &mut tape).unwrap();
    assert!(out.anchors >= 3, "only {} anchors", out.anchors);
    assert!(out.registration_loss > 0.0 && out.registration_loss.is_finite());
    assert_eq!(out.relative.len(), 3);

    let named: Vec<(String, Tensor)> = net.var_store().variables().into_iter().collect();
    let params: Vec<Tensor> = named.iter().map(|(_, t)| t.shallow_clone()).collect();
    let grads = tape.backward(&out.loss, &params).unwrap();
    let reached = |prefix: &str| {
        named
            .iter()
            .zip(&grads)
            .filter(|((name, _), _)| name.contains(prefix))
            .any(|(_, g)| g.abs().sum(Kind::Double).double_value(&[]) > 0.0)
    };
    for part in [
        "pose_gru",
        "attention",
        "conv1",
        "coarse_dustbin",
        "fine_dustbin",
        "sigma_spatial",
        "temperature",
    ] {
        assert!(
            reached(part),
            "no gradient reaches {part}; variables: {:?}",
            named.iter().map(|(n, _)| n).collect::<Vec<_>>()
        );
    }
}

#[test]
fn switching_off_a_component_changes_the_computation() {
    let config = tiny_config();
    let clip = rendered_clip(&config);
    let net = network(&NetworkConfig::default());
    let run = |config: &TrainConfig| {
        let mut tape = Tape::new();
        tch::manual_seed(0);
        forward(&net, config, &clip, 0, false, &mut tape)
            .unwrap()
            .registration_loss
    };
    let full = run(&config);
    for switch in 0..3 {
        let mut ablated = config.clone();
        match switch {
            0 => ablated.components.spatial_coherence = false,
            1 => ablated.components.geometric_cost = false,
            _ => ablated.components.pose_block = false,
        }
        let value = run(&ablated);
        assert!(
            (value - full).abs() > 1e-9 * full.abs().max(1e-12),
            "switch {switch} changed nothing ({value} vs {full})"
        );
    }
}
