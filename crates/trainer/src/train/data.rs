//! Where training and validation clips come from.
//!
//! - Synthetic (the default, `data.dataset` unset): `data.synthetic_scenes` sequences of
//!   `data.synthetic_frames` frames rendered at twice `data.image_size`. When
//!   `data.synthetic_dir` already holds a rendered set (`manifest.json` and `scene-XXXX/`
//!   directories in the 3DMatch layout, as `anchorreg-render` writes) with enough scenes
//!   and frames, those are read through the 3DMatch loader; otherwise the scenes are
//!   generated in memory from the run's seed and each clip's frames are rendered when the
//!   clip is drawn (the renderer is deterministic, so this equals reading a rendered set).
//! - A dataset directory (`data.dataset`): a 3DMatch/SUN3D sequence or scene, a ScanNet
//!   scene, or a directory of those (one level deep, in name order).
//!
//! Clip order: epoch `e` is every clip of every sequence (`data.views` views
//! `data.frame_gap` apart, a start at every frame) shuffled by `seed` and `e`, and
//! training step `s` takes clip `s mod n` of epoch `s / n`. The data position is therefore
//! a function of the step counter alone, which makes a resumed run draw the same clips.

use std::path::Path;

use anchorreg_rgbd::loaders::discover::open_dataset;
use anchorreg_rgbd::loaders::{Sequence, threedmatch};
use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence, scene_seed};
use anchorreg_rgbd::sampling::{ClipRef, ClipSampler};
use anchorreg_rgbd::writer::RenderManifest;
use anchorreg_rgbd::{Clip, RgbdError};

use crate::TrainerError;
use crate::config::TrainConfig;

/// Salt that separates the validation scenes' seeds from the training scenes'.
const VALIDATION_SALT: u64 = 0x0005_A11D_A7E5;

fn data_error(context: impl std::fmt::Display) -> impl FnOnce(RgbdError) -> TrainerError {
    move |e| TrainerError::Data {
        reason: format!("{context}: {e}"),
    }
}

/// The sequences clips are cut from.
pub enum Sequences {
    /// Generated in memory; frames rendered on demand.
    Synthetic(Vec<SyntheticSequence>),
    /// Opened from disk; frames decoded on demand.
    Loaded(Vec<Sequence>),
}

impl Sequences {
    /// Frames of each sequence.
    pub fn lengths(&self) -> Vec<usize> {
        match self {
            Self::Synthetic(s) => s.iter().map(SyntheticSequence::len).collect(),
            Self::Loaded(s) => s.iter().map(Sequence::len).collect(),
        }
    }

    /// Renders or loads the frames of `clip`.
    pub fn clip(&self, clip: &ClipRef) -> Result<Clip, TrainerError> {
        let context = format!("clip {:?} of sequence {}", clip.frames, clip.sequence);
        match self {
            Self::Synthetic(s) => s[clip.sequence]
                .clip(&clip.frames)
                .map_err(data_error(context)),
            Self::Loaded(s) => s[clip.sequence]
                .load_clip(&clip.frames)
                .map_err(data_error(context)),
        }
    }

