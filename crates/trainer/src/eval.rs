//! Evaluation by the UR&R / SyncMatch protocol: pairs of a sequence, registration of each,
//! the registration and correspondence tables, and per-pair records.
//!
//! A pair is registered by one of three [`Method`]s: the paper's test-time path (a
//! [`Registrar`]), the training-time path of any trained variant ([`Method::Training`]:
//! [`crate::baselines::forward`] in evaluation mode on the two-frame clip, which is how the
//! SyncMatch-style baselines and the ablations run at test time), or the identity pose.
//! [`load_model`] reads a trained network with the configuration it was trained with;
//! [`read_summaries`] reads summaries back (this module's `summary.json` or the classical
//! peers' one) so their rows merge into the tables.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anchorreg_geometry::Se3;
use anchorreg_geometry::metrics::{
    CorrespondenceSummary, PoseError, PoseSummary, aligned_chamfer_distance, correspondence_errors,
    pose_error, summarize, summarize_pose_errors,
};
use anchorreg_network::FeatureNetwork;
use anchorreg_rgbd::{Clip, RgbdFrame};
use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::TrainerError;
use crate::baselines::{forward, method_name};
use crate::config::TrainConfig;
use crate::train::checkpoint;
use anchorreg::bridge::Tape;
use anchorreg::pipeline::clip::PreparedClip;
use anchorreg::registrar::{Registrar, Registration};

/// Correspondences evaluated per pair (the most confident; all where fewer).
pub const CORRESPONDENCES_PER_PAIR: usize = 500;

/// What one method produced on one pair.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PairRecord {
    /// The sequence the pair belongs to, where a dataset holds several.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence: Option<String>,
    /// Source frame index in the sequence.
    pub i: usize,
    /// Target frame index.
    pub j: usize,
    /// Rotation error (degrees) and translation error (cm) of `T_ij`.
    pub error: PoseErrorJson,
    /// Symmetric chamfer distance (metres) between the source cloud moved by the estimate
    /// and the target cloud (both from depth, every 4th pixel).
    pub chamfer_m: Option<f64>,
    /// Correspondence errors of the most confident correspondences.
    pub correspondences: Option<CorrespondenceSummary>,
    /// The method's pose confidence.
    pub confidence: f64,
    /// Seconds for the pair.
    pub seconds: f64,
    /// Why the method produced no pose (it then counts as the identity), if it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failed: Option<String>,
    /// Whether the dense refinement replaced the pose (`None` where none was asked for).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refined: Option<bool>,
}

/// A pose error, serializable.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct PoseErrorJson {
    /// Degrees.
    pub rotation_deg: f64,
    /// Centimetres.
    pub translation_cm: f64,
}

/// The tables over all pairs of a run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalSummary {
    /// Method name.
    pub method: String,
    /// Pairs evaluated.
    pub pairs: usize,
    /// Rotation and translation tables.
    pub pose: PoseSummary,
    /// Mean chamfer distance (metres) over pairs where it was computed.
    pub chamfer_m: Option<f64>,
    /// Inlier percentages at 1/5/10 cm over all evaluated correspondences.
    pub inliers_3d_percent: Option<[f64; 3]>,
    /// Inlier percentages at 1/2/5 px.
    pub inliers_2d_percent: Option<[f64; 3]>,
    /// Mean seconds per pair.
    pub seconds_per_pair: f64,
    /// Pairs on which the method produced no pose (counted as the identity).
    #[serde(default)]
    pub failures: usize,
    /// Those pairs, `i-j` (with the sequence where there are several) and the reason.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub failed_pairs: Vec<String>,
    /// Pairs whose pose the dense refinement replaced (`None` where none was asked for).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refined_pairs: Option<usize>,
}

