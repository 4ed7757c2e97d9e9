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
//! - Mixed sources (`data.sources`): each a dataset directory, an optional data set by
//!   name, or the synthetic scenes above, with its own frame range, frame gap and weight.
//!
//! A dataset is opened for training without its poses: no pose file or `groundtruth.txt`
//! is read, so the training clips cannot depend on the ground truth (the test
//! `training_never_reads_the_ground_truth` corrupts it and compares the logs).
//!
//! Clip order: epoch `e` of a source is every clip of every sequence (`data.views` views
//! the source's frame gap apart, a start at every frame) shuffled by `seed` and `e`. With
//! one source, training step `s` takes clip `s mod n` of epoch `s / n`; with several, step
//! `s` draws its source by weight from `seed` and `s`, then takes that source's clip at
//! the same position. The data position is therefore a function of the step counter alone,
//! which makes a resumed run draw the same clips; the augmentation of step `s` is seeded by
//! `seed`, `s` and the view in the same way.

use std::path::{Path, PathBuf};

use anchorreg_rgbd::augment::Augmentation;
use anchorreg_rgbd::loaders::discover::open_dataset_with;
use anchorreg_rgbd::loaders::{Sequence, threedmatch};
use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence, scene_seed};
use anchorreg_rgbd::samples;
use anchorreg_rgbd::sampling::{ClipRef, ClipSampler};
use anchorreg_rgbd::writer::RenderManifest;
use anchorreg_rgbd::{Clip, RgbdError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::TrainerError;
use crate::config::{SourceConfig, TrainConfig};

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

/// The training sequences of a configuration without `data.sources` (see the module
/// docs for the choice).
pub fn training_sequences(config: &TrainConfig) -> Result<Sequences, TrainerError> {
    let data = &config.data;
    if let Some(dir) = &data.dataset {
        return Ok(Sequences::Loaded(open_dataset_with(Path::new(dir), true)?));
    }
    synthetic_training_sequences(config)
}

/// The synthetic training scenes: a rendered set in `data.synthetic_dir` when it holds
/// enough, else generated in memory.
fn synthetic_training_sequences(config: &TrainConfig) -> Result<Sequences, TrainerError> {
    let data = &config.data;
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

/// The directory of a source that reads a dataset, `None` for the synthetic scenes.
fn source_dir(source: &SourceConfig) -> Result<Option<PathBuf>, TrainerError> {
    if let Some(path) = &source.path {
        return Ok(Some(PathBuf::from(path)));
    }
    let Some(name) = &source.optional else {
        return Ok(None);
    };
    if !samples::is_optional_shared(name) {
        return Err(TrainerError::Config {
            reason: format!(
                "source {}: `{name}` is not an optional data set (known: {:?}); give its \
                 directory as `path`",
                source.name,
                samples::OPTIONAL_SHARED
            ),
        });
    }
    samples::optional_shared_dir(name)
        .map(Some)
        .ok_or_else(|| TrainerError::Data {
            reason: format!(
                "source {}: the optional data set `{name}` is not beside this checkout; \
                 this step needs it (see the README's optional data)",
                source.name
            ),
        })
}

/// The sequences of `source`, restricted to its frame range; datasets are opened with
/// their poses only when `with_poses` (validation).
fn source_sequences(
    config: &TrainConfig,
    source: &SourceConfig,
    with_poses: bool,
    synthetic_seed: u64,
) -> Result<Sequences, TrainerError> {
    let sequences = match source_dir(source)? {
        Some(dir) => {
            let opened = open_dataset_with(&dir, !with_poses)
                .map_err(data_error(format!("source {}", source.name)))?;
            Sequences::Loaded(opened)
        }
        None if with_poses => Sequences::synthetic(
            synthetic_seed,
            config.data.synthetic_scenes.clamp(1, 4),
            config.data.synthetic_frames,
            2 * config.data.image_size,
        )?,
        None => synthetic_training_sequences(config)?,
    };
    let Some([start, end]) = source.frames else {
        return Ok(sequences);
    };
    match sequences {
        Sequences::Loaded(list) => list
            .iter()
            .map(|s| {
                s.restrict(start, end.min(s.len()))
                    .map_err(data_error(format!("source {}", source.name)))
            })
            .collect::<Result<Vec<_>, _>>()
            .map(Sequences::Loaded),
        Sequences::Synthetic(_) => Err(TrainerError::Config {
            reason: format!(
                "source {}: a frame range applies to a dataset, not to the synthetic scenes",
                source.name
            ),
        }),
    }
}

/// The sampler of a configuration's clips without `data.sources`.
pub fn sampler(config: &TrainConfig) -> ClipSampler {
    ClipSampler {
        views: config.data.views,
        gap: config.data.frame_gap,
        start_stride: 1,
    }
}

/// One source's sequences and the order its clips are drawn in.
struct Part {
    name: String,
    seed: u64,
    sequences: Sequences,
    sampler: ClipSampler,
    lengths: Vec<usize>,
    weight: f64,
    epoch: Option<(usize, Vec<ClipRef>)>,
}

impl Part {
    fn new(
        name: String,
        sequences: Sequences,
        sampler: ClipSampler,
        weight: f64,
        seed: u64,
    ) -> Result<Self, TrainerError> {
        let lengths = sequences.lengths();
        let mut part = Self {
            name,
            seed,
            sequences,
            sampler,
            lengths,
            weight,
            epoch: None,
        };
        if part.epoch_clips(0)?.is_empty() {
            return Err(TrainerError::Data {
                reason: format!(
                    "source {}: no sequence (lengths {:?}) has the {} frames a clip of {} \
                     views {} apart spans",
                    part.name,
                    part.lengths,
                    sampler.span(),
                    sampler.views,
                    sampler.gap
                ),
            });
        }
        Ok(part)
    }

    fn epoch_clips(&mut self, epoch: usize) -> Result<&[ClipRef], TrainerError> {
        if self.epoch.as_ref().map(|(e, _)| *e) != Some(epoch) {
            let seed = self.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            let clips = self
                .sampler
                .epoch(&self.lengths, seed)
                .map_err(data_error(format!("clip sampling of {}", self.name)))?;
            self.epoch = Some((epoch, clips));
        }
        Ok(self
            .epoch
            .as_ref()
            .map(|(_, c)| c.as_slice())
            .unwrap_or(&[]))
    }

    /// Clip `index` of the part's sequence of shuffled epochs.
    fn clip_ref(&mut self, index: usize) -> Result<ClipRef, TrainerError> {
        let n = self.epoch_clips(0)?.len();
        Ok(self.epoch_clips(index / n)?[index % n].clone())
    }
}

/// The source a step of a mixed run draws from, as a uniform number in `[0, 1)` that
/// depends on the seed and the step alone.
fn mixing_draw(seed: u64, step: usize) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0B1E_D50C ^ (step as u64).rotate_left(17));
    rng.random::<f64>()
}

