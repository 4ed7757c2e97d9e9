//! `anchorreg register`: arguments, input modes and outputs.
//!
//! Input modes:
//! - files: `--source-color --source-depth --target-color --target-depth --intrinsics`;
//! - a dataset pair: `--dataset DIR --layout L --frames I J` (positions in the sequence,
//!   from 0);
//! - a dataset sequence: `--dataset DIR --layout L --sequence --trajectory OUT.txt`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anchorreg::default_model;
use anchorreg::export::ply::PlyOptions;
use anchorreg::export::report::{
    CONVENTION, CorrespondenceJson, FrameJson, GroundTruthJson, PairReport, REPORT_SCHEMA_VERSION,
};
use anchorreg::export::trajectory::{rebase, write_tum_trajectory};
use anchorreg::export::{matches, ply};
use anchorreg::registrar::{Registrar, RegistrarConfig, RegistrationStatus};
use anchorreg::registrar::{SequenceEdge, pair_count, register_frames};
use anchorreg_geometry::metrics::median;
use anchorreg_geometry::{Se3, TumPose};
use anchorreg_rgbd::loaders::Sequence;
use anchorreg_rgbd::loaders::discover::{Layout as DatasetLayout, OpenOptions, open_sequence_with};
use anchorreg_rgbd::loaders::logfile::{log_from_trajectory, write_log};
use anchorreg_rgbd::user::frames::{
    DEFAULT_DEPTH_UNITS_PER_METRE, FrameFiles, check_sequence_camera, load_frame,
    load_sequence_frame,
};
use anchorreg_rgbd::user::intrinsics::read_intrinsics;
use anchorreg_rgbd::writer::write_atomic;
use anchorreg_rgbd::{FramePair, RgbdError, RgbdFrame};
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::outputs::{check_frame, check_output_file, check_sequence_size};

/// Dataset layouts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Layout {
    /// 3DMatch / 7-Scenes / SUN3D (`frame-XXXXXX.{color,depth}.png`, `.pose.txt`,
    /// `camera-intrinsics.txt`; also what `anchorreg-render` writes).
    #[value(name = "3dmatch", alias = "threedmatch")]
    Threedmatch,
    /// ScanNet as exported by SensReader (`color/`, `depth/`, `pose/`, `intrinsic/`).
    Scannet,
    /// TUM RGB-D (`rgb.txt`, `depth.txt`, `groundtruth.txt`); intrinsics from
    /// `--intrinsics`, else the preset the directory name implies, else freiburg1.
    Tum,
}

/// Where a written trajectory starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Origin {
    /// The first registered frame at the identity.
    Identity,
    /// The first registered frame at its ground-truth pose from the dataset.
    GroundTruth,
}

/// Arguments of `anchorreg register`.
#[derive(Debug, Args)]
pub struct RegisterArgs {
    /// Source frame colour image (8-bit RGB/RGBA/grey PNG or JPEG).
    #[arg(long, value_name = "FILE", help_heading = "Frames from files")]
    source_color: Option<PathBuf>,
    /// Source frame depth (single-channel 16-bit PNG, registered to the colour image).
    #[arg(long, value_name = "FILE", help_heading = "Frames from files")]
    source_depth: Option<PathBuf>,
    /// Target frame colour image.
    #[arg(long, value_name = "FILE", help_heading = "Frames from files")]
    target_color: Option<PathBuf>,
    /// Target frame depth (16-bit PNG).
    #[arg(long, value_name = "FILE", help_heading = "Frames from files")]
    target_depth: Option<PathBuf>,
    /// Camera intrinsics of both frames: JSON `{"fx","fy","cx","cy"[,"width","height"]}`,
    /// one line `fx fy cx cy`, or a 3x3 K matrix. With `--layout tum` it replaces the
    /// preset.
    #[arg(long, value_name = "FILE")]
    intrinsics: Option<PathBuf>,
    /// Raw depth units per metre (depth = raw / scale): 1000 (millimetres) for files,
    /// 5000 for TUM; 3DMatch and ScanNet fix millimetres.
    #[arg(long, value_name = "UNITS")]
    depth_scale: Option<f32>,