/// Points of a frame (every valid pixel, subsampled by `stride`) in its camera.
fn cloud(frame: &RgbdFrame, stride: usize) -> Vec<Point3<f64>> {
    let mut out = Vec::new();
    for v in (0..frame.height()).step_by(stride) {
        for u in (0..frame.width()).step_by(stride) {
            let z = f64::from(frame.depth_at(u, v));
            if z > 0.0 && z.is_finite() {
                out.push(frame.camera.backproject(u as f64, v as f64, z));
            }
        }
    }
    out
}

/// How a pair is registered: a network by one of its two paths, or a reference that needs
/// no model.
pub enum Method<'a> {
    /// The paper's test-time path of a registrar.
    Registrar(&'a Registrar),
    /// The training-time path of `config.method` with `config.components` (the
    /// SyncMatch-style baselines and every ablation variant):
    /// [`crate::baselines::forward`] in evaluation mode (`train = false`, no gradient,
    /// past the anchor warm-up, libtorch seeded with `config.optim.seed`) on the clip of
    /// the pair's two frames.
    Training {
        /// The trained network.
        net: &'a FeatureNetwork,
        /// The configuration it was trained with.
        config: &'a TrainConfig,
    },
    /// The identity pose (a reference row).
    Identity,
    /// Poses another program estimated, by pair of frame positions `(i, j)` (a peer's
    /// `pairs.json`), to score them here or to seed [`Method::Refined`].
    Given(&'a std::collections::HashMap<(usize, usize), Se3>),
    /// Another method's pose refined on both depth maps ([`anchorreg::refine`]; beyond
    /// the paper), kept where it raises the clouds' overlap.
    Refined {
        /// The method whose pose seeds the refinement.
        seed: &'a Method<'a>,
        /// The refinement's settings.
        settings: anchorreg::refine::DenseRefinement,
    },
}

/// What a method estimated for one pair, before scoring.
struct Estimate {
    pose: Se3,
    registration: Option<Registration>,
    failed: Option<String>,
    refined: Option<bool>,
}

/// Runs the training-time path of `config` on a clip in evaluation mode; the relative
/// estimates `(i, j, T_ij)` of every pair of its views.
pub fn forward_eval(
    net: &FeatureNetwork,
    config: &TrainConfig,
    clip: &Clip,
) -> Result<Vec<(usize, usize, Se3)>, TrainerError> {
    let prepared = PreparedClip::new(
        clip,
        config.data.image_size,
        config.data.max_depth,
        net.device(),
    )?;
    tch::manual_seed(config.optim.seed as i64);
    let out = tch::no_grad(|| {
        let mut tape = Tape::new();
        forward(
            net,
            config,
            &prepared,
            config.pipeline.anchor_warmup_steps,
            false,
            &mut tape,
        )
    })?;
    Ok(out.relative)
}

fn estimate(
    method: &Method<'_>,
    source: &RgbdFrame,
    target: &RgbdFrame,
    pair: (usize, usize),
) -> Result<Estimate, TrainerError> {
    let outcome = match method {
        Method::Identity => Ok((Se3::identity(), None)),
        Method::Given(poses) => {
            let pose = poses.get(&pair).ok_or_else(|| TrainerError::Data {
                reason: format!(
                    "the given poses have none for pair {pair:?} ({} and {})",
                    source.name, target.name
                ),
            })?;
            Ok((*pose, None))
        }
        Method::Refined { seed, settings } => {
            let mut seeded = estimate(seed, source, target, pair)?;
            seeded.refined = Some(false);
            if seeded.failed.is_none() {
                // The seed's learned correspondences join the depth terms (a peer's
                // poses come without matches: depth alone).
                let matches = seeded
                    .registration
                    .as_ref()
                    .map(|r| anchorreg::refine::pixel_matches(&r.correspondences))
                    .unwrap_or_default();
                let (pose, report) = anchorreg::refine::refine_pose(
                    source,
                    target,
                    &seeded.pose,
                    &matches,
                    settings,
                );
                seeded.pose = pose;
                seeded.refined = Some(report.applied);
            }
            return Ok(seeded);
        }
        Method::Registrar(registrar) => registrar
            .register(source, target)
            .map(|r| (r.t_ij, Some(r)))
            .map_err(TrainerError::from),
        Method::Training { net, config } => {
            let clip = Clip {
                frames: vec![source.clone(), target.clone()],
            };
            forward_eval(net, config, &clip).and_then(|relative| {
                relative
                    .into_iter()
                    .find(|(i, j, _)| (*i, *j) == (0, 1))
                    .map(|(_, _, t)| (t, None))
                    .ok_or_else(|| TrainerError::Kernel {
                        op: method_name(config.method).into(),
                        reason: "no estimate for the pair".into(),
                    })
            })
        }
    };
    match outcome {
        Ok((pose, registration)) => {
            // A registration without a pose is a failure of the method, not an estimate.
            let failed = registration
                .as_ref()
                .filter(|r| r.status.is_failed())
                .map(|r| format!("registration failed: {}", r.status.reason().unwrap_or("")));
            let refined = registration
                .as_ref()
                .and_then(|r| r.refinement.as_ref())
                .map(|report| report.applied);
            Ok(Estimate {
                pose,
                registration,
                failed,
                refined,
            })
        }
        Err(e) if e.is_method_failure() => Ok(Estimate {
            pose: Se3::identity(),
            registration: None,
            failed: Some(e.to_string()),
            refined: None,
        }),
        Err(e) => Err(e),
    }
}

/// Registers and scores one pair whose frames both have ground-truth poses. A method that
/// fails on the pair (a kernel rejecting it, a non-finite value) is recorded with the
/// identity pose and the reason in [`PairRecord::failed`]; bad input is an error.
pub fn evaluate_pair(
    method: &Method<'_>,
    source: &RgbdFrame,
    target: &RgbdFrame,
    i: usize,
    j: usize,
) -> Result<PairRecord, TrainerError> {
    let truth = ground_truth(source, target, i, j)?;
    let clock = Instant::now();
    let estimate = estimate(method, source, target, (i, j))?;
    let seconds = clock.elapsed().as_secs_f64();
    score(estimate, &truth, source, target, i, j, seconds)
}

/// `T_ij` from the frames' ground-truth camera-to-world poses.
fn ground_truth(
    source: &RgbdFrame,
    target: &RgbdFrame,
    i: usize,
    j: usize,
) -> Result<Se3, TrainerError> {
    source
        .ground_truth_to(target)
        .ok_or_else(|| TrainerError::Data {
            reason: format!(
                "pair ({i}, {j}) ({} and {}) lacks ground-truth poses",
                source.name, target.name
            ),
        })
}

/// Scores every pair of a clip from one forward pass of the training-time path (the
/// multi-view estimate, synchronized where the method synchronizes). `indices` are the
/// clip frames' positions in their sequence; seconds are the pass's time split evenly.
pub fn evaluate_clip(
    net: &FeatureNetwork,
    config: &TrainConfig,
    clip: &Clip,
    indices: &[usize],
) -> Result<Vec<PairRecord>, TrainerError> {
    if indices.len() != clip.frames.len() {
        return Err(TrainerError::Data {
            reason: format!(
                "{} frame indices for a clip of {} frames",
                indices.len(),
                clip.frames.len()
            ),
        });
    }
    let clock = Instant::now();
    let relative = match forward_eval(net, config, clip) {
        Ok(r) => Ok(r),
        Err(e) if e.is_method_failure() => Err(e.to_string()),
        Err(e) => return Err(e),
    };
    let pairs = crate::baselines::all_pairs(clip.frames.len());
    let seconds = clock.elapsed().as_secs_f64() / pairs.len().max(1) as f64;
    pairs
        .into_iter()
        .map(|(a, b)| {
            let (source, target) = (&clip.frames[a], &clip.frames[b]);
            let truth = ground_truth(source, target, indices[a], indices[b])?;
            let estimate = match &relative {
                Ok(r) => match r.iter().find(|(x, y, _)| (*x, *y) == (a, b)) {
                    Some((_, _, t)) => Estimate {
                        pose: *t,
                        registration: None,
                        failed: None,
                        refined: None,
                    },
                    None => Estimate {
                        pose: Se3::identity(),
                        registration: None,
                        failed: Some(format!("no estimate for views ({a}, {b})")),
                        refined: None,
                    },
                },
                Err(why) => Estimate {
                    pose: Se3::identity(),
                    registration: None,
                    failed: Some(why.clone()),
                    refined: None,
                },
            };
            score(
                estimate, &truth, source, target, indices[a], indices[b], seconds,
            )
        })
        .collect()
}

fn score(
    estimate: Estimate,
    truth: &Se3,
    source: &RgbdFrame,
    target: &RgbdFrame,
    i: usize,
    j: usize,
    seconds: f64,
) -> Result<PairRecord, TrainerError> {
    let Estimate {
        pose: estimate,
        registration,
        failed,
        refined,
    } = estimate;
    let error: PoseError =
        pose_error(&estimate, truth).map_err(TrainerError::geometry("metrics"))?;
    let chamfer_m = aligned_chamfer_distance(&cloud(source, 4), &cloud(target, 4), &estimate)
        .ok()
        .map(|c| c.symmetric);
    let correspondences = registration.as_ref().and_then(|r| {
        if r.correspondences.is_empty() {
            return None;
        }
        let src: Vec<Point3<f64>> = r
            .correspondences
            .iter()
            .map(|c| Point3::from(c.source_point))
            .collect();
        let dst: Vec<Point3<f64>> = r
            .correspondences
            .iter()
            .map(|c| Point3::from(c.target_point))
            .collect();
        let conf: Vec<f64> = r.correspondences.iter().map(|c| c.confidence).collect();
        correspondence_errors(
            &src,
            &dst,
            &conf,
            truth,
            &target.camera,
            CORRESPONDENCES_PER_PAIR,
        )
        .ok()
    });
    Ok(PairRecord {
        sequence: None,
        i,
        j,
        error: PoseErrorJson {
            rotation_deg: error.rotation_deg,
            translation_cm: error.translation_cm,
        },
        chamfer_m,
        correspondences,
        confidence: registration.as_ref().map_or(0.0, |r| r.confidence),
        seconds,
        failed,
        refined,
    })
}

fn weighted_inliers(
    records: &[PairRecord],
    pick: impl Fn(&CorrespondenceSummary) -> Option<Vec<f64>>,
) -> Option<[f64; 3]> {
    let mut sums = [0.0; 3];
    let mut count = 0.0;
    for r in records {
        let Some(c) = &r.correspondences else {
            continue;
        };
        let Some(percent) = pick(c) else { continue };
        let n = c.evaluated as f64;
        for (s, p) in sums.iter_mut().zip(percent) {
            *s += p * n;
        }
        count += n;
    }
    (count > 0.0).then(|| sums.map(|s| s / count))
}

/// The tables of a run.
pub fn summarize_records(
    method: &str,
    records: &[PairRecord],
) -> Result<EvalSummary, TrainerError> {
    let errors: Vec<PoseError> = records
        .iter()
        .map(|r| PoseError {
            rotation_deg: r.error.rotation_deg,
            translation_cm: r.error.translation_cm,
        })
        .collect();
    let pose = summarize_pose_errors(&errors).map_err(TrainerError::geometry("metrics"))?;
    let chamfers: Vec<f64> = records.iter().filter_map(|r| r.chamfer_m).collect();
    let chamfer_m = summarize(&chamfers, &[]).ok().map(|s| s.mean);
    let percent = |s: &anchorreg_geometry::metrics::ErrorSummary| {
        s.accuracy.iter().map(|a| a.percent).collect::<Vec<_>>()
    };
    Ok(EvalSummary {
        method: method.to_string(),
        pairs: records.len(),
        pose,
        chamfer_m,
        inliers_3d_percent: weighted_inliers(records, |c| Some(percent(&c.error_3d_cm))),
        inliers_2d_percent: weighted_inliers(records, |c| c.error_2d_px.as_ref().map(percent)),
        seconds_per_pair: records.iter().map(|r| r.seconds).sum::<f64>()
            / records.len().max(1) as f64,
        failures: records.iter().filter(|r| r.failed.is_some()).count(),
        refined_pairs: records
            .iter()
            .any(|r| r.refined.is_some())
            .then(|| records.iter().filter(|r| r.refined == Some(true)).count()),
        failed_pairs: records
            .iter()
            .filter_map(|r| {
                let why = r.failed.as_ref()?;
                Some(match &r.sequence {
                    Some(sequence) => format!("{sequence} {}-{}: {why}", r.i, r.j),
                    None => format!("{}-{}: {why}", r.i, r.j),
                })
            })
            .collect(),
    })
}

fn accuracy_cells(summary: &anchorreg_geometry::metrics::ErrorSummary) -> String {
    summary
        .accuracy
        .iter()
        .map(|a| format!("{:.1}", a.percent))
        .collect::<Vec<_>>()
        .join(" / ")
}

/// The registration and correspondence tables in Markdown, one row per summary.
pub fn markdown_tables(summaries: &[EvalSummary]) -> String {
    let mut out = String::new();
    out.push_str("| method | pairs | fail | R acc 5/10/45 deg | R mean | R med | t acc 5/10/25 cm | t mean | t med | chamfer (m) | s/pair |\n");
    out.push_str("|---|---|---|---|---|---|---|---|---|---|---|\n");
    for s in summaries {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {:.2} | {:.2} | {} | {:.2} | {:.2} | {} | {:.3} |\n",
            s.method,
            s.pairs,
            s.failures,
            accuracy_cells(&s.pose.rotation_deg),
            s.pose.rotation_deg.mean,
            s.pose.rotation_deg.median,
            accuracy_cells(&s.pose.translation_cm),
            s.pose.translation_cm.mean,
            s.pose.translation_cm.median,
            s.chamfer_m.map_or("-".into(), |c| format!("{c:.4}")),
            s.seconds_per_pair,
        ));
    }
    out.push_str(
        "\n| method | 3D inliers 1/5/10 cm (%) | 2D inliers 1/2/5 px (%) |\n|---|---|---|\n",
    );
    let cells = |v: Option<[f64; 3]>| {
        v.map_or("-".to_string(), |v| {
            format!("{:.1} / {:.1} / {:.1}", v[0], v[1], v[2])
        })
    };
    for s in summaries {
        out.push_str(&format!(
            "| {} | {} | {} |\n",
            s.method,
            cells(s.inliers_3d_percent),
            cells(s.inliers_2d_percent)
        ));
    }
    let failed: Vec<String> = summaries
        .iter()
        .flat_map(|s| {
            s.failed_pairs
                .iter()
                .map(move |p| format!("- {}: {p}\n", s.method))
        })
        .collect();
    if !failed.is_empty() {
        out.push_str("\nFailed pairs (counted as the identity pose):\n\n");
        out.extend(failed);
    }
    out
}

