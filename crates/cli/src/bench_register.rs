//! `anchorreg bench-register`: timing and accuracy sweeps of the test-time path.
//!
//! - `speed`: seconds per pair and per stage of [`Registrar::register`] on the sliding
//!   pairs of a sequence, optionally beside a peer's `summary.json` (the SIFT + RANSAC
//!   peer of `data-scripts/peers`, timed on the same pairs) with the ratio;
//! - `sinkhorn`: accuracy against the number of coarse Sinkhorn iterations on a real
//!   sequence and on held-out rendered pairs, as a table and a PNG chart;
//! - `inner`: the paper's path beside the training-time inner iterations run at test time
//!   (`RegistrarConfig::inner_iterations`), accuracy and time.
//!
//! Every registration uses the embedded default model unless `--checkpoint` is given.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anchorreg::default_model;
use anchorreg::registrar::{Registrar, RegistrarConfig, RegistrationTimes};
use anchorreg_geometry::Se3;
use anchorreg_geometry::metrics::{PoseError, median, pose_error};
use anchorreg_rgbd::FramePair;
use anchorreg_rgbd::loaders::threedmatch;
use anchorreg_rgbd::sampling::sliding_pairs;
use anchorreg_rgbd::writer::write_atomic;
use anchorreg_trainer::default_model::train_config;
use anchorreg_trainer::train::data::validation_clips;
use anchorreg_trainer::train::plot::{Axes, Chart, write_chart};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use serde::{Deserialize, Serialize};

/// Timing and accuracy sweeps of the test-time registration path.
#[derive(Args)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Seconds per pair and per stage, beside a peer's timing.
    Speed(SpeedArgs),
    /// Accuracy against the number of coarse Sinkhorn iterations (table and chart).
    Sinkhorn(SweepArgs),
    /// The paper's path beside the inner iterations at test time.
    Inner(SweepArgs),
    /// The network calls of the path one by one on the first pair (milliseconds).
    Profile(SpeedArgs),
    /// Redraws the chart from the `sinkhorn.json` a `sinkhorn` run wrote.
    Chart {
        /// The `sinkhorn.json`.
        rows: PathBuf,
        /// The PNG to write.
        chart: PathBuf,
    },
}

#[derive(Args, Clone)]
struct Common {
    /// A 3DMatch/SUN3D-layout sequence directory.
    #[arg(long, default_value = "data/samples/sun3d-office-fragment")]
    dataset: PathBuf,
    /// Frames between the two frames of a sliding pair.
    #[arg(long, default_value_t = 20)]
    gap: usize,
    /// Network input size.
    #[arg(long, default_value_t = 128)]
    size: u32,
    /// A checkpoint; the embedded default model without one.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Where the network runs: `auto` (CUDA device 0 when libtorch sees one), `cpu`,
    /// `cuda` or `cuda:N`.
    #[arg(long, default_value = "auto")]
    device: anchorreg_network::DevicePreference,
    /// Use at most this many pairs of the sequence (all by default).
    #[arg(long)]
    max_pairs: Option<usize>,
    /// Coarse Sinkhorn iterations (the registrar's default without it).
    #[arg(long)]
    coarse_iterations: Option<usize>,
    /// Anchor matches of the distance embedding and the inner iterations (the registrar's
    /// default without it).
    #[arg(long)]
    max_embedding_anchors: Option<usize>,
    /// Beyond the paper: the coarse plan over candidate pairs only, the cells of each 2 x 2
    /// block's K best blocks by mean descriptor in the other frame (both frames propose),
    /// with a sparse Sinkhorn; without it, the paper's all-pairs plan.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    coarse_blocks: Option<u64>,
}

