//! A whole training run in a run directory:
//!
//! ```text
//! RUN_DIR/config.toml        the configuration
//! RUN_DIR/steps.jsonl        one line per step (see super::log::StepRecord)
//! RUN_DIR/validation.jsonl   one line per validation
//! RUN_DIR/loss.png           the loss curves, redrawn at every checkpoint and at the end
//! RUN_DIR/checkpoints/       see super::checkpoint
//! RUN_DIR/STOP               create it to stop the run cleanly after the current step
//! ```
//!
//! Stopping: there is no signal handler (Ctrl-C kills the process, losing at most the
//! steps since the last checkpoint). To stop cleanly, create the file `RUN_DIR/STOP`: the
//! run finishes its step, writes a checkpoint and exits; the file is removed so that
//! `--resume` continues. A checkpoint is also written at the end of every run.

use std::path::{Path, PathBuf};
use std::time::Instant;

use tch::Device;

use anchorreg_rgbd::writer::write_atomic;

use super::checkpoint;
use super::data::{ClipSource, validation_clips};
use super::log::{JsonLines, StepRecord, read_steps};
use super::plot::write_loss_plot;
use super::step::{Amendable, Trainer};
use super::validate::{ValidationRecord, validate};
use crate::TrainerError;
use crate::config::TrainConfig;
use crate::progress::{NoProgress, Progress};
use anchorreg::pipeline::clip::PreparedClip;

/// The name of the stop file in a run directory.
pub const STOP_FILE: &str = "STOP";

/// The run directory's record of changes made on resuming ([`TrainRunOptions::amend`]
/// and the learning-rate decay), one JSON line each.
pub const AMENDMENTS_FILE: &str = "amendments.jsonl";

/// One line of [`AMENDMENTS_FILE`]: from `step` on, the run trains with `after`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Amendment {
    /// The first step trained with the new table.
    pub step: usize,
    /// The checkpoint's table.
    pub before: crate::config::PipelineConfig,
    /// The table the run goes on with.
    pub after: crate::config::PipelineConfig,
    /// The learning-rate decay before and after, where it changed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learning_rate_decay: Option<DecayChange>,
    /// The training sources before and after, where they changed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sources: Option<SourcesChange>,
    /// The backbone's treatment after the resume, where it changed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backbone: Option<BackboneChange>,
}

/// A change of `optim.freeze_backbone`, `optim.freeze_batch_norm` or
/// `optim.backbone_weights` at a resume.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BackboneChange {
    /// Whether the backbone is frozen from the resume on (its statistics with it).
    pub frozen: bool,
    /// Whether only its batch-norm statistics are frozen (`optim.freeze_batch_norm`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub statistics_frozen: bool,
    /// The weights the backbone was replaced by at the resume (absent: the checkpoint's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<String>,
}

/// A change of `data.sources` at a resume.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SourcesChange {
    /// The checkpoint's sources.
    pub before: Vec<crate::config::SourceConfig>,
    /// The sources the run goes on with.
    pub after: Vec<crate::config::SourceConfig>,
}

/// A change of `optim.learning_rate_decay` at a resume.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DecayChange {
    /// The checkpoint's decay.
    pub before: Option<crate::config::LearningRateDecay>,
    /// The decay the run goes on with.
    pub after: Option<crate::config::LearningRateDecay>,
}

/// How a run is carried out (beside the configuration).
#[derive(Debug, Clone)]
pub struct TrainRunOptions {
    /// Continue from the run directory's latest checkpoint (an error when there is none).
    pub resume: bool,
    /// Train until this many steps are done in total (default: `optim.steps`).
    pub steps: Option<usize>,
    /// Held-out clips per validation (0: no validation).
    pub validation_clips: usize,
    /// Where the network lives.
    pub device: Device,
    /// With `resume`: the parts of the configuration that may differ from the
    /// checkpoint's; a change is appended to the run's `amendments.jsonl` with the step
    /// it starts at.
    pub amend: Amendable,
}

