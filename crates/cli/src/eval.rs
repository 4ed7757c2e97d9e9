//! `anchorreg eval`: registers the pairs of a sequence (or of every sequence of a dataset
//! directory, such as a set `cargo xtask render` wrote) and prints the registration and
//! correspondence tables (UR&R protocol by default), beside the identity pose and any
//! merged summaries (the classical peers').
//!
//! ```text
//! anchorreg eval --dataset DIR [--layout auto|threedmatch|scannet|tum]
//!                [--checkpoint default|RUN_DIR|CHECKPOINT_DIR|MODEL_DIR|FILE]
//!                [--pipeline test-time|training] [--gap 20] [--sliding | --pairs FILE]
//!                [--size N] [--max-depth M]
//!                [--name NAME] [--peers DIR...] [--out DIR] [--device auto|cpu|cuda[:N]]
//!                [--refine] [--poses-from network|identity|PEER_PAIRS_JSON]
//!                [--peer-method sift_ransac]
//! ```
//!
//! `--refine` (beyond the paper) refines each pose on both depth maps
//! ([`anchorreg::refine`]); `--poses-from` scores (and with `--refine` seeds the
//! refinement by) the identity or a classical peer's poses instead of the network's, which
//! shows how much of a refined result the seed carries.
//!
//! `--pipeline test-time` (the default) is the paper's test-time path ([`Registrar`]);
//! `--pipeline training` runs the training-time forward pass of the checkpoint's method
//! and components (its training configuration) in evaluation mode on each pair, which is
//! how the SyncMatch-style baselines and the ablation variants are evaluated.

use std::path::PathBuf;

use anchorreg::registrar::{Registrar, RegistrarConfig};
use anchorreg_network::{FeatureNetwork, NetworkConfig};
use anchorreg_rgbd::loaders::discover::open_dataset;
use anchorreg_rgbd::loaders::{Sequence, scannet, tum};
use anchorreg_rgbd::sampling::{read_pair_list, resolve_pair_list, sliding_pairs, urr_test_pairs};
use anchorreg_rgbd::user::frames::check_sequence_camera;
use anchorreg_rgbd::writer::write_atomic;
use anchorreg_trainer::TrainConfig;
use anchorreg_trainer::eval::{
    EvalSummary, Method, PairRecord, evaluate_pair, load_model, markdown_tables, merge_summaries,
    summarize_records,
};
use anyhow::{Context, Result, bail};
use clap::ValueEnum;
use indicatif::{ProgressBar, ProgressStyle};

use crate::outputs::{check_frame, check_output_dir, check_sequence_size};