#[derive(Args)]
struct SpeedArgs {
    #[command(flatten)]
    common: Common,
    /// Untimed registrations before the timed ones.
    #[arg(long, default_value_t = 2)]
    warmup: usize,
    /// A peer's `summary.json` (schema `anchorreg-peers/1`) to compare against.
    #[arg(long)]
    peer: Option<PathBuf>,
    /// The peer method to read from it.
    #[arg(long, default_value = "sift_ransac")]
    peer_method: String,
    /// Write the per-pair times here (JSON).
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct SweepArgs {
    #[command(flatten)]
    common: Common,
    /// Values of the swept setting (coarse Sinkhorn iterations, or inner iterations).
    #[arg(long, value_delimiter = ',')]
    values: Option<Vec<usize>>,
    /// Held-out rendered pairs (clips of the default model's training configuration).
    #[arg(long, default_value_t = 32)]
    rendered: usize,
    /// Output directory for the JSON results (and the chart of `sinkhorn`).
    #[arg(long, default_value = "out/register-bench")]
    out: PathBuf,
    /// Where to write the chart (`sinkhorn` only).
    #[arg(long)]
    chart: Option<PathBuf>,
}

fn registrar(common: &Common, config: RegistrarConfig) -> Result<Registrar> {
    let device = common.device.resolve()?;
    Ok(match &common.checkpoint {
        Some(path) => Registrar::from_checkpoint_on(path, config, device)?,
        None => default_model::registrar_on(config, device)?,
    })
}

fn base_config(common: &Common) -> RegistrarConfig {
    let defaults = RegistrarConfig::default();
    RegistrarConfig {
        image_size: common.size,
        coarse_iterations: common
            .coarse_iterations
            .unwrap_or(defaults.coarse_iterations),
        max_embedding_anchors: common
            .max_embedding_anchors
            .unwrap_or(defaults.max_embedding_anchors),
        coarse_candidate_blocks: common.coarse_blocks.map(|k| k as usize),
        ..defaults
    }
}

fn sequence_pairs(common: &Common) -> Result<Vec<FramePair>> {
    let sequence = threedmatch::open(&common.dataset)
        .with_context(|| format!("cannot open {}", common.dataset.display()))?;
    let mut pairs = sliding_pairs(sequence.len(), common.gap)?;
    if let Some(n) = common.max_pairs {
        pairs.truncate(n);
    }
    if pairs.is_empty() {
        bail!(
            "{} frames give no pair at gap {}",
            sequence.len(),
            common.gap
        );
    }
    pairs
        .iter()
        .map(|&(i, j)| Ok(sequence.load_pair(i, j)?))
        .collect()
}

/// Consecutive frames of held-out rendered clips (the default model's training gap).
fn rendered_pairs(count: usize) -> Result<Vec<FramePair>> {
    let config = train_config()?;
    let clips = validation_clips(&config, count.div_ceil(2))?;
    let mut out = Vec::new();
    for clip in clips {
        for w in clip.frames.windows(2) {
            if out.len() < count {
                out.push(FramePair {
                    source: w[0].clone(),
                    target: w[1].clone(),
                });
            }
        }
    }
    Ok(out)
}

fn truth(pair: &FramePair) -> Result<Se3> {
    pair.ground_truth().with_context(|| {
        format!(
            "pair {} {} lacks ground truth",
            pair.source.name, pair.target.name
        )
    })
}

fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len().max(1) as f64
}