    /// A dataset directory (instead of the frame files).
    #[arg(long, value_name = "DIR", help_heading = "Frames from a dataset")]
    dataset: Option<PathBuf>,
    /// The dataset's layout.
    #[arg(
        long,
        value_enum,
        default_value = "3dmatch",
        help_heading = "Frames from a dataset"
    )]
    layout: Layout,
    /// Source and target positions in the sequence (from 0).
    #[arg(
        long,
        num_args = 2,
        value_names = ["I", "J"],
        help_heading = "Frames from a dataset"
    )]
    frames: Option<Vec<usize>>,
    /// Register the sequence's frames start, start + stride, ... and write a trajectory.
    #[arg(long, help_heading = "Sequence")]
    sequence: bool,
    /// Every stride-th frame of the sequence.
    #[arg(long, default_value_t = 1, help_heading = "Sequence")]
    stride: usize,
    /// First position registered (inclusive).
    #[arg(long, default_value_t = 0, help_heading = "Sequence")]
    start: usize,
    /// Position where registration stops (exclusive; default: the end).
    #[arg(long, help_heading = "Sequence")]
    end: Option<usize>,
    /// The TUM trajectory to write (`timestamp tx ty tz qx qy qz qw`, camera-to-world).
    #[arg(long, value_name = "FILE", help_heading = "Sequence")]
    trajectory: Option<PathBuf>,
    /// The same trajectory in the Redwood / Open3D `.log` format (camera-to-world, one
    /// block `k k k+1` and a row-major 4x4 per frame).
    #[arg(long, value_name = "FILE", help_heading = "Sequence")]
    trajectory_log: Option<PathBuf>,
    /// Where the dataset's ground truth of the same frames goes, in TUM format (written
    /// when every frame has a pose; default: beside the trajectory, `NAME-gt.txt`), so
    /// that `evo_ape tum NAME-gt.txt NAME.txt` compares the two (with `--origin
    /// ground-truth` both start at the same pose; otherwise align them, `evo_ape -a`).
    #[arg(long, value_name = "FILE", help_heading = "Sequence")]
    ground_truth_trajectory: Option<PathBuf>,
    /// Where the trajectory starts: the first frame at the identity, or at its
    /// ground-truth pose.
    #[arg(
        long,
        value_enum,
        default_value = "identity",
        help_heading = "Sequence"
    )]
    origin: Origin,

    /// A checkpoint (`network.safetensors` beside its `network.json`); default: the
    /// embedded default model.
    #[arg(long, value_name = "FILE")]
    checkpoint: Option<PathBuf>,
    /// Where the network runs: `auto` (CUDA device 0 when libtorch sees one), `cpu`,
    /// `cuda` or `cuda:N`.
    #[arg(long, default_value = "auto")]
    device: anchorreg_network::DevicePreference,
    /// Network input size (centre crop, resize).
    #[arg(long, default_value_t = 128)]
    size: u32,
    /// Depth beyond this range (metres) is ignored.
    #[arg(long, default_value_t = RegistrarConfig::default().max_depth)]
    max_depth: f32,
    /// Beyond the paper: the coarse plan over candidate pairs only, the cells of each 2 x 2
    /// block's K best blocks by mean descriptor in the other frame (both frames propose),
    /// with a sparse Sinkhorn; without it, the paper's all-pairs plan.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    coarse_blocks: Option<u64>,
    /// Beyond the paper: refine the pose on both depth maps (point-to-plane ICP, coarse to
    /// fine) and the correspondences' reprojection error, kept only where it raises the
    /// clouds' overlap; the report's `refinement` says whether it was applied.
    #[arg(long)]
    refine: bool,
    /// The correspondences' term against the depth term's in `--refine`; `0` refines on
    /// depth alone.
    #[arg(long, default_value_t = anchorreg::refine::DenseRefinement::default().match_weight,
          value_parser = parse_match_weight)]
    refine_match_weight: f64,
    /// The correspondences' error in `--refine`: `reprojection` (through the source
    /// depth) or `epipolar` (colour alone).
    #[arg(long, default_value = "reprojection", value_parser = parse_match_term)]
    refine_match_term: anchorreg_geometry::icp::MatchTerm,

    /// Write the JSON here (atomically) instead of printing it.
    #[arg(long, value_name = "FILE", help_heading = "Outputs")]
    out: Option<PathBuf>,
    /// Include every correspondence in the JSON.
    #[arg(long, help_heading = "Outputs")]
    with_correspondences: bool,
    /// Write both clouds, coloured, aligned into the target camera, to this PLY file.
    #[arg(long, value_name = "FILE", help_heading = "Outputs")]
    ply: Option<PathBuf>,
    /// Every N-th pixel along each axis in the PLY.
    #[arg(long, default_value_t = 1, help_heading = "Outputs")]
    ply_stride: usize,
    /// ASCII PLY instead of binary little-endian.
    #[arg(long, help_heading = "Outputs")]
    ply_ascii: bool,
    /// Write the two images side by side with the strongest matches to this PNG.
    #[arg(long, value_name = "FILE", help_heading = "Outputs")]
    matches: Option<PathBuf>,
    /// Number of matches drawn.
    #[arg(long, default_value_t = 100, help_heading = "Outputs")]
    matches_top: usize,
}

