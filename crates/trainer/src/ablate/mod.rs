//! The paper's ablation and baseline table: every variant trained from the same base
//! configuration (same data and number of steps) at each of several seeds and evaluated
//! on the same pairs.
//!
//! Variants ([`VARIANTS`]): the paper's method with every component (Ours) and with one
//! removed (Ours-DE, Ours-SC, Ours-GC, Ours-PE); SyncMatch and the paper's modules added to
//! it (SyncM, SyncM+PE, SyncM+GC, SyncM+DE+SC with ground-truth anchors). The SyncMatch
//! rows train with the distance embedding off except SyncM+DE+SC, which is the point of
//! that row. The Ours rows train the running-pose reading of the pose update; "Ours (Kabsch
//! retraction)" and its removals (DE, SC, GC) the Kabsch-update reading, the presets'
//! default. [`SYNCM_EQUAL_TIME`] is SyncM trained for as many seconds as Ours (SyncM's
//! step is several times cheaper, so a fixed step budget favours neither fairly).
//!
//! [`run_ablation`] does, per seed and variant, resumably:
//! 1. derive the configuration ([`variant_config`] of the base at that seed) and train it
//!    into `OUT/seed-K/<slug>/` through [`crate::train::run`]: resumed from the latest
//!    checkpoint when one exists, skipped when it is already at the step budget;
//! 2. evaluate the final checkpoint on every evaluation set with the training-time path
//!    ([`crate::eval::Method::Training`], the only path the baselines have), and the Ours
//!    variants also with the paper's test-time path ([`anchorreg::registrar::Registrar`]);
//!    results are cached in `OUT/seed-K/<slug>/eval/` by checkpoint step and pair list.
//!
//! A run directory keeps its `steps.jsonl`, `config.toml` and `eval/` beside its
//! checkpoints; with the checkpoints removed it is a recorded run, which the table still
//! reads (so the table can build up over several machines, each committing its runs'
//! records).
//!
//! The evaluation sets are a held-out rendered set (written once to `OUT/heldout/` in the
//! layout of `anchorreg-render` from the base configuration's seed, whatever the training
//! seeds; scene seeds disjoint from the training scenes', pairs `frames[::gap]`) and,
//! optionally, real sequences (sliding pairs). The tables ([`table`]) go to
//! `OUT/ablation.md` and `OUT/ablation.json`, with the identity pose and any merged
//! reference summaries (the classical peers') as reference rows.

pub mod table;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anchorreg_rgbd::FramePair;
use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence, scene_seed};
use anchorreg_rgbd::sampling::{sliding_pairs, urr_test_pairs};
use anchorreg_rgbd::writer::{RenderManifest, SceneEntry, SequenceWriter};
use serde::{Deserialize, Serialize};

pub use table::{
    AblationReport, AblationRow, AblationTable, Comparison, TrainedRun, comparisons, markdown,
};

use crate::TrainerError;
use crate::config::{Components, Method, TrainConfig};
use crate::eval::{
    self, PairRecord, evaluate_pair, load_model, merge_summaries, summarize_records,
};
use anchorreg::pipeline::inner::PoseUpdateForm;
use anchorreg::registrar::{Registrar, RegistrarConfig};
use anchorreg_rgbd::writer::write_atomic;

use crate::progress::{NoProgress, Progress};
use crate::train::checkpoint;
use crate::train::log::read_steps;
use crate::train::{TrainRunOptions, run};
use anchorreg_rgbd::loaders::discover::open_dataset;

/// Default training steps per variant: about 20 minutes of an Ours variant of the CPU
/// preset on 2 idle cores (about 3 s per full step), a minute or two of the SyncMatch rows.
/// 120 steps (the first table) left the SC, DE and PE rows within noise of each other.
pub const DEFAULT_STEPS: usize = 400;
/// Default anchor warm-up of the ablation runs: the CPU preset's 50, which leaves 350 of
/// the 400 steps to the full pipeline.
pub const DEFAULT_WARMUP: usize = 50;
/// Checkpoint interval of the ablation runs (fixed, so that a budget may grow on resume).
pub const CHECKPOINT_EVERY: usize = 50;
/// Salt of the held-out scene seeds (the training scenes use `scene_seed(seed, i)`).
const HELDOUT_SALT: u64 = 0xAB1A_7E00_0000_0001;

/// One row of the ablation table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Variant {
    /// The row name as in the paper's table.
    pub name: &'static str,
    /// Directory name of its run.
    pub slug: &'static str,
    /// The method trained.
    pub method: Method,
    /// The components on.
    pub components: Components,
    /// The pose-update form, where the variant sets one (`None`: the base's). The Ours
    /// rows pin the form they were trained with, so that their recorded runs keep their
    /// meaning whatever the base preset's default.
    pub pose_update: Option<PoseUpdateForm>,
}

