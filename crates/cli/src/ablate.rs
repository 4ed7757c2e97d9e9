//! `anchorreg ablate`: trains every variant of the paper's ablation and baseline table
//! with the same seed, data and step budget, evaluates each on the same pairs and writes
//! the table (`OUT/ablation.md`, `OUT/ablation.json`). Resumable: run it again and it
//! continues the unfinished runs and reuses finished evaluations.
//!
//! ```text
//! anchorreg ablate --config configs/cpu.toml --out runs/ablate [--steps 400] [--warmup 50]
//!                  [--seeds 0,1] [--equal-time]
//!                  [--variants ours,ours-gc,...] [--heldout-scenes 8] [--heldout-frames 61]
//!                  [--sun3d DIR | --no-sun3d] [--sun3d-gap 20] [--sun3d-peers FILE...]
//!                  [--heldout-peers FILE...]
//!                  [--no-test-time] [--device cpu|auto|cuda[:N]] [--no-progress]
//!                  [--export SLUG=DIR]...
//! ```

use std::path::PathBuf;

use anchorreg_trainer::TrainConfig;
use anchorreg_trainer::ablate::{
    AblationOptions, DEFAULT_STEPS, DEFAULT_WARMUP, ExtraSet, HeldoutSpec, VARIANTS, export_model,
    markdown, run_ablation_with_progress, run_dir, variant,
};
use anyhow::{Context, Result, bail};

/// Trains and evaluates the ablation variants.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The base configuration every variant derives from.
    #[arg(long, default_value = "configs/cpu.toml")]
    config: PathBuf,
    /// Output directory (one run directory per variant, the held-out set, the tables).
    #[arg(long, default_value = "runs/ablate")]
    out: PathBuf,
    /// Training steps per variant.
    #[arg(long, default_value_t = DEFAULT_STEPS)]
    steps: usize,
    /// Anchor warm-up steps (training steps of anchor learning only) of the Ours variants.
    #[arg(long, default_value_t = DEFAULT_WARMUP)]
    warmup: usize,
    /// Comma-separated training seeds; every variant trains once per seed and the tables
    /// report the mean and spread over them (default: the base configuration's seed).
    #[arg(long, value_delimiter = ',')]
    seeds: Vec<u64>,
    /// Also train SyncM for as many seconds as Ours trained at each seed (needs the `ours`
    /// and `syncm` variants).
    #[arg(long)]
    equal_time: bool,
    /// Comma-separated variants (slugs or table names); default: all of them.
    #[arg(long, value_delimiter = ',')]
    variants: Vec<String>,
    /// Scenes of the held-out rendered set.
    #[arg(long, default_value_t = 8)]
    heldout_scenes: usize,
    /// Frames per held-out scene (pairs frames[::gap] with the base configuration's gap).
    #[arg(long, default_value_t = 61)]
    heldout_frames: usize,
    /// Summaries merged as reference rows of the held-out table (missing ones skipped).
    #[arg(long, num_args = 1..)]
    heldout_peers: Vec<PathBuf>,
    /// A real sequence evaluated with sliding pairs (k, k + gap) beside the held-out set,
    /// where the directory exists.
    #[arg(long, default_value = "data/samples/sun3d-office-fragment")]
    sun3d: PathBuf,
    /// Leave the real sequence out.
    #[arg(long)]
    no_sun3d: bool,
    /// Frames between the two frames of a pair of `--sun3d`.
    #[arg(long, default_value_t = 20)]
    sun3d_gap: usize,
    /// Summaries merged as reference rows of the `--sun3d` table (missing ones skipped);
    /// by default the classical peers' run on the same pairs at 128 px.
    #[arg(
        long,
        num_args = 1..,
        default_value = "out/peers/sun3d-sl20-128/summary.json"
    )]
    sun3d_peers: Vec<PathBuf>,
    /// Evaluate the Ours variants with the training-time path only.
    #[arg(long)]
    no_test_time: bool,
    /// Where the network trains: `cpu` (the default; the presets are tuned for it), `auto`
    /// (CUDA device 0 when libtorch sees one), `cuda` or `cuda:N`.
    #[arg(long, default_value = "cpu")]
    device: anchorreg_network::DevicePreference,
    /// No progress bar.
    #[arg(long)]
    no_progress: bool,
    /// After the run, copy a variant's final checkpoint (of the first seed) into a model directory
    /// (`SLUG=DIR`, e.g. `syncm=models/syncmatch`); repeatable.
    #[arg(long)]
    export: Vec<String>,
}

pub fn run(args: Args) -> Result<()> {
    let base = TrainConfig::from_toml_file(&args.config)
        .with_context(|| format!("reading the base configuration {}", args.config.display()))?;
    let variants = if args.variants.is_empty() {
        VARIANTS.to_vec()
    } else {
        args.variants
            .iter()
            .map(|k| variant(k.trim()))
            .collect::<Result<Vec<_>, _>>()?
    };
    let device = crate::device::resolve(args.device)?;
    let real = (!args.no_sun3d && args.sun3d.is_dir()).then_some(&args.sun3d);
    let extra = real
        .into_iter()
        .map(|dir| ExtraSet {
            name: dir
                .file_name()
                .map_or("real".into(), |n| n.to_string_lossy().into_owned()),
            dir: dir.clone(),
            gap: args.sun3d_gap,
            references: args.sun3d_peers.clone(),
        })
        .collect();
    let options = AblationOptions {
        heldout: HeldoutSpec {
            scenes: args.heldout_scenes,
            frames: args.heldout_frames,
            gap: base.data.frame_gap,
        },
        base,
        out: args.out.clone(),
        steps: args.steps,
        warmup: args.warmup,
        variants,
        heldout_references: args.heldout_peers,
        extra,
        test_time: !args.no_test_time,
        device,
        seeds: args.seeds.clone(),
        equal_time: args.equal_time,
    };
    let exports = args
        .export
        .iter()
        .map(|e| match e.split_once('=') {
            Some((slug, dir)) => Ok((variant(slug.trim())?, PathBuf::from(dir))),
            None => bail!("--export takes SLUG=DIR, got {e:?}"),
        })
        .collect::<Result<Vec<_>>>()?;
    let report =
        run_ablation_with_progress(&options, &crate::progress::Bar::new(!args.no_progress))
            .with_context(|| format!("ablation in {}", args.out.display()))?;
    println!("{}", markdown(&report));
    println!(
        "wrote {} and {}",
        args.out.join("ablation.md").display(),
        args.out.join("ablation.json").display()
    );
    // The first seed's run, the one a single-seed ablation trains.
    let seed = report.seeds.first().copied().unwrap_or_default();
    for (v, dir) in exports {
        let step = export_model(&run_dir(&args.out, seed, v.slug), &dir)
            .with_context(|| format!("exporting {} into {}", v.name, dir.display()))?;
        println!("exported {} (step {step}) to {}", v.name, dir.display());
    }
    Ok(())
}