/// Exit code of a registration that ran but found no pose (see `main`).
pub const EXIT_NO_POSE: u8 = 3;

/// Runs the command.
pub fn run(args: &RegisterArgs) -> Result<ExitCode> {
    let clock = Instant::now();
    if !(args.max_depth.is_finite() && args.max_depth > 0.0) {
        bail!(
            "--max-depth must be a positive number of metres, got {}",
            args.max_depth
        );
    }
    if args.size < 32 || !args.size.is_multiple_of(16) {
        bail!(
            "--size must be a multiple of 16 and at least 32, got {}",
            args.size
        );
    }
    if args.sequence {
        return run_sequence(args, clock).map(|()| ExitCode::SUCCESS);
    }
    if args.trajectory.is_some() {
        bail!("--trajectory needs --sequence");
    }
    // Every output is checked before any work, so that none is left half-written.
    for (flag, path) in [
        ("--out", &args.out),
        ("--ply", &args.ply),
        ("--matches", &args.matches),
    ] {
        if let Some(path) = path {
            check_output_file(flag, path)?;
        }
    }
    let (pair, source, target, load) = read_pair(args)?;
    let (registrar, model, model_seconds) = load_model(args)?;
    let register_clock = Instant::now();
    let result = registrar
        .register(&pair.source, &pair.target)
        .context("registration failed")?;
    let register_seconds = register_clock.elapsed().as_secs_f64();
    let t_ij = result.t_ij;
    let mut report = PairReport::new(&result);
    report.source = Some(source);
    report.target = Some(target);
    report.model = model;
    report.times_s.load = load;
    report.times_s.model = model_seconds;
    report.times_s.register = register_seconds;
    report.ground_truth = pair
        .ground_truth()
        .map(|truth| GroundTruthJson::new(&t_ij, &truth))
        .transpose()
        .context("the dataset's ground-truth pose")?;
    if args.with_correspondences {
        report.matches = Some(
            result
                .correspondences
                .iter()
                .map(CorrespondenceJson::from)
                .collect(),
        );
    }
    if let Some(path) = &args.ply {
        let options = PlyOptions {
            stride: args.ply_stride.max(1),
            max_depth: None,
            ascii: args.ply_ascii,
        };
        ply::write_aligned_clouds(path, &pair.source, &pair.target, &t_ij, &options)
            .with_context(|| format!("cannot write the aligned clouds to {}", path.display()))?;
    }
    if let Some(path) = &args.matches {
        matches::write_matches_png(
            path,
            &pair.source,
            &pair.target,
            &result.correspondences,
            args.matches_top,
        )
        .with_context(|| format!("cannot write the matches to {}", path.display()))?;
    }
    report.times_s.total = clock.elapsed().as_secs_f64();
    emit(args.out.as_deref(), &report)?;
    Ok(match &result.status {
        RegistrationStatus::Failed { reason } => {
            eprintln!("registration failed: {reason}");
            ExitCode::from(EXIT_NO_POSE)
        }
        RegistrationStatus::Degenerate { reason } => {
            eprintln!("warning: {reason}");
            ExitCode::SUCCESS
        }
        RegistrationStatus::Ok => ExitCode::SUCCESS,
    })
}