/// Reads summaries back from a JSON file: this module's `summary.json` (a list of
/// [`EvalSummary`]), one summary, or the classical peers' `summary.json` (an object whose
/// `methods` list holds summaries with extra keys, which are ignored). A directory means
/// its `summary.json`.
pub fn read_summaries(path: &Path) -> Result<Vec<EvalSummary>, TrainerError> {
    let file = if path.is_dir() {
        path.join("summary.json")
    } else {
        path.to_path_buf()
    };
    let text = std::fs::read_to_string(&file).map_err(|source| TrainerError::Io {
        path: file.clone(),
        source,
    })?;
    let bad = |e: serde_json::Error| TrainerError::Data {
        reason: format!("{} is not an evaluation summary: {e}", file.display()),
    };
    let value: serde_json::Value = serde_json::from_str(&text).map_err(bad)?;
    let list = match value {
        serde_json::Value::Object(mut o) if o.contains_key("methods") => o["methods"].take(),
        serde_json::Value::Object(o) => {
            serde_json::Value::Array(vec![serde_json::Value::Object(o)])
        }
        other => other,
    };
    let summaries: Vec<EvalSummary> = serde_json::from_value(list).map_err(bad)?;
    if summaries.is_empty() {
        return Err(TrainerError::Data {
            reason: format!("{} holds no summary", file.display()),
        });
    }
    Ok(summaries)
}