#[derive(Clone, Copy, ValueEnum)]
enum Layout {
    /// TUM when the directory holds `rgb.txt`, else `threedmatch`.
    Auto,
    /// 3DMatch / 7-Scenes / SUN3D: one sequence, a scene of `seq-*` folders, or a
    /// directory of sequences (what `anchorreg-render` writes).
    Threedmatch,
    /// ScanNet as exported by SensReader.
    Scannet,
    /// TUM RGB-D (intrinsics from the sequence name, else freiburg1).
    Tum,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Pipeline {
    /// The paper's test-time path (coarse matches as anchors, soft-argmax, Kabsch).
    TestTime,
    /// The training-time forward pass of the checkpoint's method in evaluation mode.
    Training,
}

/// Evaluate registration on a sequence.
#[derive(clap::Args)]
pub struct Args {
    /// The sequence directory, or a directory of sequences.
    #[arg(long)]
    dataset: PathBuf,
    /// Its layout.
    #[arg(long, value_enum, default_value = "auto")]
    layout: Layout,
    /// The model: `default` (the embedded default model), a run directory, a checkpoint
    /// directory, a model directory with `train-config.toml`, or a `.safetensors` file;
    /// without one an untrained network with seed 0 is evaluated.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Replace the model's backbone (the ResNet stem's weights and batch-norm statistics)
    /// by another checkpoint's or model's (a directory or its `network.safetensors`): tells
    /// which part of a model a result comes from.
    #[arg(long, value_name = "CHECKPOINT")]
    backbone_from: Option<PathBuf>,
    /// Where the network runs: `auto` (CUDA device 0 when libtorch sees one), `cpu`,
    /// `cuda` or `cuda:N`.
    #[arg(long, default_value = "auto")]
    device: anchorreg_network::DevicePreference,
    /// Which path registers a pair.
    #[arg(long, value_enum, default_value = "test-time")]
    pipeline: Pipeline,
    /// Frames between the two frames of a pair.
    #[arg(long, default_value_t = 20)]
    gap: usize,
    /// Every pair (k, k + gap) instead of the UR&R pairs frames[::gap].
    #[arg(long)]
    sliding: bool,
    /// The pairs of a pair-list file instead (`SCENE ID_I ID_J` lines or SuperGlue's
    /// ScanNet format, frame ids of the dataset; the scene names the sequence).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["sliding"])]
    pairs: Option<PathBuf>,
    /// Depth beyond this range (metres) is ignored by the test-time path.
    #[arg(long, default_value_t = RegistrarConfig::default().max_depth)]
    max_depth: f32,
    /// Network input size (default: `RegistrarConfig::default()`'s for the test-time path,
    /// the training configuration's for the training path).
    #[arg(long)]
    size: Option<u32>,
    /// The method's row name (default: ours, untrained, or the trained method's name).
    #[arg(long)]
    name: Option<String>,
    /// Beyond the paper: the coarse plan over candidate pairs only, the cells of each 2 x 2
    /// block's K best blocks by mean descriptor in the other frame (both frames propose),
    /// with a sparse Sinkhorn; without it, the paper's all-pairs plan.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    coarse_blocks: Option<u64>,
    /// Summaries to merge into the tables as extra rows: directories holding a
    /// `summary.json` (the classical peers' or this tool's) or the files themselves.
    #[arg(long, num_args = 1.., alias = "merge")]
    peers: Vec<PathBuf>,
    /// Output directory for `pairs.json`, `summary.json` and `summary.md`.
    #[arg(long, default_value = "out/eval")]
    out: PathBuf,
    /// Beyond the paper: refine every pose on both depth maps (point-to-plane ICP, coarse
    /// to fine) and the model's correspondences, kept where it raises the clouds'
    /// overlap; the row name gets `+ refine`.
    #[arg(long)]
    refine: bool,
    /// The correspondences' reprojection term against the depth term's in `--refine`;
    /// `0` refines on depth alone (a peer's seed always does).
    #[arg(long, default_value_t = anchorreg::refine::DenseRefinement::default().match_weight,
          value_parser = crate::register::parse_match_weight)]
    refine_match_weight: f64,
    /// The correspondences' error in `--refine`: `reprojection` (through the source
    /// depth) or `epipolar` (colour alone).
    #[arg(long, default_value = "reprojection", value_parser = crate::register::parse_match_term)]
    refine_match_term: anchorreg_geometry::icp::MatchTerm,
    /// Where the evaluated poses come from: `network` (the model), `identity`, or a
    /// peer's `pairs.json` (its `--peer-method` records), to score or `--refine` them.
    #[arg(long, default_value = "network", value_name = "network|identity|FILE")]
    poses_from: String,
    /// The method of `--poses-from FILE` whose poses are read.
    #[arg(long, default_value = "sift_ransac")]
    peer_method: String,
}

/// A peer's poses by pair of frame positions, from its `pairs.json`
/// (`records.<method>[].{i, j, t_ij}`, `t_ij` row-major 4x4).
fn read_peer_poses(
    path: &std::path::Path,
    method: &str,
) -> Result<std::collections::HashMap<(usize, usize), anchorreg_geometry::Se3>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the peer poses {}", path.display()))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    let Some(records) = value["records"][method].as_array() else {
        bail!(
            "{} holds no records of method `{method}` (records.{method})",
            path.display()
        );
    };
    let mut poses = std::collections::HashMap::new();
    for (k, record) in records.iter().enumerate() {
        let index = |key: &str| {
            record[key]
                .as_u64()
                .map(|v| v as usize)
                .with_context(|| format!("{}: record {k} lacks `{key}`", path.display()))
        };
        let rows: Vec<f64> = record["t_ij"]
            .as_array()
            .into_iter()
            .flatten()
            .flat_map(|row| row.as_array().into_iter().flatten())
            .filter_map(serde_json::Value::as_f64)
            .collect();
        if rows.len() != 16 {
            bail!("{}: record {k}'s t_ij is not a 4x4 matrix", path.display());
        }
        let m = nalgebra::Matrix4::from_row_slice(&rows);
        let pose = anchorreg_geometry::Se3::from_matrix4(&m)
            .with_context(|| format!("{}: record {k}'s t_ij", path.display()))?;
        poses.insert((index("i")?, index("j")?), pose);
    }
    Ok(poses)
}