/// Training clips in the order of the module docs.
pub struct ClipSource {
    parts: Vec<Part>,
    seed: u64,
    augmentation: Option<Augmentation>,
}

impl ClipSource {
    /// A source over `sequences`; fails when no sequence is long enough for one clip.
    pub fn new(
        sequences: Sequences,
        sampler: ClipSampler,
        seed: u64,
    ) -> Result<Self, TrainerError> {
        Ok(Self {
            parts: vec![Part::new("training".into(), sequences, sampler, 1.0, seed)?],
            seed,
            augmentation: None,
        })
    }

    /// The training source of a configuration: its sources mixed by weight, or the one
    /// source of the module docs; frames augmented where the configuration says.
    pub fn from_config(config: &TrainConfig) -> Result<Self, TrainerError> {
        let seed = config.optim.seed;
        let mut source = if config.data.sources.is_empty() {
            Self::new(training_sequences(config)?, sampler(config), seed)?
        } else {
            let parts = config
                .data
                .sources
                .iter()
                .map(|s| {
                    let sampler = ClipSampler {
                        views: config.data.views,
                        gap: s.frame_gap,
                        start_stride: 1,
                    };
                    Part::new(
                        s.name.clone(),
                        source_sequences(config, s, false, seed)?,
                        sampler,
                        s.weight,
                        seed,
                    )
                })
                .collect::<Result<Vec<_>, _>>()?;
            Self {
                parts,
                seed,
                augmentation: None,
            }
        };
        source.augmentation = config.data.augmentation;
        Ok(source)
    }