impl Default for TrainRunOptions {
    fn default() -> Self {
        Self {
            resume: false,
            steps: None,
            validation_clips: 8,
            device: Device::Cpu,
            amend: Amendable::default(),
        }
    }
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// The step the run started at.
    pub start_step: usize,
    /// The step it stopped at (steps `0..end_step` done).
    pub end_step: usize,
    /// Steps skipped (not finite or rejected by a kernel) over the whole run.
    pub skipped: usize,
    /// Whether the stop file ended it early.
    pub stopped: bool,
    /// The last checkpoint written.
    pub checkpoint: PathBuf,
    /// The last validation, if any ran.
    pub last_validation: Option<ValidationRecord>,
    /// Mean seconds per step over this invocation.
    pub seconds_per_step: f64,
}

fn prepare(
    config: &TrainConfig,
    clip: &anchorreg_rgbd::Clip,
    device: Device,
) -> Result<PreparedClip, TrainerError> {
    Ok(PreparedClip::new(
        clip,
        config.data.image_size,
        config.data.max_depth,
        device,
    )?)
}

/// Trains `config` in `run_dir` (created if missing).
pub fn run(
    config: &TrainConfig,
    run_dir: &Path,
    options: &TrainRunOptions,
) -> Result<RunSummary, TrainerError> {
    run_with_progress(config, run_dir, options, &NoProgress)
}