const fn without(
    distance_embedding: bool,
    spatial_coherence: bool,
    geometric_cost: bool,
    pose_block: bool,
) -> Components {
    Components {
        distance_embedding,
        spatial_coherence,
        geometric_cost,
        pose_block,
    }
}

/// The rows of the paper's ablation table, in its order, with the Ours rows under the
/// running-pose reading of the paper's pose update (`T^t Exp(dT)`, the Kabsch estimate only
/// the GRU's observation), then Ours under the Kabsch-update reading (the GRU's step
/// retracts the weighted-Kabsch pose of the iteration, `Kabsch(M) Exp(dT)`), which is the
/// presets' default since the two were compared here (docs/method.md), and its removals of
/// DE, SC and GC. Ours-PE has no GRU update, so it is the same under either reading.
pub const VARIANTS: [Variant; 13] = [
    Variant {
        name: "Ours",
        slug: "ours",
        method: Method::Ours,
        components: Components::ALL,
        pose_update: Some(PoseUpdateForm::Paper),
    },
    Variant {
        name: "Ours-DE",
        slug: "ours-de",
        method: Method::Ours,
        components: without(false, true, true, true),
        pose_update: Some(PoseUpdateForm::Paper),
    },
    Variant {
        name: "Ours-SC",
        slug: "ours-sc",
        method: Method::Ours,
        components: without(true, false, true, true),
        pose_update: Some(PoseUpdateForm::Paper),
    },
    Variant {
        name: "Ours-GC",
        slug: "ours-gc",
        method: Method::Ours,
        components: without(true, true, false, true),
        pose_update: Some(PoseUpdateForm::Paper),
    },
    Variant {
        name: "Ours-PE",
        slug: "ours-pe",
        method: Method::Ours,
        components: without(true, true, true, false),
        pose_update: Some(PoseUpdateForm::Paper),
    },
    Variant {
        name: "SyncM",
        slug: "syncm",
        method: Method::SyncMatch,
        components: without(false, true, true, true),
        pose_update: None,
    },
    Variant {
        name: "SyncM+PE",
        slug: "syncm-pe",
        method: Method::SyncMatchPe,
        components: without(false, true, true, true),
        pose_update: None,
    },
    Variant {
        name: "SyncM+GC",
        slug: "syncm-gc",
        method: Method::SyncMatchGc,
        components: without(false, true, true, true),
        pose_update: None,
    },
    Variant {
        name: "SyncM+DE+SC",
        slug: "syncm-de-sc",
        method: Method::SyncMatchDeSc,
        components: Components::ALL,
        pose_update: None,
    },
    Variant {
        name: "Ours (Kabsch retraction)",
        slug: "ours-kr",
        method: Method::Ours,
        components: Components::ALL,
        pose_update: Some(PoseUpdateForm::KabschRetraction),
    },
    Variant {
        name: "Ours (Kabsch retraction)-DE",
        slug: "ours-kr-de",
        method: Method::Ours,
        components: without(false, true, true, true),
        pose_update: Some(PoseUpdateForm::KabschRetraction),
    },
    Variant {
        name: "Ours (Kabsch retraction)-SC",
        slug: "ours-kr-sc",
        method: Method::Ours,
        components: without(true, false, true, true),
        pose_update: Some(PoseUpdateForm::KabschRetraction),
    },
    Variant {
        name: "Ours (Kabsch retraction)-GC",
        slug: "ours-kr-gc",
        method: Method::Ours,
        components: without(true, true, false, true),
        pose_update: Some(PoseUpdateForm::KabschRetraction),
    },
];

/// SyncM trained for as many seconds as Ours at the same seed (its step budget from
/// [`EqualTimeBudget`]).
pub const SYNCM_EQUAL_TIME: Variant = Variant {
    name: "SyncM (equal time)",
    slug: "syncm-equal-time",
    method: Method::SyncMatch,
    components: without(false, true, true, true),
    pose_update: None,
};

/// The variant named `key` (its slug or its table name, case-insensitive).
pub fn variant(key: &str) -> Result<Variant, TrainerError> {
    VARIANTS
        .iter()
        .find(|v| v.slug.eq_ignore_ascii_case(key) || v.name.eq_ignore_ascii_case(key))
        .copied()
        .ok_or_else(|| TrainerError::Config {
            reason: format!(
                "unknown ablation variant {key:?}; one of {}",
                VARIANTS.map(|v| v.slug).join(", ")
            ),
        })
}

/// The configuration of `variant`: `base` with the variant's method and components, the
/// step budget `steps`, the anchor warm-up `warmup` and a checkpoint
/// every [`CHECKPOINT_EVERY`] steps (and at the end). The runs do not validate; they are
/// evaluated afterwards. Everything else (seed, data, pipeline sizes) is the base's.
pub fn variant_config(
    base: &TrainConfig,
    variant: &Variant,
    steps: usize,
    warmup: usize,
) -> TrainConfig {
    let mut config = base.clone();
    config.method = variant.method;
    config.components = variant.components;
    if let Some(form) = variant.pose_update {
        config.pipeline.pose_update = form;
    }
    config.optim.steps = steps;
    // Fixed, not derived from `steps`: a run resumed with a larger budget must have the
    // configuration it was written with (only `optim.steps` may differ).
    config.optim.checkpoint_every = CHECKPOINT_EVERY;
    config.pipeline.anchor_warmup_steps = warmup;
    config
}