fn open(args: &Args) -> Result<Vec<Sequence>> {
    let tum_layout = matches!(args.layout, Layout::Tum)
        || (matches!(args.layout, Layout::Auto) && args.dataset.join("rgb.txt").is_file());
    Ok(if tum_layout {
        let name = args.dataset.to_string_lossy().to_string();
        let intrinsics =
            tum::TumIntrinsics::from_sequence_name(&name).unwrap_or(tum::TumIntrinsics::Freiburg1);
        vec![tum::open(&args.dataset, &tum::TumOptions::new(intrinsics))?]
    } else if matches!(args.layout, Layout::Scannet) {
        vec![scannet::open(&args.dataset)?]
    } else {
        open_dataset(&args.dataset)?
    })
}

/// The network and, where known, the configuration it was trained with; with
/// `--backbone-from`, its backbone replaced.
fn model(args: &Args) -> Result<(FeatureNetwork, Option<TrainConfig>, String)> {
    let (mut net, config, name) = trained_model(args)?;
    if let Some(path) = &args.backbone_from {
        let file = anchorreg_trainer::train::checkpoint::weights_file(path);
        net.load_backbone_weights(&file)
            .with_context(|| format!("--backbone-from {}", file.display()))?;
    }
    Ok((net, config, name))
}

/// The network of `--checkpoint` and, where known, the configuration it was trained with.
fn trained_model(args: &Args) -> Result<(FeatureNetwork, Option<TrainConfig>, String)> {
    let device = crate::device::resolve(args.device)?;
    Ok(match &args.checkpoint {
        // The test-time path needs no training configuration: a bare weights file will do.
        Some(path)
            if args.pipeline == Pipeline::TestTime
                && path.is_file()
                && load_model(path, device).is_err() =>
        {
            let net = FeatureNetwork::load(path, device)
                .with_context(|| format!("loading the network {}", path.display()))?;
            (net, None, "ours".to_string())
        }
        Some(path) => {
            let m = load_model(path, device)
                .with_context(|| format!("loading the model {}", path.display()))?;
            let name = match args.pipeline {
                Pipeline::TestTime => "ours".to_string(),
                Pipeline::Training => match m.config.method {
                    anchorreg_trainer::Method::Ours => "ours (training path)".to_string(),
                    other => anchorreg_trainer::baselines::method_name(other).to_string(),
                },
            };
            (m.net, Some(m.config), name)
        }
        None => (
            FeatureNetwork::with_seed(&NetworkConfig::default(), device, 0)?,
            None,
            "untrained".to_string(),
        ),
    })
}

