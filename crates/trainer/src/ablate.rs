//! The paper's ablation and baseline table: every variant trained from the same base
//! configuration (same seed, data and number of steps) and evaluated on the same pairs.
//!
//! Variants ([`VARIANTS`]): the paper's method with every component (Ours) and with one
//! removed (Ours-DE, Ours-SC, Ours-GC, Ours-PE); SyncMatch and the paper's modules added to
//! it (SyncM, SyncM+PE, SyncM+GC, SyncM+DE+SC with ground-truth anchors). The SyncMatch
//! rows train with the distance embedding off except SyncM+DE+SC, which is the point of
//! that row.
//!
//! [`run_ablation`] does, per variant, resumably:
//! 1. derive the configuration ([`variant_config`]) and train it into `OUT/<slug>/`
//!    through [`crate::train::run`]: resumed from the latest checkpoint when one exists,
//!    skipped when it is already at the step budget;
//! 2. evaluate the final checkpoint on every evaluation set with the training-time path
//!    ([`crate::eval::Method::Training`], the only path the baselines have), and the Ours
//!    variants also with the paper's test-time path ([`anchorreg::registrar::Registrar`]);
//!    results are cached in `OUT/<slug>/eval/` by checkpoint step and pair list.
//!
//! The evaluation sets are a held-out rendered set (written once to `OUT/heldout/` in the
//! layout of `anchorreg-render`, scene seeds disjoint from the training scenes', pairs
//! `frames[::gap]`) and, optionally, real sequences (sliding pairs). The tables go to
//! `OUT/ablation.md` and `OUT/ablation.json`, with the identity pose and any merged
//! reference summaries (the classical peers') as reference rows.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anchorreg_rgbd::FramePair;
use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence, scene_seed};
use anchorreg_rgbd::sampling::{sliding_pairs, urr_test_pairs};
use anchorreg_rgbd::writer::{RenderManifest, SceneEntry, SequenceWriter};
use serde::{Deserialize, Serialize};

use crate::TrainerError;
use crate::config::{Components, Method, TrainConfig};
use crate::eval::{
    self, EvalSummary, PairRecord, evaluate_pair, load_model, merge_summaries, summarize_records,
};
use anchorreg::registrar::{Registrar, RegistrarConfig};
use anchorreg_rgbd::writer::write_atomic;

use crate::progress::{NoProgress, Progress};
use crate::train::checkpoint;
use crate::train::log::read_steps;
use crate::train::{TrainRunOptions, run};
use anchorreg_rgbd::loaders::discover::open_dataset;

/// Default training steps per variant: about 4 minutes of the CPU preset on 2 idle cores
/// (about 2 s per full step, about 1 s during the anchor warm-up), so that the nine
/// variants and their evaluation fit in about an hour.
pub const DEFAULT_STEPS: usize = 120;
/// Default anchor warm-up of the ablation runs, shortened from the CPU preset's 50 (which
/// would leave little more than half of the budget to the full pipeline; 20 leaves 100
/// steps).
pub const DEFAULT_WARMUP: usize = 20;
/// Checkpoint interval of the ablation runs.
pub const CHECKPOINT_EVERY: usize = 25;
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

/// The rows of the paper's ablation table, in its order.
pub const VARIANTS: [Variant; 9] = [
    Variant {
        name: "Ours",
        slug: "ours",
        method: Method::Ours,
        components: Components::ALL,
    },
    Variant {
        name: "Ours-DE",
        slug: "ours-de",
        method: Method::Ours,
        components: without(false, true, true, true),
    },
    Variant {
        name: "Ours-SC",
        slug: "ours-sc",
        method: Method::Ours,
        components: without(true, false, true, true),
    },
    Variant {
        name: "Ours-GC",
        slug: "ours-gc",
        method: Method::Ours,
        components: without(true, true, false, true),
    },
    Variant {
        name: "Ours-PE",
        slug: "ours-pe",
        method: Method::Ours,
        components: without(true, true, true, false),
    },
    Variant {
        name: "SyncM",
        slug: "syncm",
        method: Method::SyncMatch,
        components: without(false, true, true, true),
    },
    Variant {
        name: "SyncM+PE",
        slug: "syncm-pe",
        method: Method::SyncMatchPe,
        components: without(false, true, true, true),
    },
    Variant {
        name: "SyncM+GC",
        slug: "syncm-gc",
        method: Method::SyncMatchGc,
        components: without(false, true, true, true),
    },
    Variant {
        name: "SyncM+DE+SC",
        slug: "syncm-de-sc",
        method: Method::SyncMatchDeSc,
        components: Components::ALL,
    },
];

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
    /// The checkpoint evaluated.
    pub checkpoint: PathBuf,
}