/// The held-out rendered set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeldoutSpec {
    /// Scenes (one sequence each).
    pub scenes: usize,
    /// Frames per scene.
    pub frames: usize,
    /// Frames between the two frames of a pair (UR&R pairs `frames[::gap]`).
    pub gap: usize,
}

/// A real sequence evaluated with sliding pairs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExtraSet {
    /// The table's name of the set.
    pub name: String,
    /// The sequence directory (any layout [`open_dataset`] reads).
    pub dir: PathBuf,
    /// Frames between the two frames of a pair.
    pub gap: usize,
    /// Summaries merged as reference rows (the classical peers' `summary.json` on the same
    /// pairs); missing files are skipped with a note.
    pub references: Vec<PathBuf>,
}

/// What [`run_ablation`] does.
#[derive(Debug, Clone)]
pub struct AblationOptions {
    /// The base configuration (e.g. `configs/cpu.toml`).
    pub base: TrainConfig,
    /// The output directory (`OUT/<slug>/` per variant, `OUT/heldout/`, the tables).
    pub out: PathBuf,
    /// Training steps per variant.
    pub steps: usize,
    /// Anchor warm-up steps of the Ours variants.
    pub warmup: usize,
    /// The variants to run, in table order.
    pub variants: Vec<Variant>,
    /// The held-out rendered set.
    pub heldout: HeldoutSpec,
    /// Reference summaries on the held-out pairs (missing files are skipped).
    pub heldout_references: Vec<PathBuf>,
    /// Real sequences evaluated beside the held-out set.
    pub extra: Vec<ExtraSet>,
    /// Also evaluate the Ours variants with the paper's test-time path.
    pub test_time: bool,
    /// Where the networks train and run.
    pub device: tch::Device,
    /// Training seeds (every variant trains once per seed; empty: the base's seed).
    pub seeds: Vec<u64>,
    /// Also train SyncM for as long as Ours trained at the same seed (the
    /// [`SYNCM_EQUAL_TIME`] row; needs the `ours` and `syncm` variants, in that order).
    pub equal_time: bool,
}

/// Training of one variant as it stands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainedVariant {
    /// Steps done.
    pub steps: usize,
    /// Steps skipped (non-finite or rejected by a kernel).
    pub skipped: usize,
    /// Seconds of all logged steps (the training cost).
    pub train_seconds: f64,
    /// The checkpoint evaluated (`None` for a recorded run: its log and evaluations kept,
    /// its checkpoints not).
    pub checkpoint: Option<PathBuf>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainerError + '_ {
    move |source| TrainerError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Renders the held-out set into `dir` unless a complete one is there: `spec.scenes`
/// scenes of `spec.frames` frames at `size` pixels (square, as the training scenes), scene
/// seeds `scene_seed(seed ^ salt, i)`, which no training scene has.
pub fn ensure_heldout(
    dir: &Path,
    spec: &HeldoutSpec,
    seed: u64,
    size: u32,
) -> Result<(), TrainerError> {
    ensure_rendered(dir, seed ^ HELDOUT_SALT, spec.scenes, spec.frames, size)
}

/// Renders `scenes` synthetic scenes of `frames` frames at `size` x `size` pixels into
/// `dir` in the layout of `anchorreg-render` (`scene-XXXX/` sequence directories and
/// `manifest.json`, scene `i` seeded by `scene_seed(base_seed, i)`), unless the manifest
/// there already describes exactly that set.
pub fn ensure_rendered(
    dir: &Path,
    base_seed: u64,
    scenes: usize,
    frames: usize,
    size: u32,
) -> Result<(), TrainerError> {
    if let Ok(m) = RenderManifest::read(dir)
        && m.seed == base_seed
        && m.width == size
        && m.scenes.len() == scenes
        && m.scenes.iter().all(|s| s.frames == frames)
    {
        return Ok(());
    }
    let data = |e: anchorreg_rgbd::RgbdError| TrainerError::Data {
        reason: format!("rendering scenes into {}: {e}", dir.display()),
    };
    let settings = RenderSettings::square(size).map_err(data)?;
    let config = SequenceConfig::for_image(size, size);
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let mut manifest = RenderManifest {
        generator: format!("anchorreg-trainer {}", env!("CARGO_PKG_VERSION")),
        seed: base_seed,
        width: size,
        height: size,
        camera: settings.camera,
        noise: settings.noise,
        depth_range: [settings.min_depth, settings.max_depth],
        fps: config.trajectory.fps,
        textures: None,
        scenes: Vec::with_capacity(scenes),
    };
    for i in 0..scenes {
        let name = format!("scene-{i:04}");
        let seed = scene_seed(base_seed, i as u64);
        let sequence =
            SyntheticSequence::generate(seed, frames, &settings, &config, None).map_err(data)?;
        let writer = SequenceWriter::create(&dir.join(&name), &settings.camera).map_err(data)?;
        for k in 0..frames {
            writer
                .write_frame(k, &sequence.frame(k).map_err(data)?)
                .map_err(data)?;
        }
        manifest.scenes.push(SceneEntry { name, seed, frames });
    }
    manifest.write(dir).map_err(data)?;
    Ok(())
}