pub fn run(args: Args) -> Result<()> {
    // Settings and the output directory are checked before any work.
    if !(args.max_depth.is_finite() && args.max_depth > 0.0) {
        bail!(
            "--max-depth must be a positive number of metres, got {}",
            args.max_depth
        );
    }
    if let Some(size) = args.size
        && (size < 32 || !size.is_multiple_of(16))
    {
        bail!("--size must be a multiple of 16 and at least 32, got {size}");
    }
    check_output_dir("--out", &args.out)?;
    let sequences =
        open(&args).with_context(|| format!("cannot open {}", args.dataset.display()))?;
    for sequence in &sequences {
        check_sequence_size(sequence)?;
        check_sequence_camera(sequence).context("the dataset's intrinsics")?;
    }
    let pair_list = match &args.pairs {
        Some(path) => Some(read_pair_list(path).context("cannot read the pair list")?),
        None => None,
    };
    let mut pairs: Vec<(usize, usize, usize)> = Vec::new();
    for (s, sequence) in sequences.iter().enumerate() {
        let list = match (&pair_list, &args.pairs) {
            (Some(entries), Some(path)) => resolve_pair_list(entries, sequence, path)?,
            _ if args.sliding => sliding_pairs(sequence.len(), args.gap)?,
            _ => urr_test_pairs(sequence.len(), args.gap)?,
        };
        pairs.extend(list.into_iter().map(|(i, j)| (s, i, j)));
    }
    if let (true, Some(path)) = (pairs.is_empty(), &args.pairs) {
        bail!(
            "no pair of {} names a sequence of {} (sequences: {:?})",
            path.display(),
            args.dataset.display(),
            sequences.iter().map(Sequence::name).collect::<Vec<_>>()
        );
    }
    if pairs.is_empty() {
        bail!(
            "{} (sequence lengths {:?}) gives no pair at gap {}",
            args.dataset.display(),
            sequences.iter().map(Sequence::len).collect::<Vec<_>>(),
            args.gap
        );
    }
    let (net, trained, default_name) = model(&args)?;
    let given = match args.poses_from.as_str() {
        "network" | "identity" => None,
        file => Some(read_peer_poses(
            std::path::Path::new(file),
            &args.peer_method,
        )?),
    };
    let default_name = match (args.poses_from.as_str(), &given) {
        ("identity", _) => "identity".to_string(),
        (_, Some(_)) => args.peer_method.clone(),
        _ => default_name,
    };
    let name = args.name.clone().unwrap_or(match args.refine {
        true => format!("{default_name} + refine"),
        false => default_name,
    });
    let registrar;
    let training_config;
    let max_depth;
    let network_method = match args.pipeline {
        Pipeline::TestTime => {
            max_depth = args.max_depth;
            let config = RegistrarConfig {
                image_size: args.size.unwrap_or(RegistrarConfig::default().image_size),
                max_depth: args.max_depth,
                coarse_candidate_blocks: args.coarse_blocks.map(|k| k as usize),
                ..RegistrarConfig::default()
            };
            registrar = Registrar::new(net, config);
            Method::Registrar(&registrar)
        }
        Pipeline::Training => {
            let mut config = trained.unwrap_or_else(TrainConfig::cpu);
            if let Some(size) = args.size {
                config.data.image_size = size;
            }
            config.validate()?;
            max_depth = config.data.max_depth;
            training_config = (net, config);
            Method::Training {
                net: &training_config.0,
                config: &training_config.1,
            }
        }
    };
    let source_method = match (args.poses_from.as_str(), &given) {
        ("identity", _) => Method::Identity,
        (_, Some(poses)) => Method::Given(poses),
        _ => network_method,
    };
    let method = match args.refine {
        true => Method::Refined {
            seed: &source_method,
            settings: anchorreg::refine::DenseRefinement {
                max_depth,
                match_weight: args.refine_match_weight,
                match_term: args.refine_match_term,
                ..Default::default()
            },
        },
        false => source_method,
    };
    let bar = ProgressBar::new(pairs.len() as u64);
    bar.set_style(ProgressStyle::with_template(
        "{bar:40} {pos}/{len} pairs {elapsed} {msg}",
    )?);
    let mut ours: Vec<PairRecord> = Vec::new();
    let mut identity: Vec<PairRecord> = Vec::new();
    let named = sequences.len() > 1;
    for &(s, i, j) in &pairs {
        let sequence = &sequences[s];
        let pair = sequence
            .load_pair(i, j)
            .with_context(|| format!("loading pair ({i}, {j}) of {}", sequence.name()))?;
        for (k, frame) in [(i, &pair.source), (j, &pair.target)] {
            let entry = &sequence.entries()[k];
            check_frame(frame, &entry.color_path, &entry.depth_path, max_depth).with_context(
                || {
                    format!(
                        "pair ({i}, {j}) of {} cannot be registered",
                        sequence.name()
                    )
                },
            )?;
        }
        let tag = |mut r: PairRecord| {
            if named {
                r.sequence = Some(sequence.name().to_string());
            }
            r
        };
        ours.push(tag(evaluate_pair(
            &method,
            &pair.source,
            &pair.target,
            i,
            j,
        )
        .with_context(|| {
            format!("registering pair ({i}, {j}) of {}", sequence.name())
        })?));
        identity.push(tag(evaluate_pair(
            &Method::Identity,
            &pair.source,
            &pair.target,
            i,
            j,
        )?));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let summaries = vec![
        summarize_records(&name, &ours)?,
        summarize_records("identity", &identity)?,
    ];
    let mut table: Vec<EvalSummary> = summaries.clone();
    for note in merge_summaries(&mut table, &args.peers)? {
        eprintln!("{note}");
    }
    let tables = markdown_tables(&table);
    println!("{tables}");
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    write_atomic(
        &args.out.join("pairs.json"),
        serde_json::to_string_pretty(&ours)?.as_bytes(),
    )?;
    write_atomic(
        &args.out.join("summary.json"),
        serde_json::to_string_pretty(&summaries)?.as_bytes(),
    )?;
    write_atomic(&args.out.join("summary.md"), tables.as_bytes())?;
    Ok(())
}