#[derive(Serialize)]
struct SpeedReport {
    dataset: String,
    size: u32,
    gap: usize,
    pairs: usize,
    threads: usize,
    seconds_per_pair_mean: f64,
    seconds_per_pair_median: f64,
    stages_mean: RegistrationTimes,
    peer_method: Option<String>,
    peer_seconds_per_pair: Option<f64>,
    peer_preprocess_seconds_per_pair: Option<f64>,
    ratio: Option<f64>,
    per_pair: Vec<RegistrationTimes>,
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn speed(args: &SpeedArgs) -> Result<()> {
    let common = &args.common;
    let pairs = sequence_pairs(common)?;
    let registrar = registrar(common, base_config(common))?;
    for pair in pairs.iter().cycle().take(args.warmup) {
        registrar.register(&pair.source, &pair.target)?;
    }
    let load_before = load_average();
    let mut totals = Vec::new();
    let mut per_pair = Vec::new();
    for pair in &pairs {
        let clock = Instant::now();
        let r = registrar.register(&pair.source, &pair.target)?;
        totals.push(clock.elapsed().as_secs_f64());
        per_pair.push(r.times);
    }
    let stage =
        |f: fn(&RegistrationTimes) -> f64| mean(&per_pair.iter().map(f).collect::<Vec<_>>());
    let stages_mean = RegistrationTimes {
        prepare: stage(|t| t.prepare),
        features: stage(|t| t.features),
        coarse: stage(|t| t.coarse),
        fine: stage(|t| t.fine),
        inner: stage(|t| t.inner),
        pose: stage(|t| t.pose),
        refine: stage(|t| t.refine),
    };
    let ours = mean(&totals);
    let (peer_seconds, peer_pre) = match &args.peer {
        Some(path) => {
            let (s, p) = peer_seconds(path, &args.peer_method)?;
            (Some(s), Some(p))
        }
        None => (None, None),
    };
    let ratio = peer_seconds.map(|p| ours / p);
    let report = SpeedReport {
        dataset: common.dataset.display().to_string(),
        size: common.size,
        gap: common.gap,
        pairs: pairs.len(),
        threads: tch::get_num_threads() as usize,
        seconds_per_pair_mean: ours,
        seconds_per_pair_median: median(&totals),
        stages_mean,
        peer_method: args.peer.as_ref().map(|_| args.peer_method.clone()),
        peer_seconds_per_pair: peer_seconds,
        peer_preprocess_seconds_per_pair: peer_pre,
        ratio,
        per_pair,
    };
    println!(
        "size {} | coarse iterations {} | {} pairs | libtorch threads {} | load average {} (before) {} (after)",
        common.size,
        registrar.config().coarse_iterations,
        report.pairs,
        report.threads,
        load_before,
        load_average()
    );
    println!(
        "ours: {:.4} s/pair mean, {:.4} median | prepare {:.4} features {:.4} coarse {:.4} fine {:.4} inner {:.4} pose {:.4}",
        ours,
        report.seconds_per_pair_median,
        stages_mean.prepare,
        stages_mean.features,
        stages_mean.coarse,
        stages_mean.fine,
        stages_mean.inner,
        stages_mean.pose
    );
    if let (Some(p), Some(pre), Some(r)) = (peer_seconds, peer_pre, ratio) {
        println!(
            "{}: {:.4} s/pair (method) + {:.4} s/pair (its preprocessing, 2 frames) | ratio ours / peer method: {:.2} | ours / (peer method + preprocessing): {:.2}",
            args.peer_method,
            p,
            pre,
            r,
            ours / (p + pre)
        );
    }
    if let Some(out) = &args.out {
        create_parent(out)?;
        write_atomic(out, serde_json::to_string_pretty(&report)?.as_bytes())?;
    }
    Ok(())
}

/// `(seconds per pair of the method, preprocessing seconds of two frames)` from a peer's
/// `summary.json`.
fn peer_seconds(path: &Path, method: &str) -> Result<(f64, f64)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    let pre = json["preprocess_seconds_per_frame"].as_f64().unwrap_or(0.0) * 2.0;
    let methods = json["methods"]
        .as_array()
        .with_context(|| format!("{} has no methods", path.display()))?;
    let seconds = methods
        .iter()
        .find(|m| m["method"].as_str() == Some(method))
        .and_then(|m| m["seconds_per_pair"].as_f64())
        .with_context(|| format!("{} has no timed method {method}", path.display()))?;
    Ok((seconds, pre))
}

/// Accuracy and time of one setting on one pair set.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Row {
    set: String,
    value: usize,
    pairs: usize,
    rotation_median_deg: f64,
    translation_median_cm: f64,
    rotation_mean_deg: f64,
    translation_mean_cm: f64,
    /// Pairs within 5 degrees and 5 cm (both), percent.
    accuracy_5deg_5cm: f64,
    /// Pairs within 5 degrees, percent.
    rotation_accuracy_5deg: f64,
    /// Pairs within 5 cm, percent.
    translation_accuracy_5cm: f64,
    seconds_per_pair: f64,
}