/// Copies a trained variant's latest checkpoint of `run_dir` into `dest` in the layout of
/// `models/default/` (`network.safetensors`, `network.json`, `train-config.toml`), which
/// [`crate::eval::load_model`] reads. Returns the step of the copied checkpoint.
pub fn export_model(run_dir: &Path, dest: &Path) -> Result<usize, TrainerError> {
    let latest = checkpoint::latest(run_dir)?.ok_or_else(|| TrainerError::Data {
        reason: format!("{} holds no checkpoint to export", run_dir.display()),
    })?;
    let state = checkpoint::read_state(&latest)?;
    std::fs::create_dir_all(dest).map_err(io(dest))?;
    for name in ["network.safetensors", "network.json"] {
        let from = latest.join(name);
        let bytes = std::fs::read(&from).map_err(io(&from))?;
        write_atomic(&dest.join(name), &bytes)?;
    }
    let header = format!(
        "# {} trained for {} steps by anchorreg-ablate (run {}).\n",
        crate::baselines::method_name(state.config.method),
        state.step,
        run_dir.display()
    );
    write_atomic(
        &dest.join("train-config.toml"),
        (header + &state.config.to_toml()).as_bytes(),
    )?;
    Ok(state.step)
}

/// The test-time settings of the ablation's `test-time` rows: the training input size
/// and 50 coarse Sinkhorn iterations (pinned, so the table does not move with the library's
/// defaults), the rest as [`RegistrarConfig::default`].
pub fn ablation_registrar_config(image_size: u32) -> RegistrarConfig {
    RegistrarConfig {
        image_size,
        coarse_iterations: 50,
        ..RegistrarConfig::default()
    }
}

/// The pairs of an evaluation set, loaded: `(sequence name, i, j, frames)`.
struct PairSet {
    name: String,
    protocol: String,
    pairs: Vec<(String, usize, usize, FramePair)>,
}

impl PairSet {
    fn load(name: &str, dir: &Path, gap: usize, sliding: bool) -> Result<Self, TrainerError> {
        let sequences = open_dataset(dir)?;
        let mut pairs = Vec::new();
        for sequence in &sequences {
            let list = if sliding {
                sliding_pairs(sequence.len(), gap)
            } else {
                urr_test_pairs(sequence.len(), gap)
            }
            .map_err(|e| TrainerError::Data {
                reason: format!("pairs of {}: {e}", sequence.name()),
            })?;
            for (i, j) in list {
                let pair = sequence.load_pair(i, j).map_err(|e| TrainerError::Data {
                    reason: format!("pair ({i}, {j}) of {}: {e}", sequence.name()),
                })?;
                pairs.push((sequence.name().to_string(), i, j, pair));
            }
        }
        if pairs.is_empty() {
            return Err(TrainerError::Data {
                reason: format!("{} gives no pair at gap {gap}", dir.display()),
            });
        }
        let protocol = if sliding {
            format!("sliding pairs (k, k + {gap})")
        } else {
            format!("pairs frames[::{gap}]")
        };
        Ok(Self {
            name: name.to_string(),
            protocol,
            pairs,
        })
    }

    /// A key of the pair list, stored with cached results.
    fn key(&self) -> String {
        let mut key = format!("{}:", self.name);
        for (s, i, j, _) in &self.pairs {
            key.push_str(&format!("{s}/{i}-{j};"));
        }
        key
    }

    fn evaluate(&self, method: &eval::Method<'_>) -> Result<Vec<PairRecord>, TrainerError> {
        self.pairs
            .iter()
            .map(|(s, i, j, pair)| {
                let mut r = evaluate_pair(method, &pair.source, &pair.target, *i, *j)?;
                r.sequence = Some(s.clone());
                Ok(r)
            })
            .collect()
    }
}

/// A cached evaluation of one checkpoint on one set by one path.
/// A cached evaluation of one checkpoint on one set by one path.
#[derive(Serialize, Deserialize)]
struct CachedEval {
    step: usize,
    key: String,
    records: Vec<PairRecord>,
}

/// The records cached at `path` for checkpoint `step` and pair-list `key`, if there are.
fn read_cached(path: &Path, step: usize, key: &str) -> Option<Vec<PairRecord>> {
    let text = std::fs::read_to_string(path).ok()?;
    let cached = serde_json::from_str::<CachedEval>(&text).ok()?;
    (cached.step == step && cached.key == key).then_some(cached.records)
}

