//! Set-up shared by the trainer's integration tests: the tiny training configuration and a
//! rendered three-view clip.

#![allow(dead_code)]

use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence};
use anchorreg_trainer::TrainConfig;
use anchorreg_trainer::pipeline::clip::PreparedClip;
use tch::Device;

/// The CPU preset shrunk until a step takes well under a second in the dev profile, every
/// component still on: 3 views of 64x64 from 2 in-memory scenes of 20 frames, 2 inner
/// iterations, at most 12 anchors.
pub fn tiny_config() -> TrainConfig {
    let mut config = TrainConfig::cpu();
    config.data.image_size = 64;
    config.data.views = 3;
    config.data.frame_gap = 8;
    config.data.synthetic_scenes = 2;
    config.data.synthetic_frames = 20;
    config.data.synthetic_dir = "/nonexistent/anchorreg-test-synthetic".into();
    config.pipeline.inner_iterations = 2;
    config.pipeline.coarse_sinkhorn_iterations = 20;
    config.pipeline.fine_sinkhorn_iterations = 10;
    config.pipeline.max_anchors = 12;
    config.pipeline.universe_size = 32;
    config
}

/// Frames `0, gap, 2 gap` of rendered scene 3 (128x128), prepared at the configuration's
/// input size.
pub fn rendered_clip(config: &TrainConfig) -> PreparedClip {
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