/// As [`run`], reporting each step (loss, clips per second) and each validation to
/// `progress`.
pub fn run_with_progress(
    config: &TrainConfig,
    run_dir: &Path,
    options: &TrainRunOptions,
    progress: &dyn Progress,
) -> Result<RunSummary, TrainerError> {
    config.validate()?;
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| TrainerError::Io { path, source }
    };
    std::fs::create_dir_all(run_dir).map_err(io(run_dir))?;
    let latest = checkpoint::latest(run_dir)?;
    let mut trainer = match (options.resume, latest) {
        (true, Some(dir)) => {
            let trainer =
                Trainer::from_checkpoint_amended(&dir, config, options.device, options.amend)?;
            let stored = checkpoint::read_state(&dir)?.config;
            let decay_before = stored.optim.learning_rate_decay;
            let decay_after = config.optim.learning_rate_decay;
            let sources_changed = stored.data.sources != config.data.sources;
            let weights_changed = stored.optim.backbone_weights != config.optim.backbone_weights;
            let backbone_changed = weights_changed
                || stored.optim.freeze_backbone != config.optim.freeze_backbone
                || stored.optim.freeze_batch_norm != config.optim.freeze_batch_norm;
            if stored.pipeline != config.pipeline
                || decay_before != decay_after
                || sources_changed
                || backbone_changed
            {
                let mut log = JsonLines::open(&run_dir.join(AMENDMENTS_FILE), trainer.step() + 1)?;
                log.write(&Amendment {
                    step: trainer.step(),
                    before: stored.pipeline,
                    after: config.pipeline.clone(),
                    learning_rate_decay: (decay_before != decay_after).then_some(DecayChange {
                        before: decay_before,
                        after: decay_after,
                    }),
                    sources: sources_changed.then(|| SourcesChange {
                        before: stored.data.sources.clone(),
                        after: config.data.sources.clone(),
                    }),
                    backbone: backbone_changed.then(|| BackboneChange {
                        frozen: config.optim.freeze_backbone,
                        statistics_frozen: config.optim.freeze_batch_norm,
                        weights: config
                            .optim
                            .backbone_weights
                            .clone()
                            .filter(|_| weights_changed),
                    }),
                })?;
            }
            trainer
        }
        (true, None) => {
            return Err(TrainerError::Config {
                reason: format!("--resume: {} holds no checkpoint", run_dir.display()),
            });
        }
        (false, Some(dir)) => {
            return Err(TrainerError::Config {
                reason: format!(
                    "{} already holds checkpoint {}; resume it or choose another directory",
                    run_dir.display(),
                    dir.display()
                ),
            });
        }
        (false, None) => Trainer::new(config, options.device)?,
    };
    write_atomic(&run_dir.join("config.toml"), config.to_toml().as_bytes())?;
    let target = options.steps.unwrap_or(config.optim.steps);
    let start_step = trainer.step();

    let mut source = ClipSource::from_config(config)?;
    let validation: Vec<PreparedClip> = if options.validation_clips > 0 {
        validation_clips(config, options.validation_clips)?
            .iter()
            .map(|c| prepare(config, c, options.device))
            .collect::<Result<_, _>>()?
    } else {
        Vec::new()
    };
    let steps_path = run_dir.join("steps.jsonl");
    let mut steps_log = JsonLines::open(&steps_path, start_step)?;
    let mut validation_log = JsonLines::open(&run_dir.join("validation.jsonl"), start_step + 1)?;

    let bar = progress;
    bar.set_length(target as u64);
    bar.set_position(start_step as u64);

    if start_step == 0 && !validation.is_empty() {
        // Step 0 validates the untrained network: the reference a trained one must beat.
        let v = validate(trainer.network(), config, &validation, 0)?;
        validation_log.write(&v)?;
        if let Some(e) = &v.estimate {
            bar.println(format!(
                "step 0 (untrained): rotation median {:.2} deg, translation median {:.1} cm",
                e.rotation_median_deg, e.translation_median_cm
            ));
        }
    }

    let stop_file = run_dir.join(STOP_FILE);
    let mut stopped = false;
    let mut last_validation = None;
    let mut last_checkpoint = None;
    let clock = Instant::now();
    while trainer.step() < target {
        if stop_file.exists() {
            let _ = std::fs::remove_file(&stop_file);
            stopped = true;
            break;
        }
        let data_clock = Instant::now();
        let (part, _, clip) = source.clip(trainer.step())?;
        let prepared = prepare(config, &clip, options.device)?;
        let data_seconds = data_clock.elapsed().as_secs_f64();
        let mut record: StepRecord = trainer.train_step(&prepared)?;
        record.seconds.data = data_seconds;
        if source.source_names().len() > 1 {
            record.source = Some(source.source_names()[part].to_string());
        }
        record.seconds.total += data_seconds;
        steps_log.write(&record)?;
        let done = trainer.step();
        let rate = (done - start_step) as f64 / clock.elapsed().as_secs_f64().max(1e-9);
        bar.set_position(done as u64);
        bar.set_message(match (&record.skipped, record.loss) {
            (Some(why), _) => format!("skipped: {why}"),
            (None, Some(loss)) => format!("loss {loss:.4} | {rate:.2} clips/s"),
            (None, None) => format!("{rate:.2} clips/s"),
        });
        let every = |k: usize| k > 0 && done.is_multiple_of(k);
        if !validation.is_empty() && every(config.optim.validate_every) {
            let v = validate(trainer.network(), config, &validation, done)?;
            validation_log.write(&v)?;
            if let Some(e) = &v.estimate {
                bar.println(format!(
                    "step {done}: rotation median {:.2} deg, translation median {:.1} cm",
                    e.rotation_median_deg, e.translation_median_cm
                ));
            }
            last_validation = Some(v);
        }
        if every(config.optim.checkpoint_every) {
            last_checkpoint = Some((done, trainer.save_checkpoint(run_dir)?));
            write_loss_plot(&read_steps(&steps_path)?, &run_dir.join("loss.png"))?;
        }
    }
    bar.finish();
    let end_step = trainer.step();
    let checkpoint = match last_checkpoint {
        Some((step, dir)) if step == end_step => dir,
        _ => trainer.save_checkpoint(run_dir)?,
    };
    write_loss_plot(&read_steps(&steps_path)?, &run_dir.join("loss.png"))?;
    let ran = end_step - start_step;
    Ok(RunSummary {
        start_step,
        end_step,
        skipped: trainer.skipped(),
        stopped,
        checkpoint,
        last_validation,
        seconds_per_step: clock.elapsed().as_secs_f64() / ran.max(1) as f64,
    })
}