/// Appends the summaries read from `paths` (see [`read_summaries`]) to `summaries`,
/// skipping methods already present (the identity of a peers' file, say). Returns a note
/// per merged file, naming it and any pair-count mismatch (rows from other pairs are
/// merged but not comparable).
pub fn merge_summaries(
    summaries: &mut Vec<EvalSummary>,
    paths: &[PathBuf],
) -> Result<Vec<String>, TrainerError> {
    let mut notes = Vec::new();
    let reference = summaries.first().map(|s| s.pairs);
    for path in paths {
        let mut merged = Vec::new();
        for s in read_summaries(path)? {
            if summaries.iter().any(|t| t.method == s.method) {
                continue;
            }
            if let Some(n) = reference
                && n != s.pairs
            {
                notes.push(format!(
                    "warning: {} has {} pairs for {}, this evaluation {n}",
                    path.display(),
                    s.pairs,
                    s.method
                ));
            }
            merged.push(s.method.clone());
            summaries.push(s);
        }
        notes.push(format!(
            "merged from {}: {}",
            path.display(),
            merged.join(", ")
        ));
    }
    Ok(notes)
}

/// A trained network with the configuration it was trained with.
pub struct TrainedModel {
    /// The network, on the device it was loaded to.
    pub net: FeatureNetwork,
    /// The training configuration (method, components, input size, pipeline settings).
    pub config: TrainConfig,
    /// The weights file it was read from (`<embedded default model>` for `default`).
    pub weights: PathBuf,
}