/// Prints `value` as pretty JSON, or writes it to `out` atomically.
fn emit<T: Serialize>(out: Option<&Path>, value: &T) -> Result<()> {
    let json = serde_json::to_string_pretty(value)?;
    match out {
        Some(path) => {
            write_atomic(path, format!("{json}\n").as_bytes())
                .with_context(|| format!("cannot write the report to {}", path.display()))?;
            eprintln!("wrote {}", path.display());
        }
        None => println!("{json}"),
    }
    Ok(())
}

fn frame_json(frame: &RgbdFrame, index: Option<usize>) -> FrameJson {
    FrameJson {
        name: frame.name.clone(),
        index,
        timestamp: frame.timestamp,
        size: [frame.camera.width, frame.camera.height],
    }
}

/// `--refine-match-weight`: a finite weight, not negative.
pub(crate) fn parse_match_weight(s: &str) -> Result<f64, String> {
    let w: f64 = s
        .trim()
        .parse()
        .map_err(|e| format!("bad weight {s:?}: {e}"))?;
    match w.is_finite() && w >= 0.0 {
        true => Ok(w),
        false => Err(format!("weight {w} must be finite and not negative")),
    }
}

/// `--refine-match-term`: `reprojection` or `epipolar`.
pub(crate) fn parse_match_term(s: &str) -> Result<anchorreg_geometry::icp::MatchTerm, String> {
    use anchorreg_geometry::icp::MatchTerm;
    match s.trim() {
        "epipolar" => Ok(MatchTerm::Epipolar),
        "reprojection" => Ok(MatchTerm::Reprojection),
        other => Err(format!("{other:?} is not reprojection or epipolar")),
    }
}

/// The registrar, the model's name for the report, and the seconds loading took.
fn load_model(args: &RegisterArgs) -> Result<(Registrar, String, f64)> {
    let device = crate::device::resolve(args.device)?;
    let clock = Instant::now();
    let config = RegistrarConfig {
        image_size: args.size,
        max_depth: args.max_depth,
        refine: args.refine.then(|| anchorreg::refine::DenseRefinement {
            max_depth: args.max_depth,
            match_weight: args.refine_match_weight,
            match_term: args.refine_match_term,
            ..Default::default()
        }),
        coarse_candidate_blocks: args.coarse_blocks.map(|k| k as usize),
        ..RegistrarConfig::default()
    };
    let (registrar, name) = match &args.checkpoint {
        Some(path) => {
            if !path.is_file() {
                return Err(RgbdError::Io {
                    path: path.clone(),
                    source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
                })
                .context("cannot load the checkpoint");
            }
            let registrar = Registrar::from_checkpoint_on(path, config, device)
                .with_context(|| format!("cannot load the checkpoint {}", path.display()))?;
            (registrar, path.display().to_string())
        }
        None => (
            default_model::registrar_on(config, device)
                .context("cannot load the embedded default model")?,
            "default".to_string(),
        ),
    };
    Ok((registrar, name, clock.elapsed().as_secs_f64()))
}

