//! Set-up shared by the trainer's integration tests: the tiny training configuration, a
//! rendered three-view clip, and the lock on libtorch's global generator.

use anchorreg::pipeline::clip::PreparedClip;
use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence};
use anchorreg_trainer::TrainConfig;
use tch::Device;

/// [`TrainConfig::tiny`].
pub fn tiny_config() -> TrainConfig {
    TrainConfig::tiny()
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

/// libtorch's random generator is global and the tests of this binary run on several
/// threads: every test that seeds it, trains or initializes a network holds this lock, so
/// a seeded step (or network) draws only its own numbers and a resumed run can be
/// compared with an uninterrupted one bit for bit.
static GENERATOR: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Holds libtorch's global generator for the rest of the test.
pub fn lock_generator() -> std::sync::MutexGuard<'static, ()> {
    GENERATOR
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}