fn evaluate(set: &str, value: usize, registrar: &Registrar, pairs: &[FramePair]) -> Result<Row> {
    let mut errors: Vec<PoseError> = Vec::new();
    let mut seconds = Vec::new();
    for pair in pairs {
        let clock = Instant::now();
        let r = registrar.register(&pair.source, &pair.target)?;
        seconds.push(clock.elapsed().as_secs_f64());
        errors.push(pose_error(&r.t_ij, &truth(pair)?)?);
    }
    let rot: Vec<f64> = errors.iter().map(|e| e.rotation_deg).collect();
    let tra: Vec<f64> = errors.iter().map(|e| e.translation_cm).collect();
    let percent = |f: &dyn Fn(&PoseError) -> bool| {
        100.0 * errors.iter().filter(|e| f(e)).count() as f64 / errors.len().max(1) as f64
    };
    Ok(Row {
        set: set.to_string(),
        value,
        pairs: pairs.len(),
        rotation_median_deg: median(&rot),
        translation_median_cm: median(&tra),
        rotation_mean_deg: mean(&rot),
        translation_mean_cm: mean(&tra),
        accuracy_5deg_5cm: percent(&|e| e.rotation_deg <= 5.0 && e.translation_cm <= 5.0),
        rotation_accuracy_5deg: percent(&|e| e.rotation_deg <= 5.0),
        translation_accuracy_5cm: percent(&|e| e.translation_cm <= 5.0),
        seconds_per_pair: mean(&seconds),
    })
}

fn table(setting: &str, rows: &[Row]) -> String {
    let mut out = format!(
        "| set | {setting} | pairs | R med (deg) | t med (cm) | R mean | t mean | R acc 5 deg | t acc 5 cm | both 5 deg & 5 cm | s/pair |\n|---|---|---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} | {:.1} | {:.1} | {:.3} |\n",
            r.set,
            r.value,
            r.pairs,
            r.rotation_median_deg,
            r.translation_median_cm,
            r.rotation_mean_deg,
            r.translation_mean_cm,
            r.rotation_accuracy_5deg,
            r.translation_accuracy_5cm,
            r.accuracy_5deg_5cm,
            r.seconds_per_pair
        ));
    }
    out
}

fn sweep(args: &SweepArgs, inner: bool) -> Result<Vec<Row>> {
    let common = &args.common;
    let values = args.values.clone().unwrap_or_else(|| {
        if inner {
            vec![0, 1, 2, 4]
        } else {
            vec![1, 2, 5, 10, 20, 50, 100]
        }
    });
    let sets = [
        (
            format!(
                "{} sliding gap {}",
                common
                    .dataset
                    .file_name()
                    .map_or("sequence".into(), |n| n.to_string_lossy().to_string()),
                common.gap
            ),
            sequence_pairs(common)?,
        ),
        (
            "rendered held-out".to_string(),
            rendered_pairs(args.rendered)?,
        ),
    ];
    let base = base_config(common);
    let mut registrar = registrar(common, base)?;
    let mut rows = Vec::new();
    for &value in &values {
        let config = if inner {
            RegistrarConfig {
                inner_iterations: value,
                ..base
            }
        } else {
            RegistrarConfig {
                coarse_iterations: value.max(1),
                ..base
            }
        };
        registrar.set_config(config);
        for (name, pairs) in &sets {
            if pairs.is_empty() {
                continue;
            }
            let row = evaluate(name, value, &registrar, pairs)?;
            eprintln!(
                "{name} {value}: R med {:.2} deg, t med {:.2} cm, 5/5 {:.1}%, {:.3} s/pair",
                row.rotation_median_deg,
                row.translation_median_cm,
                row.accuracy_5deg_5cm,
                row.seconds_per_pair
            );
            rows.push(row);
        }
    }
    Ok(rows)
}