/// One row of a table.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AblationRow {
    /// The variant's table name (or the reference's method name).
    pub variant: String,
    /// `training` or `test-time` for a variant, `reference` for a reference row.
    pub path: String,
    /// The scores.
    pub summary: EvalSummary,
}

/// One evaluation set's tables.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AblationTable {
    /// The set's name.
    pub dataset: String,
    /// How its pairs were chosen.
    pub protocol: String,
    /// Pairs.
    pub pairs: usize,
    /// Rows: variants (training path), variants (test-time path), references.
    pub rows: Vec<AblationRow>,
    /// Notes on merged references.
    pub notes: Vec<String>,
}

/// Everything `OUT/ablation.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AblationReport {
    /// Format tag.
    pub schema: String,
    /// Training steps per variant.
    pub steps: usize,
    /// Anchor warm-up steps.
    pub warmup: usize,
    /// The base configuration's seed.
    pub seed: u64,
    /// The held-out set.
    pub heldout: HeldoutSpec,
    /// Per variant (table name) its training.
    pub training: Vec<(String, TrainedVariant)>,
    /// The tables.
    pub tables: Vec<AblationTable>,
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
#[derive(Serialize, Deserialize)]
struct CachedEval {
    step: usize,
    key: String,
    records: Vec<PairRecord>,
}

fn cached_records(
    path: &Path,
    step: usize,
    key: &str,
    compute: impl FnOnce() -> Result<Vec<PairRecord>, TrainerError>,
) -> Result<Vec<PairRecord>, TrainerError> {
    if let Ok(text) = std::fs::read_to_string(path)
        && let Ok(cached) = serde_json::from_str::<CachedEval>(&text)
        && cached.step == step
        && cached.key == key
    {
        return Ok(cached.records);
    }
    let records = compute()?;
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    let cached = CachedEval {
        step,
        key: key.to_string(),
        records,
    };
    let json = serde_json::to_string(&cached).map_err(|e| TrainerError::Data {
        reason: format!("serializing {}: {e}", path.display()),
    })?;
    write_atomic(path, json.as_bytes())?;
    Ok(cached.records)
}

/// Trains `config` in `run_dir` up to its step budget (resuming; nothing to do when the
/// latest checkpoint is already there).
fn train_variant(
    config: &TrainConfig,
    run_dir: &Path,
    device: tch::Device,
) -> Result<TrainedVariant, TrainerError> {
    let latest = checkpoint::latest(run_dir)?;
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
    let train_seconds = read_steps(&run_dir.join("steps.jsonl"))
        .map(|steps| steps.iter().map(|s| s.seconds.total).sum())
        .unwrap_or(0.0);
    Ok(TrainedVariant {
        steps: state.step,
        skipped: state.skipped,
        train_seconds,
        checkpoint,
    })
}