fn write_cached(
    path: &Path,
    step: usize,
    key: &str,
    records: &[PairRecord],
) -> Result<(), TrainerError> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    let cached = CachedEval {
        step,
        key: key.to_string(),
        records: records.to_vec(),
    };
    let json = serde_json::to_string(&cached).map_err(|e| TrainerError::Data {
        reason: format!("serializing {}: {e}", path.display()),
    })?;
    write_atomic(path, json.as_bytes())?;
    Ok(())
}

/// What the steps log of `run_dir` records: `(steps, skipped, seconds)`, `None` without a
/// log.
fn logged_training(run_dir: &Path) -> Option<(usize, usize, f64)> {
    let steps = read_steps(&run_dir.join("steps.jsonl")).ok()?;
    let done = steps.iter().map(|s| s.step + 1).max().unwrap_or(0);
    let skipped = steps.iter().filter(|s| s.skipped.is_some()).count();
    let seconds = steps.iter().map(|s| s.seconds.total).sum();
    Some((done, skipped, seconds))
}

/// Trains `config` in `run_dir` up to its step budget (resuming; nothing to do when the
/// latest checkpoint is already there). A run directory with no checkpoint whose steps log
/// reaches the budget is a recorded run (its log and evaluations kept, its checkpoints
/// not): it is not trained again, and is evaluated from its cached records only.
fn train_variant(
    config: &TrainConfig,
    run_dir: &Path,
    device: tch::Device,
) -> Result<TrainedVariant, TrainerError> {
    let latest = checkpoint::latest(run_dir)?;
    if latest.is_none()
        && let Some((steps, skipped, train_seconds)) = logged_training(run_dir)
        && steps >= config.optim.steps
    {
        return Ok(TrainedVariant {
            steps,
            skipped,
            train_seconds,
            checkpoint: None,
        });
    }
    let done = match &latest {
        Some(dir) => Some(checkpoint::read_state(dir)?.step),
        None => None,
    };
    if done.is_none_or(|s| s < config.optim.steps) {
        let options = TrainRunOptions {
            resume: latest.is_some(),
            steps: Some(config.optim.steps),
            validation_clips: 0,
            device,
            amend: Default::default(),
        };
        let summary = run(config, run_dir, &options)?;
        if summary.stopped {
            return Err(TrainerError::Config {
                reason: format!(
                    "{} was stopped by its {} file at step {}; run the ablation again to \
                     resume",
                    run_dir.display(),
                    crate::train::STOP_FILE,
                    summary.end_step
                ),
            });
        }
    }
    let checkpoint = checkpoint::latest(run_dir)?.ok_or_else(|| TrainerError::Data {
        reason: format!("{} holds no checkpoint after training", run_dir.display()),
    })?;
    let state = checkpoint::read_state(&checkpoint)?;
    let train_seconds = logged_training(run_dir).map_or(0.0, |(_, _, s)| s);
    Ok(TrainedVariant {
        steps: state.step,
        skipped: state.skipped,
        train_seconds,
        checkpoint: Some(checkpoint),
    })
}

/// The step budget of the equal-time SyncMatch run, fixed when first computed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EqualTimeBudget {
    /// Steps of the equal-time run.
    pub steps: usize,
    /// Seconds of the Ours run's logged steps.
    pub ours_seconds: f64,
    /// Median seconds of a step of the equal-steps SyncM run.
    pub syncm_seconds_per_step: f64,
}