/// The two frames of a pair (from files or a dataset), their report entries, and the
/// seconds reading took.
fn read_pair(args: &RegisterArgs) -> Result<(FramePair, FrameJson, FrameJson, f64)> {
    let clock = Instant::now();
    if args.dataset.is_some() {
        let sequence = open_dataset(args)?;
        let Some(frames) = &args.frames else {
            bail!("--dataset needs --frames I J (a pair) or --sequence");
        };
        let (i, j) = (frames[0], frames[1]);
        let source = load_sequence_frame(&sequence, i).context("cannot read the source frame")?;
        let target = load_sequence_frame(&sequence, j).context("cannot read the target frame")?;
        for (k, frame, role) in [(i, &source, "source"), (j, &target, "target")] {
            let entry = &sequence.entries()[k];
            check_frame(frame, &entry.color_path, &entry.depth_path, args.max_depth)
                .with_context(|| format!("the {role} frame cannot be registered"))?;
        }
        let (sj, tj) = (frame_json(&source, Some(i)), frame_json(&target, Some(j)));
        let pair = FramePair { source, target };
        return Ok((pair, sj, tj, clock.elapsed().as_secs_f64()));
    }
    if args.frames.is_some() {
        bail!("--frames needs --dataset");
    }
    let named = |value: &Option<PathBuf>, flag: &str| {
        value
            .clone()
            .with_context(|| format!("{flag} is missing (or give --dataset DIR)"))
    };
    let source_files = FrameFiles::new(
        named(&args.source_color, "--source-color")?,
        named(&args.source_depth, "--source-depth")?,
    );
    let target_files = FrameFiles::new(
        named(&args.target_color, "--target-color")?,
        named(&args.target_depth, "--target-depth")?,
    );
    let intrinsics_path = named(&args.intrinsics, "--intrinsics")?;
    let intrinsics = read_intrinsics(&intrinsics_path).context("cannot read the intrinsics")?;
    let scale = args.depth_scale.unwrap_or(DEFAULT_DEPTH_UNITS_PER_METRE);
    let source = load_frame(&source_files, &intrinsics, scale).with_context(|| {
        format!(
            "cannot read the source frame ({})",
            source_files.color.display()
        )
    })?;
    let target = load_frame(&target_files, &intrinsics, scale).with_context(|| {
        format!(
            "cannot read the target frame ({})",
            target_files.color.display()
        )
    })?;
    for (frame, files, role) in [
        (&source, &source_files, "source"),
        (&target, &target_files, "target"),
    ] {
        check_frame(frame, &files.color, &files.depth, args.max_depth)
            .with_context(|| format!("the {role} frame cannot be registered"))?;
    }
    let (sj, tj) = (frame_json(&source, None), frame_json(&target, None));
    let pair = FramePair { source, target };
    Ok((pair, sj, tj, clock.elapsed().as_secs_f64()))
}

/// Opens `--dataset` with its layout.
fn open_dataset(args: &RegisterArgs) -> Result<Sequence> {
    let Some(dir) = &args.dataset else {
        bail!("--dataset DIR is missing");
    };
    let options = OpenOptions {
        layout: Some(match args.layout {
            Layout::Threedmatch => DatasetLayout::Threedmatch,
            Layout::Scannet => DatasetLayout::Scannet,
            Layout::Tum => DatasetLayout::Tum,
        }),
        intrinsics: args.intrinsics.clone(),
        depth_units_per_metre: args.depth_scale,
        ..OpenOptions::default()
    };
    open_sequence_with(dir, &options).with_context(|| {
        format!(
            "cannot open the dataset {} as {:?}",
            dir.display(),
            args.layout
        )
    })
}

/// The JSON summary of a registered sequence.
#[derive(Serialize)]
struct SequenceReport {
    schema_version: u32,
    convention: &'static str,
    trajectory: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    ground_truth_trajectory: Option<String>,
    origin: String,
    frames: Vec<usize>,
    edges: Vec<EdgeJson>,
    model: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    ground_truth: Option<SequenceErrors>,
    times_s: SequenceTimes,
}

#[derive(Serialize)]
struct EdgeJson {
    #[serde(flatten)]
    edge: SequenceEdge,
    /// Sequence positions of the two frames.
    source_index: usize,
    target_index: usize,
}