    /// Generates `count` synthetic sequences of `frames` frames at `render_size` pixels
    /// from scene seeds derived from `seed`.
    pub fn synthetic(
        seed: u64,
        count: usize,
        frames: usize,
        render_size: u32,
    ) -> Result<Self, TrainerError> {
        let settings =
            RenderSettings::square(render_size).map_err(data_error("render settings"))?;
        let config = SequenceConfig::for_image(render_size, render_size);
        let sequences = (0..count)
            .map(|i| {
                SyntheticSequence::generate(
                    scene_seed(seed, i as u64),
                    frames,
                    &settings,
                    &config,
                    None,
                )
                .map_err(data_error(format!("synthetic scene {i}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self::Synthetic(sequences))
    }
}

/// The training sequences of a configuration (see the module docs for the choice).
pub fn training_sequences(config: &TrainConfig) -> Result<Sequences, TrainerError> {
    let data = &config.data;
    if let Some(dir) = &data.dataset {
        return Ok(Sequences::Loaded(open_dataset(Path::new(dir))?));
    }
    let dir = Path::new(&data.synthetic_dir);
    if let Ok(manifest) = RenderManifest::read(dir) {
        let usable = manifest.scenes.len() >= data.synthetic_scenes
            && manifest
                .scenes
                .iter()
                .all(|s| s.frames >= data.synthetic_frames)
            && manifest.width >= data.image_size
            && manifest.height >= data.image_size;
        if usable {
            let sequences = manifest.scenes[..data.synthetic_scenes]
                .iter()
                .map(|s| {
                    let path = dir.join(&s.name);
                    threedmatch::open(&path)
                        .map_err(data_error(format!("opening {}", path.display())))
                })
                .collect::<Result<Vec<_>, _>>()?;
            return Ok(Sequences::Loaded(sequences));
        }
    }
    Sequences::synthetic(
        config.optim.seed,
        data.synthetic_scenes,
        data.synthetic_frames,
        2 * data.image_size,
    )
}

/// The sampler of a configuration's clips.
pub fn sampler(config: &TrainConfig) -> ClipSampler {
    ClipSampler {
        views: config.data.views,
        gap: config.data.frame_gap,
        start_stride: 1,
    }
}

/// Training clips in the order of the module docs.
pub struct ClipSource {
    sequences: Sequences,
    sampler: ClipSampler,
    lengths: Vec<usize>,
    seed: u64,
    epoch: Option<(usize, Vec<ClipRef>)>,
}

impl ClipSource {
    /// A source over `sequences`; fails when no sequence is long enough for one clip.
    pub fn new(
        sequences: Sequences,
        sampler: ClipSampler,
        seed: u64,
    ) -> Result<Self, TrainerError> {
        let lengths = sequences.lengths();
        let mut source = Self {
            sequences,
            sampler,
            lengths,
            seed,
            epoch: None,
        };
        if source.epoch_clips(0)?.is_empty() {
            return Err(TrainerError::Data {
                reason: format!(
                    "no sequence (lengths {:?}) has the {} frames a clip of {} views {} apart \
                     spans",
                    source.lengths,
                    sampler.span(),
                    sampler.views,
                    sampler.gap
                ),
            });
        }
        Ok(source)
    }

    /// The training source of a configuration.
    pub fn from_config(config: &TrainConfig) -> Result<Self, TrainerError> {
        Self::new(
            training_sequences(config)?,
            sampler(config),
            config.optim.seed,
        )
    }

    fn epoch_clips(&mut self, epoch: usize) -> Result<&[ClipRef], TrainerError> {
        if self.epoch.as_ref().map(|(e, _)| *e) != Some(epoch) {
            let seed = self.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            let clips = self
                .sampler
                .epoch(&self.lengths, seed)
                .map_err(data_error("clip sampling"))?;
            self.epoch = Some((epoch, clips));
        }
        Ok(self
            .epoch
            .as_ref()
            .map(|(_, c)| c.as_slice())
            .unwrap_or(&[]))
    }

    /// Clips per epoch.
    pub fn clips_per_epoch(&mut self) -> Result<usize, TrainerError> {
        Ok(self.epoch_clips(0)?.len())
    }

    /// Which clip training step `step` uses.
    pub fn clip_ref(&mut self, step: usize) -> Result<ClipRef, TrainerError> {
        let n = self.clips_per_epoch()?;
        Ok(self.epoch_clips(step / n)?[step % n].clone())
    }

    /// The frames of training step `step`'s clip.
    pub fn clip(&mut self, step: usize) -> Result<(ClipRef, Clip), TrainerError> {
        let r = self.clip_ref(step)?;
        let clip = self.sequences.clip(&r)?;
        Ok((r, clip))
    }
}

/// `count` held-out clips: synthetic scenes whose seeds differ from every training
/// scene's, rendered like the training ones, clips drawn by a fixed seed.
pub fn validation_clips(config: &TrainConfig, count: usize) -> Result<Vec<Clip>, TrainerError> {
    let sampler = sampler(config);
    let frames = config.data.synthetic_frames.max(sampler.span());
    let scenes = count.clamp(1, 4);
    let sequences = Sequences::synthetic(
        config.optim.seed ^ VALIDATION_SALT,
        scenes,
        frames,
        2 * config.data.image_size,
    )?;
    let refs = sampler
        .sample(
            &sequences.lengths(),
            count,
            config.optim.seed ^ VALIDATION_SALT,
        )
        .map_err(data_error("validation clip sampling"))?;
    refs.iter().map(|r| sequences.clip(r)).collect()
}