/// The budget of `dir`'s equal-time run: read from `dir/budget.json`, else
/// `ceil(ours_seconds / median SyncM step)` (at least `min_steps`) written there, so that a
/// resumed run keeps its budget whatever the machine's load is later. The median step
/// time, not the mean, so that a step slowed by other work does not shorten the budget.
fn equal_time_budget(
    dir: &Path,
    ours: &TrainedVariant,
    syncm_dir: &Path,
    min_steps: usize,
) -> Result<EqualTimeBudget, TrainerError> {
    let path = dir.join("budget.json");
    if let Ok(text) = std::fs::read_to_string(&path) {
        return serde_json::from_str(&text).map_err(|e| TrainerError::Data {
            reason: format!("reading {}: {e}", path.display()),
        });
    }
    let steps = read_steps(&syncm_dir.join("steps.jsonl"))?;
    let seconds: Vec<f64> = steps.iter().map(|s| s.seconds.total).collect();
    let per_step = anchorreg_geometry::metrics::median(&seconds);
    if !(per_step.is_finite() && per_step > 0.0 && ours.train_seconds > 0.0) {
        return Err(TrainerError::Data {
            reason: format!(
                "no equal-time budget from {} ({per_step} s a SyncM step) and {} s of Ours",
                syncm_dir.display(),
                ours.train_seconds
            ),
        });
    }
    let budget = EqualTimeBudget {
        steps: ((ours.train_seconds / per_step).ceil() as usize).max(min_steps),
        ours_seconds: ours.train_seconds,
        syncm_seconds_per_step: per_step,
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let json = serde_json::to_string_pretty(&budget).map_err(|e| TrainerError::Data {
        reason: format!("serializing {}: {e}", path.display()),
    })?;
    write_atomic(&path, json.as_bytes())?;
    Ok(budget)
}

/// Trains and evaluates every variant of `options` and writes `OUT/ablation.md` and
/// `OUT/ablation.json` (module docs). Returns the report.
pub fn run_ablation(options: &AblationOptions) -> Result<AblationReport, TrainerError> {
    run_ablation_with_progress(options, &NoProgress)
}

/// The run directory of `slug` at `seed`.
pub fn run_dir(out: &Path, seed: u64, slug: &str) -> PathBuf {
    out.join(format!("seed-{seed}")).join(slug)
}

/// The base configuration at `seed`: the seed of initialization, clip order, augmentation
/// and synthetic scenes. Synthetic scenes are read from `OUT/seed-K/train-scenes` where a
/// complete set of that seed was rendered there, else generated in memory from the seed, so
/// that a rendered set of another seed (the base's `synthetic_dir`) is never mixed in.
fn seeded_base(options: &AblationOptions, seed: u64) -> TrainConfig {
    let mut base = options.base.clone();
    base.optim.seed = seed;
    base.data.synthetic_dir = options
        .out
        .join(format!("seed-{seed}"))
        .join("train-scenes")
        .to_string_lossy()
        .into_owned();
    base
}

/// A loaded checkpoint: behind the test-time registrar (which owns the network) for the
/// Ours variants, the bare network for the rest.
struct LoadedVariant {
    network: Result<Registrar, anchorreg_network::FeatureNetwork>,
    config: TrainConfig,
}

fn not_loaded(dir: &Path) -> TrainerError {
    TrainerError::Data {
        reason: format!("the checkpoint of {} did not load", dir.display()),
    }
}

/// Evaluation rows of one trained run on every set: `(training row, test-time row)`.
type VariantRows = Vec<(AblationRow, Option<AblationRow>)>;

/// Evaluates `trained` (variant `v` at `seed`, in `dir`) on every set, through the cache.
/// The checkpoint is loaded only where a cached record is missing.
#[allow(clippy::too_many_arguments)]
fn evaluate_variant(
    options: &AblationOptions,
    sets: &[(PairSet, Vec<PathBuf>)],
    v: &Variant,
    seed: u64,
    dir: &Path,
    trained: &TrainedVariant,
    registrar_config: &RegistrarConfig,
    bar: &dyn Progress,
) -> Result<VariantRows, TrainerError> {
    let test_time = options.test_time && v.method == Method::Ours;
    let mut loaded: Option<LoadedVariant> = None;
    let load = |loaded: &mut Option<LoadedVariant>| -> Result<(), TrainerError> {
        if loaded.is_some() {
            return Ok(());
        }
        let checkpoint = trained
            .checkpoint
            .as_ref()
            .ok_or_else(|| TrainerError::Data {
                reason: format!(
                    "{} records its training but holds no checkpoint and no cached evaluation \
                 of every set; remove the directory to train it again",
                    dir.display()
                ),
            })?;
        let model = load_model(checkpoint, options.device)?;
        *loaded = Some(LoadedVariant {
            network: if test_time {
                Ok(Registrar::new(model.net, *registrar_config))
            } else {
                Err(model.net)
            },
            config: model.config,
        });
        Ok(())
    };
    let mut rows = Vec::new();
    for (set, _) in sets {
        let key = set.key();
        let slug = set.name.replace(' ', "-");
        bar.set_message(format!(
            "evaluating {} (seed {seed}) on {}",
            v.name, set.name
        ));
        let path = dir.join("eval").join(format!("{slug}-training.json"));
        let records = match read_cached(&path, trained.steps, &key) {
            Some(records) => records,
            None => {
                load(&mut loaded)?;
                let Some(model) = &loaded else {
                    return Err(not_loaded(dir));
                };
                // Borrowed for the training path only: the test-time path locks it.
                let guard;
                let net: &anchorreg_network::FeatureNetwork = match &model.network {
                    Ok(r) => {
                        guard = r.network();
                        &guard
                    }
                    Err(n) => n,
                };
                let records = set.evaluate(&eval::Method::Training {
                    net,
                    config: &model.config,
                })?;
                write_cached(&path, trained.steps, &key, &records)?;
                records
            }
        };
        let training = AblationRow {
            variant: v.name.to_string(),
            path: "training".into(),
            seed: Some(seed),
            summary: summarize_records(v.name, &records)?,
        };
        bar.inc(1);
        let mut test_time_row = None;
        if test_time {
            bar.set_message(format!(
                "evaluating {} (seed {seed}, test-time) on {}",
                v.name, set.name
            ));
            // The test-time settings are part of what the cached rows measured.
            let key = format!("{key}|{registrar_config:?}");
            let path = dir.join("eval").join(format!("{slug}-test-time.json"));
            let records = match read_cached(&path, trained.steps, &key) {
                Some(records) => records,
                None => {
                    load(&mut loaded)?;
                    let Some(LoadedVariant {
                        network: Ok(registrar),
                        ..
                    }) = &loaded
                    else {
                        return Err(not_loaded(dir));
                    };
                    let records = set.evaluate(&eval::Method::Registrar(registrar))?;
                    write_cached(&path, trained.steps, &key, &records)?;
                    records
                }
            };
            test_time_row = Some(AblationRow {
                variant: v.name.to_string(),
                path: "test-time".into(),
                seed: Some(seed),
                summary: summarize_records(v.name, &records)?,
            });
            bar.inc(1);
        }
        rows.push((training, test_time_row));
    }
    Ok(rows)
}

/// As [`run_ablation`], reporting each variant's training and evaluation to `progress`.
pub fn run_ablation_with_progress(
    options: &AblationOptions,
    progress: &dyn Progress,
) -> Result<AblationReport, TrainerError> {
    options.base.validate()?;
    if options.steps == 0 {
        return Err(TrainerError::Config {
            reason: "the ablation needs at least one training step per variant".into(),
        });
    }
    let seeds = if options.seeds.is_empty() {
        vec![options.base.optim.seed]
    } else {
        options.seeds.clone()
    };
    let has = |slug: &str| options.variants.iter().any(|v| v.slug == slug);
    if options.equal_time && !(has("ours") && has("syncm")) {
        return Err(TrainerError::Config {
            reason: "the equal-time row needs the `ours` and `syncm` variants: it trains SyncM \
                     for as long as Ours trained"
                .into(),
        });
    }
    let out = &options.out;
    std::fs::create_dir_all(out).map_err(io(out))?;
    let heldout_dir = out.join("heldout");
    let size = options.base.data.image_size;
    ensure_heldout(
        &heldout_dir,
        &options.heldout,
        options.base.optim.seed,
        2 * size,
    )?;
    let mut sets = vec![(
        PairSet::load(
            "held-out rendered",
            &heldout_dir,
            options.heldout.gap,
            false,
        )?,
        options.heldout_references.clone(),
    )];
    for extra in &options.extra {
        sets.push((
            PairSet::load(&extra.name, &extra.dir, extra.gap, true)?,
            extra.references.clone(),
        ));
    }

    let ours_count = options
        .variants
        .iter()
        .filter(|v| v.method == Method::Ours)
        .count();
    let paths_per_set = options.variants.len()
        + usize::from(options.equal_time)
        + if options.test_time { ours_count } else { 0 };
    let runs_per_seed = options.variants.len() + usize::from(options.equal_time);
    let bar = progress;
    bar.set_length((seeds.len() * (runs_per_seed + sets.len() * paths_per_set)) as u64);

    let registrar_config = RegistrarConfig {
        max_depth: options.base.data.max_depth,
        ..ablation_registrar_config(size)
    };
    let mut training = Vec::new();
    let mut variant_rows: Vec<Vec<AblationRow>> = vec![Vec::new(); sets.len()];
    let mut test_time_rows: Vec<Vec<AblationRow>> = vec![Vec::new(); sets.len()];
    for &seed in &seeds {
        let base = seeded_base(options, seed);
        let mut jobs: Vec<(Variant, usize)> = options
            .variants
            .iter()
            .map(|v| (*v, options.steps))
            .collect();
        let mut k = 0;
        while k < jobs.len() {
            let (v, steps) = jobs[k];
            k += 1;
            let config = variant_config(&base, &v, steps, options.warmup);
            let dir = run_dir(out, seed, v.slug);
            bar.set_message(format!("training {} (seed {seed}, {steps} steps)", v.name));
            let clock = Instant::now();
            let trained = train_variant(&config, &dir, options.device)?;
            bar.println(format!(
                "{} (seed {seed}): {} steps ({} skipped), {:.0} s of training in total, {:.0} s \
                 now",
                v.name,
                trained.steps,
                trained.skipped,
                trained.train_seconds,
                clock.elapsed().as_secs_f64()
            ));
            bar.inc(1);
            let rows = evaluate_variant(
                options,
                &sets,
                &v,
                seed,
                &dir,
                &trained,
                &registrar_config,
                bar,
            )?;
            for (s, (training_row, test_time_row)) in rows.into_iter().enumerate() {
                variant_rows[s].push(training_row);
                test_time_rows[s].extend(test_time_row);
            }
            training.push(TrainedRun {
                variant: v.name.to_string(),
                seed,
                trained,
            });
            if options.equal_time && v.slug == "syncm" {
                let ours = training
                    .iter()
                    .find(|r| r.seed == seed && r.variant == "Ours")
                    .map(|r| &r.trained);
                if let Some(ours) = ours {
                    let budget = equal_time_budget(
                        &run_dir(out, seed, SYNCM_EQUAL_TIME.slug),
                        ours,
                        &dir,
                        options.steps,
                    )?;
                    bar.println(format!(
                        "{} (seed {seed}): {} steps ({:.0} s of Ours at {:.3} s a SyncM step)",
                        SYNCM_EQUAL_TIME.name,
                        budget.steps,
                        budget.ours_seconds,
                        budget.syncm_seconds_per_step
                    ));
                    jobs.push((SYNCM_EQUAL_TIME, budget.steps));
                }
            }
        }
    }
    bar.finish();

    let mut tables = Vec::new();
    for (k, (set, references)) in sets.iter().enumerate() {
        let identity = summarize_records("identity", &set.evaluate(&eval::Method::Identity)?)?;
        let mut reference = vec![identity];
        let present: Vec<PathBuf> = references.iter().filter(|p| p.exists()).cloned().collect();
        let mut notes = merge_summaries(&mut reference, &present)?;
        for missing in references.iter().filter(|p| !p.exists()) {
            notes.push(format!(
                "reference {} not found, skipped",
                missing.display()
            ));
        }
        let mut rows = std::mem::take(&mut variant_rows[k]);
        rows.append(&mut test_time_rows[k]);
        // Table order: variants (then seeds) as given, each path together.
        let order = |name: &str| {
            options
                .variants
                .iter()
                .position(|v| v.name == name)
                .unwrap_or(options.variants.len())
        };
        rows.sort_by_key(|r| (r.path != "training", order(&r.variant), r.seed));
        rows.extend(reference.into_iter().map(|s| AblationRow {
            variant: s.method.clone(),
            path: "reference".into(),
            seed: None,
            summary: s,
        }));
        tables.push(AblationTable {
            dataset: set.name.clone(),
            protocol: set.protocol.clone(),
            pairs: set.pairs.len(),
            rows,
            notes,
        });
    }
    let report = AblationReport {
        schema: "anchorreg-ablation/2".into(),
        steps: options.steps,
        warmup: options.warmup,
        seeds,
        heldout: options.heldout.clone(),
        training,
        tables,
    };
    let json = serde_json::to_string_pretty(&report).map_err(|e| TrainerError::Data {
        reason: format!("serializing the ablation report: {e}"),
    })?;
    write_atomic(&out.join("ablation.json"), json.as_bytes())?;
    write_atomic(&out.join("ablation.md"), markdown(&report).as_bytes())?;
    Ok(report)
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_variant_differs_from_the_full_method_in_exactly_its_row() {
        let base = TrainConfig::cpu();
        let ours = variant_config(&base, &VARIANTS[0], 10, 3);
        assert_eq!(ours.components, Components::ALL);
        assert_eq!(ours.optim.steps, 10);
        assert_eq!(ours.pipeline.anchor_warmup_steps, 3);
        assert_eq!(ours.optim.seed, base.optim.seed);
        assert_eq!(ours.data, base.data);
        let off = |c: Components| {
            [
                !c.distance_embedding,
                !c.spatial_coherence,
                !c.geometric_cost,
                !c.pose_block,
            ]
            .iter()
            .filter(|x| **x)
            .count()
        };
        for v in VARIANTS[1..5].iter().chain(&VARIANTS[10..]) {
            assert_eq!(v.method, Method::Ours);
            assert_eq!(off(v.components), 1, "{}", v.name);
        }
        for v in &VARIANTS[10..] {
            assert_eq!(v.pose_update, variant("ours-kr").unwrap().pose_update);
        }
        let mut slugs: Vec<_> = VARIANTS.iter().map(|v| v.slug).collect();
        slugs.sort_unstable();
        slugs.dedup();
        assert_eq!(slugs.len(), VARIANTS.len());
        assert_eq!(
            variant("ours-kr").unwrap().pose_update,
            Some(PoseUpdateForm::KabschRetraction)
        );
        assert_eq!(variant("ours-gc").unwrap().name, "Ours-GC");
        assert_eq!(
            variant("SyncM+DE+SC").unwrap().method,
            Method::SyncMatchDeSc
        );
        let err = variant("ours-xx").unwrap_err().to_string();
        assert!(err.contains("ours-xx") && err.contains("syncm-pe"), "{err}");
    }

    #[test]
    fn budgets_differ_only_in_the_step_count_so_runs_resume() {
        let base = TrainConfig::cpu();
        for v in &VARIANTS {
            let short = variant_config(&base, v, 2, 25);
            let mut long = variant_config(&base, v, 300, 25);
            short.validate().unwrap();
            assert_eq!(long.optim.checkpoint_every, CHECKPOINT_EVERY);
            long.optim.steps = 2;
            assert_eq!(long, short, "{}", v.name);
        }
    }
}