/// Errors of consecutive relative poses `inv(T_wc_{k+1}) T_wc_k` of the synchronized
/// trajectory against the dataset's.
#[derive(Serialize)]
struct SequenceErrors {
    rotation_error_deg: Vec<f64>,
    translation_error_m: Vec<f64>,
    median_rotation_error_deg: f64,
    median_translation_error_m: f64,
    max_rotation_error_deg: f64,
    max_translation_error_m: f64,
}

#[derive(Serialize)]
struct SequenceTimes {
    model: f64,
    registration: f64,
    total: f64,
}

fn consecutive_errors(estimate: &[Se3], truth: &[Option<Se3>]) -> Option<SequenceErrors> {
    let mut rotation = Vec::new();
    let mut translation = Vec::new();
    for k in 0..estimate.len().saturating_sub(1) {
        let (Some(a), Some(b)) = (truth[k], truth[k + 1]) else {
            return None;
        };
        let gt = Se3::relative(&a, &b);
        let est = Se3::relative(&estimate[k], &estimate[k + 1]);
        let e = GroundTruthJson::new(&est, &gt).ok()?;
        rotation.push(e.rotation_error_deg);
        translation.push(e.translation_error_m);
    }
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    Some(SequenceErrors {
        median_rotation_error_deg: median(&rotation),
        median_translation_error_m: median(&translation),
        max_rotation_error_deg: max(&rotation),
        max_translation_error_m: max(&translation),
        rotation_error_deg: rotation,
        translation_error_m: translation,
    })
}

