//! `anchorreg train`: trains the paper's method.
//!
//! ```text
//! anchorreg train --config FILE --out RUN_DIR [--resume [--amend-pipeline] [--amend-sources]] [--steps N]
//!                 [--validation-clips K] [--device cpu|auto|cuda[:N]] [--no-progress]
//! anchorreg train --config FILE --bench-steps N
//! ```
//!
//! The run directory's layout and the clean stop (create `RUN_DIR/STOP`) are described in
//! the library's `train::run` module. `--bench-steps N` trains N steps on a fresh network
//! without writing anything and prints the mean seconds per stage of the steps after the
//! first (the first warms libtorch's allocator and caches up).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anchorreg::pipeline::clip::PreparedClip;
use anchorreg_trainer::TrainConfig;
use anchorreg_trainer::train::{
    ClipSource, StepSeconds, TrainRunOptions, Trainer, checkpoint, run_with_progress,
};
use anyhow::{Context, Result, bail};

/// Trains the self-supervised RGB-D registration network.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The TOML configuration (e.g. configs/cpu.toml).
    #[arg(long)]
    config: PathBuf,
    /// The run directory (checkpoints, logs, plot).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue from the run directory's latest checkpoint.
    #[arg(long)]
    resume: bool,
    /// With --resume: go on with a `[pipeline]` table that differs from the checkpoint's
    /// (recorded in the run's `amendments.jsonl`); every other field must still match.
    #[arg(long, requires = "resume")]
    amend_pipeline: bool,
    /// With --resume: go on with other `data.sources` (the training mixture; recorded in
    /// the run's `amendments.jsonl`); the validation source and the rest must still match.
    #[arg(long, requires = "resume")]
    amend_sources: bool,
    /// With --resume: go on with another `optim.freeze_backbone` / `optim.backbone_weights`
    /// (a newly named `backbone_weights` replaces the checkpoint's backbone; recorded in the
    /// run's `amendments.jsonl`).
    #[arg(long, requires = "resume")]
    amend_backbone: bool,
    /// Train until this many steps are done in total (default: optim.steps).
    #[arg(long)]
    steps: Option<usize>,
    /// Held-out clips per validation (0 switches validation off).
    #[arg(long, default_value_t = 8)]
    validation_clips: usize,
    /// Where the network trains: `cpu` (the default; the presets are tuned for it), `auto`
    /// (CUDA device 0 when libtorch sees one), `cuda` or `cuda:N`.
    #[arg(long, default_value = "cpu")]
    device: anchorreg_network::DevicePreference,
    /// No progress bar.
    #[arg(long)]
    no_progress: bool,
    /// Time N steps on a fresh network and print the per-stage breakdown; writes nothing.
    #[arg(long)]
    bench_steps: Option<usize>,
}

fn bench(config: &TrainConfig, steps: usize, device: tch::Device) -> Result<()> {
    if steps < 2 {
        bail!("--bench-steps needs at least 2 steps (the first is a warm-up)");
    }
    let mut trainer = Trainer::new(config, device)?;
    let mut source = ClipSource::from_config(config)?;
    let mut sum = StepSeconds::default();
    let mut skipped = 0;
    for k in 0..steps {
        let clock = Instant::now();
        let (_, _, clip) = source.clip(k)?;
        let prepared =
            PreparedClip::new(&clip, config.data.image_size, config.data.max_depth, device)?;
        let data = clock.elapsed().as_secs_f64();
        let r = trainer.train_step(&prepared)?;
        let s = r.seconds;
        println!(
            "step {k}: {:.3} s (data {data:.3}, features {:.3}, coarse {:.3}, multi {:.3}, \
             fine {:.3}, pose {:.3}, backward {:.3}) loss {:?} (cycle {:?}, registration {:?}) \
             anchors {}{}",
            s.total + data,
            s.features,
            s.coarse_matching,
            s.multi_matching,
            s.fine_matching,
            s.pose_block,
            s.backward,
            r.loss,
            r.cycle,
            r.registration,
            r.anchors,
            r.skipped
                .map(|w| format!(" skipped: {w}"))
                .unwrap_or_default()
        );
        skipped += usize::from(k > 0 && r.loss.is_none());
        if k > 0 {
            sum.data += data;
            sum.features += s.features;
            sum.coarse_matching += s.coarse_matching;
            sum.multi_matching += s.multi_matching;
            sum.fine_matching += s.fine_matching;
            sum.pose_block += s.pose_block;
            sum.backward += s.backward;
            sum.total += s.total + data;
        }
    }
    let n = (steps - 1) as f64;
    println!(
        "mean over steps 1..{steps}: total {:.3} s | data {:.3} | features {:.3} | coarse \
         matching {:.3} | multi-matching {:.3} | fine matching {:.3} | pose block {:.3} | \
         backward {:.3} | other {:.3} ({skipped} steps without a finite loss)",
        sum.total / n,
        sum.data / n,
        sum.features / n,
        sum.coarse_matching / n,
        sum.multi_matching / n,
        sum.fine_matching / n,
        sum.pose_block / n,
        sum.backward / n,
        (sum.total
            - sum.data
            - sum.features
            - sum.coarse_matching
            - sum.multi_matching
            - sum.fine_matching
            - sum.pose_block
            - sum.backward)
            / n
    );
    Ok(())
}