/// Loads a trained network and its training configuration from `path`, one of:
/// `default` (the embedded default model); a run directory (`checkpoints/latest`); a
/// checkpoint directory (`network.safetensors`, `state.json`); a model directory or a
/// weights file with `train-config.toml` beside it (the layout of `models/default/`). The
/// network goes to `device`.
pub fn load_model(path: &Path, device: tch::Device) -> Result<TrainedModel, TrainerError> {
    if path.as_os_str() == "default" {
        return Ok(TrainedModel {
            net: anchorreg::default_model::network_on(device)?,
            config: crate::default_model::train_config()?,
            weights: PathBuf::from("<embedded default model>"),
        });
    }
    let (weights, config) = {
        let dir = if path.is_file() {
            path.parent().map(Path::to_path_buf).unwrap_or_default()
        } else if path.is_dir() {
            checkpoint::latest(path)?.unwrap_or_else(|| path.to_path_buf())
        } else {
            return Err(TrainerError::Data {
                reason: format!("model {} does not exist", path.display()),
            });
        };
        let weights = if path.is_file() {
            path.to_path_buf()
        } else {
            dir.join("network.safetensors")
        };
        let config = if dir.join("state.json").is_file() {
            checkpoint::read_state(&dir)?.config
        } else if dir.join("train-config.toml").is_file() {
            TrainConfig::from_toml_file(&dir.join("train-config.toml"))?
        } else {
            return Err(TrainerError::Data {
                reason: format!(
                    "{} has neither state.json nor train-config.toml: the training \
                     configuration of the model is unknown",
                    dir.display()
                ),
            });
        };
        (weights, config)
    };
    let net = FeatureNetwork::load(&weights, device)?;
    Ok(TrainedModel {
        net,
        config,
        weights,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(i: usize, r: f64, t: f64, failed: bool) -> PairRecord {
        PairRecord {
            sequence: Some("scene-0000".into()),
            i,
            j: i + 20,
            error: PoseErrorJson {
                rotation_deg: r,
                translation_cm: t,
            },
            chamfer_m: Some(0.01),
            correspondences: None,
            confidence: 0.5,
            seconds: 0.25,
            failed: failed.then(|| "kernel".into()),
            refined: None,
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("anchorreg-eval-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn summaries_and_records_read_back_what_was_written() {
        let records = vec![record(0, 1.0, 2.0, false), record(20, 30.0, 40.0, true)];
        let summary = summarize_records("ours", &records).unwrap();
        assert_eq!(summary.failures, 1);
        let json = serde_json::to_string(&vec![summary.clone()]).unwrap();
        let back: Vec<EvalSummary> = serde_json::from_str(&json).unwrap();
        assert_eq!(back[0].pose, summary.pose);
        assert_eq!(back[0].failures, 1);
        // The failed pair is listed with its reason, in the JSON and in the tables.
        assert_eq!(back[0].failed_pairs, ["scene-0000 20-40: kernel"]);
        assert!(markdown_tables(&back).contains("- ours: scene-0000 20-40: kernel"));
        let json = serde_json::to_string(&records).unwrap();
        let back: Vec<PairRecord> = serde_json::from_str(&json).unwrap();
        assert_eq!(back[1].failed.as_deref(), Some("kernel"));
        assert_eq!(back[0].sequence.as_deref(), Some("scene-0000"));
        approx::assert_relative_eq!(back[1].error.translation_cm, 40.0);
    }

    #[test]
    fn a_peers_summary_merges_without_its_duplicate_identity_row() {
        let dir = scratch("peers");
        let ours = summarize_records("ours", &[record(0, 1.0, 2.0, false)]).unwrap();
        let identity = summarize_records("identity", &[record(0, 3.0, 9.0, false)]).unwrap();
        let mut peer = serde_json::to_value(&identity).unwrap();
        let mut sift = serde_json::to_value(&ours).unwrap();
        sift["method"] = "sift_ransac".into();
        sift["seconds_per_pair_median"] = 0.1.into();
        sift["failures"] = 0.into();
        peer["method"] = "identity".into();
        let file = serde_json::json!({
            "schema": "anchorreg-peers/1", "size": 128, "methods": [peer, sift]
        });
        std::fs::write(dir.join("summary.json"), file.to_string()).unwrap();
        let mut table = vec![ours, identity];
        let notes = merge_summaries(&mut table, std::slice::from_ref(&dir)).unwrap();
        assert_eq!(
            table.iter().map(|s| s.method.as_str()).collect::<Vec<_>>(),
            ["ours", "identity", "sift_ransac"]
        );
        assert!(notes[0].contains("sift_ransac"), "{notes:?}");
        assert!(markdown_tables(&table).contains("| sift_ransac | 1 | 0 |"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn unreadable_summaries_name_the_file() {
        let dir = scratch("bad");
        let err = read_summaries(&dir).unwrap_err().to_string();
        assert!(err.contains("summary.json"), "{err}");
        std::fs::write(dir.join("summary.json"), "{\"methods\": [{\"pairs\": 3}]}").unwrap();
        let err = read_summaries(&dir).unwrap_err().to_string();
        assert!(err.contains("not an evaluation summary"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_missing_model_is_a_clear_error() {
        let err = load_model(Path::new("/nonexistent/anchorreg-model"), tch::Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("/nonexistent/anchorreg-model"), "{err}");
    }
}