fn chart(rows: &[Row], path: &Path) -> Result<()> {
    let sets: Vec<String> = {
        let mut s: Vec<String> = rows.iter().map(|r| r.set.clone()).collect();
        s.dedup();
        s.sort();
        s.dedup();
        s
    };
    // Two panels: median errors (left) and accuracy (right); the x axis is log-scaled.
    let colors = [[30, 90, 220], [210, 40, 40]];
    let series = |f: fn(&Row) -> f64, dashed: bool| {
        sets.iter()
            .enumerate()
            .map(|(k, set)| anchorreg_trainer::train::plot::Line {
                points: rows
                    .iter()
                    .filter(|r| &r.set == set)
                    .map(|r| ((r.value as f64).log10(), f(r)))
                    .collect(),
                color: colors[k % colors.len()],
                dashed,
                label: set.clone(),
            })
            .collect::<Vec<_>>()
    };
    let mut left = series(|r| r.rotation_median_deg, false);
    left.extend(series(|r| r.translation_median_cm, true));
    // Head room above the lines for the legend.
    let highest = rows
        .iter()
        .map(|r| r.rotation_median_deg.max(r.translation_median_cm))
        .fold(0.0, f64::max);
    let mut right = series(|r| r.accuracy_5deg_5cm, false);
    right.extend(series(|r| r.rotation_accuracy_5deg, true));
    let x_ticks: Vec<(f64, String)> = {
        let mut v: Vec<usize> = rows.iter().map(|r| r.value).collect();
        v.sort_unstable();
        v.dedup();
        v.iter()
            .map(|&x| ((x as f64).log10(), x.to_string()))
            .collect()
    };
    let charts = [
        Chart {
            title: "MEDIAN ERROR: SOLID ROTATION (DEG), DASHED TRANSLATION (CM)".into(),
            axes: Axes {
                x_label: "COARSE SINKHORN ITERATIONS (LOG SCALE)".into(),
                y_label: "DEG / CM".into(),
                x_ticks: Some(x_ticks.clone()),
                y_min: Some(0.0),
                y_max: Some((highest * 1.4).ceil().max(1.0)),
            },
            lines: left,
        },
        Chart {
            title: "ACCURACY: SOLID 5 DEG AND 5 CM, DASHED 5 DEG".into(),
            axes: Axes {
                x_label: "COARSE SINKHORN ITERATIONS (LOG SCALE)".into(),
                y_label: "% OF PAIRS".into(),
                x_ticks: Some(x_ticks),
                y_min: Some(0.0),
                y_max: Some(120.0),
            },
            lines: right,
        },
    ];
    write_chart(&charts, path)?;
    Ok(())
}