/// Trains and evaluates every variant of `options` and writes `OUT/ablation.md` and
/// `OUT/ablation.json` (module docs). Returns the report.
pub fn run_ablation(options: &AblationOptions) -> Result<AblationReport, TrainerError> {
    run_ablation_with_progress(options, &NoProgress)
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
    let paths_per_set = options.variants.len() + if options.test_time { ours_count } else { 0 };
    let bar = progress;
    bar.set_length((options.variants.len() + sets.len() * paths_per_set) as u64);

    let mut training = Vec::new();
    let mut variant_rows: Vec<Vec<AblationRow>> = vec![Vec::new(); sets.len()];
    let mut test_time_rows: Vec<Vec<AblationRow>> = vec![Vec::new(); sets.len()];
    for v in &options.variants {
        let config = variant_config(&options.base, v, options.steps, options.warmup);
        let run_dir = out.join(v.slug);
        bar.set_message(format!("training {} ({} steps)", v.name, options.steps));
        let clock = Instant::now();
        let trained = train_variant(&config, &run_dir, options.device)?;
        bar.println(format!(
            "{}: {} steps ({} skipped), {:.0} s of training in total, {:.0} s now",
            v.name,
            trained.steps,
            trained.skipped,
            trained.train_seconds,
            clock.elapsed().as_secs_f64()
        ));
        bar.inc(1);
        let model = load_model(&trained.checkpoint, options.device)?;
        let trained_config = model.config;
        // The registrar owns the network when there is one; the training path borrows it.
        let holder: Result<Registrar, anchorreg_network::FeatureNetwork> =
            if options.test_time && v.method == Method::Ours {
                Ok(Registrar::new(
                    model.net,
                    RegistrarConfig {
                        max_depth: config.data.max_depth,
                        ..ablation_registrar_config(size)
                    },
                ))
            } else {
                Err(model.net)
            };
        let registrar = holder.as_ref().ok();
        for (k, (set, _)) in sets.iter().enumerate() {
            let key = set.key();
            let slug = set.name.replace(' ', "-");
            bar.set_message(format!("evaluating {} on {}", v.name, set.name));
            let records = {
                // Borrowed for the training path only: the test-time path below locks it.
                let guard;
                let net: &anchorreg_network::FeatureNetwork = match &holder {
                    Ok(r) => {
                        guard = r.network();
                        &guard
                    }
                    Err(n) => n,
                };
                cached_records(
                    &run_dir.join("eval").join(format!("{slug}-training.json")),
                    trained.steps,
                    &key,
                    || {
                        set.evaluate(&eval::Method::Training {
                            net,
                            config: &trained_config,
                        })
                    },
                )?
            };
            variant_rows[k].push(AblationRow {
                variant: v.name.to_string(),
                path: "training".into(),
                summary: summarize_records(v.name, &records)?,
            });
            bar.inc(1);
            if let Some(r) = registrar {
                bar.set_message(format!("evaluating {} (test-time) on {}", v.name, set.name));
                let records = cached_records(
                    &run_dir.join("eval").join(format!("{slug}-test-time.json")),
                    trained.steps,
                    // The test-time settings are part of what the cached rows measured.
                    &format!("{key}|{:?}", r.config()),
                    || set.evaluate(&eval::Method::Registrar(r)),
                )?;
                test_time_rows[k].push(AblationRow {
                    variant: v.name.to_string(),
                    path: "test-time".into(),
                    summary: summarize_records(v.name, &records)?,
                });
                bar.inc(1);
            }
        }
        training.push((v.name.to_string(), trained));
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
        rows.extend(reference.into_iter().map(|s| AblationRow {
            variant: s.method.clone(),
            path: "reference".into(),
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
        schema: "anchorreg-ablation/1".into(),
        steps: options.steps,
        warmup: options.warmup,
        seed: options.base.optim.seed,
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

fn percent(s: &anchorreg_geometry::metrics::ErrorSummary, k: usize) -> String {
    s.accuracy
        .get(k)
        .map_or("-".into(), |a| format!("{:.1}", a.percent))
}

/// The tables in the paper's ablation layout: rotation accuracy at 5/10/45 degrees, mean
/// and median error; translation accuracy at 5/10/25 cm, mean and median; one table per
/// evaluation set, the variants by the training-time path, then the Ours variants by the
/// test-time path, then the reference rows.
pub fn markdown(report: &AblationReport) -> String {
    let mut out = format!(
        "Ablation: {} training steps per variant (anchor warm-up {}), seed {}.\n",
        report.steps, report.warmup, report.seed
    );
    for table in &report.tables {
        out.push_str(&format!(
            "\n### {} ({}, {} pairs)\n\n",
            table.dataset, table.protocol, table.pairs
        ));
        out.push_str(
            "| variant | path | fail | R 5° | R 10° | R 45° | R mean | R med | t 5 cm | t 10 cm | \
             t 25 cm | t mean | t med |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        );
        for row in &table.rows {
            let (r, t) = (
                &row.summary.pose.rotation_deg,
                &row.summary.pose.translation_cm,
            );
            out.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {:.2} | {:.2} | {} | {} | {} | {:.2} | {:.2} |\n",
                row.variant,
                row.path,
                row.summary.failures,
                percent(r, 0),
                percent(r, 1),
                percent(r, 2),
                r.mean,
                r.median,
                percent(t, 0),
                percent(t, 1),
                percent(t, 2),
                t.mean,
                t.median,
            ));
        }
        for note in &table.notes {
            out.push_str(&format!("\n{note}"));
        }
        if !table.notes.is_empty() {
            out.push('\n');
        }
    }
    if !report.training.is_empty() {
        out.push_str("\n| variant | steps | skipped | training s |\n|---|---|---|---|\n");
        for (name, t) in &report.training {
            out.push_str(&format!(
                "| {name} | {} | {} | {:.0} |\n",
                t.steps, t.skipped, t.train_seconds
            ));
        }
    }
    out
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
        for v in &VARIANTS[1..5] {
            assert_eq!(v.method, Method::Ours);
            assert_eq!(off(v.components), 1, "{}", v.name);
        }
        let mut slugs: Vec<_> = VARIANTS.iter().map(|v| v.slug).collect();
        slugs.dedup();
        assert_eq!(slugs.len(), 9);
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