/// What [`TrainConfig::validate`] leaves to the run but a bad value would only show after
/// the run directory is written: the depth range and the dataset directory.
fn check_config(config: &TrainConfig, file: &Path) -> Result<()> {
    let max_depth = config.data.max_depth;
    if !(max_depth.is_finite() && max_depth > 0.0) {
        bail!(
            "invalid configuration {}: data.max_depth must be a positive number of metres, \
             got {max_depth}",
            file.display()
        );
    }
    if let Some(dataset) = &config.data.dataset
        && !Path::new(dataset).exists()
    {
        bail!(
            "invalid configuration {}: data.dataset {dataset} does not exist",
            file.display()
        );
    }
    Ok(())
}

pub fn run(args: Args) -> Result<()> {
    let config = TrainConfig::from_toml_file(&args.config)
        .with_context(|| format!("reading the configuration {}", args.config.display()))?;
    check_config(&config, &args.config)?;
    let device = crate::device::resolve(args.device)?;
    if let Some(steps) = args.bench_steps {
        return bench(&config, steps, device);
    }
    let Some(out) = args.out else {
        bail!("--out RUN_DIR is required (unless --bench-steps is given)");
    };
    // The run directory is checked before it is created, so that a bad one leaves nothing.
    crate::outputs::check_output_dir("--out", &out)?;
    if args.resume && matches!(checkpoint::latest(&out), Ok(None)) {
        bail!(
            "--resume: {} holds no checkpoint (start without --resume)",
            out.display()
        );
    }
    let options = TrainRunOptions {
        resume: args.resume,
        steps: args.steps,
        validation_clips: args.validation_clips,
        device,
        amend: anchorreg_trainer::train::Amendable {
            pipeline: args.amend_pipeline,
            sources: args.amend_sources,
            backbone: args.amend_backbone,
        },
    };
    let bar = crate::progress::Bar::new(!args.no_progress);
    let summary = run_with_progress(&config, &out, &options, &bar)
        .with_context(|| format!("training run in {}", out.display()))?;
    println!(
        "steps {}..{} ({} skipped in total), {:.2} s/step{}; checkpoint {}",
        summary.start_step,
        summary.end_step,
        summary.skipped,
        summary.seconds_per_step,
        if summary.stopped {
            ", stopped by the STOP file"
        } else {
            ""
        },
        summary.checkpoint.display()
    );
    if let Some(v) = summary.last_validation
        && let (Some(e), Some(id)) = (v.estimate, v.identity)
    {
        println!(
            "validation at step {}: rotation median {:.2} deg (identity {:.2}), translation \
             median {:.1} cm (identity {:.1})",
            v.step,
            e.rotation_median_deg,
            id.rotation_median_deg,
            e.translation_median_cm,
            id.translation_median_cm
        );
    }
    Ok(())
}