fn profile(args: &SpeedArgs) -> Result<()> {
    use anchorreg::pipeline::clip::PreparedClip;
    use anchorreg_rgbd::Clip;
    let common = &args.common;
    let pairs = sequence_pairs(common)?;
    let registrar = registrar(common, base_config(common))?;
    let net = registrar.network();
    let pair = &pairs[0];
    let clip = Clip {
        frames: vec![pair.source.clone(), pair.target.clone()],
    };
    let reps = 10;
    let time = |name: &str, f: &mut dyn FnMut() -> Result<()>| -> Result<()> {
        for _ in 0..args.warmup {
            f()?;
        }
        let mut t = Vec::new();
        for _ in 0..reps {
            let c = Instant::now();
            f()?;
            t.push(c.elapsed().as_secs_f64() * 1e3);
        }
        println!(
            "{name:<28} median {:8.2} ms  min {:8.2} ms",
            median(&t),
            t.iter().copied().fold(f64::INFINITY, f64::min)
        );
        Ok(())
    };
    tch::no_grad(|| -> Result<()> {
        let prepared = PreparedClip::new(&clip, common.size, 6.0, net.device())?;
        time("prepare", &mut || {
            PreparedClip::new(&clip, common.size, 6.0, net.device())?;
            Ok(())
        })?;
        let backbone = net.extract(&prepared.images, false)?;
        time("extract", &mut || {
            let _ = net.extract(&prepared.images, false)?;
            Ok(())
        })?;
        time("coarse descriptors", &mut || {
            let _ = net.coarse_descriptors(&backbone.features)?;
            Ok(())
        })?;
        time("refine (no embedding)", &mut || {
            net.refine(&backbone.features, None).ok();
            Ok(())
        })?;
        let k = 64i64;
        let anchors = tch::Tensor::rand([2, k, 3], (tch::Kind::Float, net.device()));
        let geometry = anchorreg_network::AnchorGeometry {
            points: &prepared.half_points,
            point_valid: Some(&prepared.half_valid),
            anchors: &anchors,
            anchor_valid: None,
        };
        time("refine (embedding)", &mut || {
            let _ = net.refine(&backbone.features, Some(&geometry))?;
            Ok(())
        })?;
        let up = net.upsample_features(&backbone.features)?;
        time("upsample", &mut || {
            let _ = net.upsample_features(&backbone.features)?;
            Ok(())
        })?;
        let sz = up.size();
        let points = prepared
            .half_points
            .view([2, 3, -1])
            .permute([0, 2, 1])
            .contiguous();
        let valid = tch::Tensor::ones([2, k], (tch::Kind::Float, net.device()));
        time("mean distance + encoding", &mut || {
            let rho =
                anchorreg_network::embedding::anchor_mean_distance(&points, &anchors, &valid)?;
            let _ = anchorreg_network::embedding::sinusoidal_encoding(&(rho / 0.2), 64);
            Ok(())
        })?;
        let rho = anchorreg_network::embedding::anchor_mean_distance(&points, &anchors, &valid)?;
        let emb = anchorreg_network::embedding::sinusoidal_encoding(&(rho / 0.2), 64);
        let tokens = up.view([sz[0], sz[1], -1]).permute([0, 2, 1]);
        time("attention (linear)", &mut || {
            let _ = net
                .attention()
                .forward_with_kernel(&tokens, Some(&emb), None, false)?;
            Ok(())
        })?;
        let tokens_c = tokens.contiguous();
        time("attention (contiguous)", &mut || {
            let _ = net
                .attention()
                .forward_with_kernel(&tokens_c, Some(&emb), None, false)?;
            Ok(())
        })?;
        // The test-time path's sparse refinement: 400 centres in frame 0, 60 % of frame 1.
        let length = sz[2] * sz[3];
        let pixels = vec![
            (0..length).step_by(10).take(400).collect::<Vec<i64>>(),
            (0..length).filter(|p| p % 5 < 3).collect::<Vec<i64>>(),
        ];
        time("refine_at (400 + 60 %)", &mut || {
            let _ = net.refine_at(&backbone.features, Some(&geometry), &pixels)?;
            Ok(())
        })?;
        // The unfused head over the rows against the fused descriptors, twice in turn
        // against drift of the machine's speed.
        for _ in 0..2 {
            time("refine_at + fine head", &mut || {
                for rows in net.refine_at(&backbone.features, Some(&geometry), &pixels)? {
                    let _ = net.fine_row_descriptors(&rows)?;
                }
                Ok(())
            })?;
            time("fine_descriptors_at (fused)", &mut || {
                let _ = net.fine_descriptors_at(&backbone.features, Some(&geometry), &pixels)?;
                Ok(())
            })?;
        }
        let fine = net.refine(&backbone.features, Some(&geometry))?;
        time("fine descriptors", &mut || {
            let _ = net.fine_descriptors(&fine)?;
            Ok(())
        })?;
        Ok(())
    })?;
    // The whole path locks the network itself: the guard held above must be released.
    drop(net);
    time("register", &mut || {
        registrar.register(&pair.source, &pair.target)?;
        Ok(())
    })
}

pub fn run(cli: Cli) -> Result<()> {
    match &cli.command {
        Command::Speed(args) => speed(args),
        Command::Profile(args) => profile(args),
        Command::Chart { rows, chart: path } => {
            let text = std::fs::read_to_string(rows)
                .with_context(|| format!("cannot read {}", rows.display()))?;
            let rows: Vec<Row> = serde_json::from_str(&text)
                .with_context(|| format!("{} is not a sweep's JSON", rows.display()))?;
            chart(&rows, path)
        }
        Command::Sinkhorn(args) => {
            let rows = sweep(args, false)?;
            let text = table("coarse Sinkhorn iterations", &rows);
            println!("{text}");
            create_parent(&args.out.join("sinkhorn.json"))?;
            write_atomic(
                &args.out.join("sinkhorn.json"),
                serde_json::to_string_pretty(&rows)?.as_bytes(),
            )?;
            write_atomic(&args.out.join("sinkhorn.md"), text.as_bytes())?;
            if let Some(path) = &args.chart {
                chart(&rows, path)?;
            }
            Ok(())
        }
        Command::Inner(args) => {
            let rows = sweep(args, true)?;
            let text = table("inner iterations", &rows);
            println!("{text}");
            create_parent(&args.out.join("inner.json"))?;
            write_atomic(
                &args.out.join("inner.json"),
                serde_json::to_string_pretty(&rows)?.as_bytes(),
            )?;
            write_atomic(&args.out.join("inner.md"), text.as_bytes())?;
            Ok(())
        }
    }
}

/// Creates the folder `path` will be written into.
fn create_parent(path: &Path) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    Ok(())
}