fn run_sequence(args: &RegisterArgs, clock: Instant) -> Result<()> {
    if args.frames.is_some() {
        bail!("--sequence and --frames exclude each other");
    }
    if args.ply.is_some() || args.matches.is_some() {
        bail!("--ply and --matches are for a pair (--frames I J or frame files)");
    }
    let Some(trajectory) = &args.trajectory else {
        bail!("--sequence needs --trajectory OUT.txt");
    };
    if args.stride == 0 {
        bail!("--stride must be at least 1");
    }
    let ground_truth_path = args
        .ground_truth_trajectory
        .clone()
        .unwrap_or_else(|| beside(trajectory, "-gt"));
    // Every output is checked before any work, so that none is left half-written.
    check_output_file("--trajectory", trajectory)?;
    if let Some(path) = &args.trajectory_log {
        check_output_file("--trajectory-log", path)?;
    }
    check_output_file("--ground-truth-trajectory", &ground_truth_path)?;
    if let Some(path) = &args.out {
        check_output_file("--out", path)?;
    }
    let sequence = open_dataset(args)?;
    check_sequence_size(&sequence)?;
    check_sequence_camera(&sequence).context("the dataset's intrinsics")?;
    let end = args.end.unwrap_or(sequence.len());
    if end > sequence.len() {
        return Err(RgbdError::FrameOutOfRange {
            index: end - 1,
            len: sequence.len(),
            dataset: sequence.root().to_path_buf(),
        })
        .context("--end is past the sequence");
    }
    let positions: Vec<usize> = (args.start..end).step_by(args.stride).collect();
    if positions.len() < 2 {
        bail!(
            "--start {} --end {end} --stride {} leave {} frame(s) of {} in {}; a sequence needs two",
            args.start,
            args.stride,
            positions.len(),
            sequence.len(),
            sequence.root().display()
        );
    }
    let truth: Vec<Option<Se3>> = positions
        .iter()
        .map(|&k| sequence.entries()[k].pose)
        .collect();
    let first_truth = match args.origin {
        Origin::Identity => None,
        Origin::GroundTruth => Some(truth[0].with_context(|| {
            format!(
                "--origin ground-truth: frame {} of {} has no pose",
                positions[0],
                sequence.root().display()
            )
        })?),
    };
    let (registrar, model, model_seconds) = load_model(args)?;
    let registration_clock = Instant::now();
    let bar = ProgressBar::new(pair_count(positions.len()) as u64);
    bar.set_style(ProgressStyle::with_template(
        "{bar:40} {pos}/{len} pairs {elapsed}<{eta} {msg}",
    )?);
    let result = register_frames(
        &registrar,
        positions.len(),
        |k| {
            let frame = load_sequence_frame(&sequence, positions[k])?;
            let entry = &sequence.entries()[positions[k]];
            check_frame(&frame, &entry.color_path, &entry.depth_path, args.max_depth)?;
            Ok(frame)
        },
        |edge| {
            bar.set_message(format!(
                "{}->{} confidence {:.2}",
                positions[edge.i], positions[edge.j], edge.confidence
            ));
            bar.inc(1);
        },
    );
    bar.finish_and_clear();
    let result = result.context("sequence registration failed")?;
    let registration_seconds = registration_clock.elapsed().as_secs_f64();
    let poses = match &first_truth {
        Some(first) => rebase(&result.poses, first),
        None => result.poses.clone(),
    };
    let mut tum_poses = result.tum_poses();
    for (p, pose) in tum_poses.iter_mut().zip(&poses) {
        p.pose = *pose;
    }
    let origin = match args.origin {
        Origin::Identity => "first frame at the identity",
        Origin::GroundTruth => "first frame at its ground-truth pose",
    };
    let header = format!(
        "anchorreg register --sequence on {} (frames {}..{end} every {}), {origin}",
        sequence.root().display(),
        args.start,
        args.stride
    );
    write_tum_trajectory(trajectory, &tum_poses, &[&header])
        .with_context(|| format!("cannot write the trajectory to {}", trajectory.display()))?;
    eprintln!("wrote {} ({} poses)", trajectory.display(), tum_poses.len());
    if let Some(path) = &args.trajectory_log {
        write_log(path, &log_from_trajectory(&poses))
            .with_context(|| format!("cannot write the trajectory to {}", path.display()))?;
        eprintln!("wrote {} ({} poses, .log)", path.display(), poses.len());
    }
    let ground_truth_written = match truth.iter().copied().collect::<Option<Vec<Se3>>>() {
        Some(truth_poses) => {
            let gt: Vec<TumPose> = tum_poses
                .iter()
                .zip(truth_poses)
                .map(|(p, pose)| TumPose {
                    timestamp: p.timestamp,
                    pose,
                })
                .collect();
            let header = format!(
                "ground truth of {} for the frames of {}",
                sequence.root().display(),
                trajectory.display()
            );
            write_tum_trajectory(&ground_truth_path, &gt, &[&header]).with_context(|| {
                format!(
                    "cannot write the ground-truth trajectory to {}",
                    ground_truth_path.display()
                )
            })?;
            eprintln!(
                "wrote {} (the dataset's poses of the same frames)",
                ground_truth_path.display()
            );
            Some(ground_truth_path.display().to_string())
        }
        None => None,
    };
    let report = SequenceReport {
        schema_version: REPORT_SCHEMA_VERSION,
        convention: CONVENTION,
        trajectory: trajectory.display().to_string(),
        ground_truth_trajectory: ground_truth_written,
        origin: origin.to_string(),
        frames: positions.clone(),
        edges: result
            .edges
            .iter()
            .map(|e| EdgeJson {
                edge: e.clone(),
                source_index: positions[e.i],
                target_index: positions[e.j],
            })
            .collect(),
        model,
        ground_truth: consecutive_errors(&poses, &truth),
        times_s: SequenceTimes {
            model: model_seconds,
            registration: registration_seconds,
            total: clock.elapsed().as_secs_f64(),
        },
    };
    emit(args.out.as_deref(), &report)
}

/// `dir/NAME.ext` -> `dir/NAME{suffix}.ext`.
fn beside(path: &Path, suffix: &str) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let name = match path.extension() {
        Some(ext) => format!("{stem}{suffix}.{}", ext.to_string_lossy()),
        None => format!("{stem}{suffix}"),
    };
    path.with_file_name(name)
}
