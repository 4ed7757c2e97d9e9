//! `anchorreg-eval`: registers the pairs of a sequence and prints the registration and
//! correspondence tables (UR&R protocol by default), beside the identity pose.

use std::path::PathBuf;

use anchorreg_network::{FeatureNetwork, NetworkConfig};
use anchorreg_rgbd::loaders::{Sequence, scannet, threedmatch, tum};
use anchorreg_rgbd::sampling::{sliding_pairs, urr_test_pairs};
use anchorreg_trainer::eval::{
    Method, PairRecord, evaluate_pair, markdown_tables, summarize_records,
};
use anchorreg_trainer::register::{Registrar, RegistrarConfig};
use anyhow::{Context, Result, bail};
use clap::{Parser, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Clone, Copy, ValueEnum)]
enum Layout {
    /// 3DMatch / 7-Scenes / SUN3D (also what `anchorreg-render` writes).
    Threedmatch,
    /// ScanNet as exported by SensReader.
    Scannet,
    /// TUM RGB-D (intrinsics from the sequence name, else freiburg1).
    Tum,
}

/// Evaluate registration on a sequence.
#[derive(Parser)]
#[command(name = "anchorreg-eval", version)]
struct Args {
    /// The sequence directory.
    #[arg(long)]
    dataset: PathBuf,
    /// Its layout.
    #[arg(long, value_enum, default_value = "threedmatch")]
    layout: Layout,
    /// A checkpoint (`.safetensors` with its `.json`); without one an untrained network
    /// with seed 0 is evaluated.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Frames between the two frames of a pair.
    #[arg(long, default_value_t = 20)]
    gap: usize,
    /// Every pair (k, k + gap) instead of the UR&R pairs frames[::gap].
    #[arg(long)]
    sliding: bool,
    /// Network input size.
    #[arg(long, default_value_t = 128)]
    size: u32,
    /// Output directory for `pairs.json`, `summary.json` and `summary.md`.
    #[arg(long, default_value = "out/eval")]
    out: PathBuf,
}

fn open(args: &Args) -> Result<Sequence> {
    let sequence = match args.layout {
        Layout::Threedmatch => threedmatch::open(&args.dataset)?,
        Layout::Scannet => scannet::open(&args.dataset)?,
        Layout::Tum => {
            let name = args.dataset.to_string_lossy().to_string();
            let intrinsics = tum::TumIntrinsics::from_sequence_name(&name)
                .unwrap_or(tum::TumIntrinsics::Freiburg1);
            tum::open(&args.dataset, &tum::TumOptions::new(intrinsics))?
        }
    };
    Ok(sequence)
}

fn write_atomic(path: &std::path::Path, text: &str) -> Result<()> {
    let temporary = path.with_extension("tmp");
    std::fs::write(&temporary, text)
        .with_context(|| format!("cannot write {}", temporary.display()))?;
    std::fs::rename(&temporary, path)
        .with_context(|| format!("cannot move into {}", path.display()))?;
    Ok(())
}

fn main() -> Result<()> {
    let args = Args::parse();
    let sequence =
        open(&args).with_context(|| format!("cannot open {}", args.dataset.display()))?;
    let pairs = if args.sliding {
        sliding_pairs(sequence.len(), args.gap)?
    } else {
        urr_test_pairs(sequence.len(), args.gap)?
    };
    if pairs.is_empty() {
        bail!("{} frames give no pair at gap {}", sequence.len(), args.gap);
    }
    let config = RegistrarConfig {
        image_size: args.size,
        ..RegistrarConfig::default()
    };
    let (registrar, name) = match &args.checkpoint {
        Some(path) => (
            Registrar::from_checkpoint(path, config)?,
            "ours".to_string(),
        ),
        None => {
            let net = FeatureNetwork::with_seed(
                &NetworkConfig::default(),
                anchorreg_network::default_device(),
                0,
            )?;
            (Registrar::new(net, config), "untrained".to_string())
        }
    };
    let bar = ProgressBar::new(pairs.len() as u64);
    bar.set_style(ProgressStyle::with_template(
        "{bar:40} {pos}/{len} pairs {elapsed} {msg}",
    )?);
    let mut ours: Vec<PairRecord> = Vec::new();
    let mut identity: Vec<PairRecord> = Vec::new();
    for &(i, j) in &pairs {
        let pair = sequence.load_pair(i, j)?;
        ours.push(evaluate_pair(
            &Method::Registrar(&registrar),
            &pair.source,
            &pair.target,
            i,
            j,
        )?);
        identity.push(evaluate_pair(
            &Method::Identity,
            &pair.source,
            &pair.target,
            i,
            j,
        )?);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let summaries = vec![
        summarize_records(&name, &ours)?,
        summarize_records("identity", &identity)?,
    ];
    let tables = markdown_tables(&summaries);
    println!("{tables}");
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    write_atomic(
        &args.out.join("pairs.json"),
        &serde_json::to_string_pretty(&ours)?,
    )?;
    write_atomic(
        &args.out.join("summary.json"),
        &serde_json::to_string_pretty(&summaries)?,
    )?;
    write_atomic(&args.out.join("summary.md"), &tables)?;
    Ok(())
}