    /// The names of the sources, in the order of [`ClipRef`]'s `source`.
    pub fn source_names(&self) -> Vec<&str> {
        self.parts.iter().map(|p| p.name.as_str()).collect()
    }

    /// Clips per epoch (of the first source when several are mixed).
    pub fn clips_per_epoch(&mut self) -> Result<usize, TrainerError> {
        Ok(self.parts[0].epoch_clips(0)?.len())
    }

    /// Which source and clip training step `step` uses. With one source, clip `s mod n`
    /// of epoch `s / n`; with several, the source is drawn by weight from the seed and
    /// the step, and the clip is that source's clip at position `step` of its epochs.
    pub fn clip_ref(&mut self, step: usize) -> Result<(usize, ClipRef), TrainerError> {
        let seed = self.seed;
        let part = if self.parts.len() == 1 {
            0
        } else {
            let total: f64 = self.parts.iter().map(|p| p.weight).sum();
            let mut u = mixing_draw(seed, step) * total;
            let mut chosen = self.parts.len() - 1;
            for (k, p) in self.parts.iter().enumerate() {
                if u < p.weight {
                    chosen = k;
                    break;
                }
                u -= p.weight;
            }
            chosen
        };
        Ok((part, self.parts[part].clip_ref(step)?))
    }

    /// The frames of training step `step`'s clip (augmented where configured), with the
    /// index of the source it came from.
    pub fn clip(&mut self, step: usize) -> Result<(usize, ClipRef, Clip), TrainerError> {
        let (part, r) = self.clip_ref(step)?;
        let mut clip = self.parts[part].sequences.clip(&r)?;
        if let Some(augmentation) = &self.augmentation {
            for (view, frame) in clip.frames.iter_mut().enumerate() {
                let mut rng = ChaCha8Rng::seed_from_u64(
                    self.seed ^ 0xA06_3E47 ^ ((step as u64) << 8) ^ view as u64,
                );
                *frame = augmentation
                    .apply(frame, &mut rng)
                    .map_err(data_error(format!("augmenting view {view} of step {step}")))?;
            }
        }
        Ok((part, r, clip))
    }
}

/// `count` held-out clips. With `data.validation`, clips of that source opened with its
/// ground truth (which only the validation metrics read), drawn by a fixed seed; without
/// it, synthetic scenes whose seeds differ from every training scene's, rendered like the
/// training ones.
pub fn validation_clips(config: &TrainConfig, count: usize) -> Result<Vec<Clip>, TrainerError> {
    let salt = config.optim.seed ^ VALIDATION_SALT;
    if let Some(source) = &config.data.validation {
        let sampler = ClipSampler {
            views: config.data.views,
            gap: source.frame_gap,
            start_stride: 1,
        };
        let sequences = source_sequences(config, source, true, salt)?;
        let refs = sampler
            .sample(&sequences.lengths(), count, salt)
            .map_err(data_error(format!("validation clips of {}", source.name)))?;
        return refs.iter().map(|r| sequences.clip(r)).collect();
    }
    let sampler = sampler(config);
    let frames = config.data.synthetic_frames.max(sampler.span());
    let scenes = count.clamp(1, 4);
    let sequences = Sequences::synthetic(salt, scenes, frames, 2 * config.data.image_size)?;
    let refs = sampler
        .sample(&sequences.lengths(), count, salt)
        .map_err(data_error("validation clip sampling"))?;
    refs.iter().map(|r| sequences.clip(r)).collect()
}
