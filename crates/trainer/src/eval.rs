//! Evaluation by the UR&R / SyncMatch protocol: pairs of a sequence, registration of each,
//! the registration and correspondence tables, and per-pair records.

use std::time::Instant;

use anchorreg_geometry::Se3;
use anchorreg_geometry::metrics::{
    CorrespondenceSummary, PoseError, PoseSummary, aligned_chamfer_distance, correspondence_errors,
    pose_error, summarize, summarize_pose_errors,
};
use anchorreg_rgbd::RgbdFrame;
use nalgebra::Point3;
use serde::Serialize;

use crate::TrainerError;
use crate::register::{Registrar, Registration};

/// Correspondences evaluated per pair (the most confident; all where fewer).
pub const CORRESPONDENCES_PER_PAIR: usize = 500;

/// What one method produced on one pair.
#[derive(Debug, Clone, Serialize)]
pub struct PairRecord {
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
}

/// A pose error, serializable.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PoseErrorJson {
    /// Degrees.
    pub rotation_deg: f64,
    /// Centimetres.
    pub translation_cm: f64,
}

/// The tables over all pairs of a run.
#[derive(Debug, Clone, Serialize)]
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

/// How a pair is registered: the network, or a reference that needs no model.
pub enum Method<'a> {
    /// The test-time path of a registrar.
    Registrar(&'a Registrar),
    /// The identity pose (a reference row).
    Identity,
}

/// Registers and scores one pair whose frames both have ground-truth poses.
pub fn evaluate_pair(
    method: &Method<'_>,
    source: &RgbdFrame,
    target: &RgbdFrame,
    i: usize,
    j: usize,
) -> Result<PairRecord, TrainerError> {
    let (Some(pose_i), Some(pose_j)) = (source.pose, target.pose) else {
        return Err(TrainerError::Data {
            reason: format!("pair ({i}, {j}) lacks ground-truth poses"),
        });
    };
    let truth = Se3::relative(&pose_i, &pose_j);
    let clock = Instant::now();
    let (estimate, registration): (Se3, Option<Registration>) = match method {
        Method::Identity => (Se3::identity(), None),
        Method::Registrar(registrar) => {
            let r = registrar.register(source, target)?;
            (r.t_ij.to_se3()?, Some(r))
        }
    };
    let seconds = clock.elapsed().as_secs_f64();
    let error: PoseError = pose_error(&estimate, &truth).map_err(|e| TrainerError::Kernel {
        op: "metrics".into(),
        reason: e.to_string(),
    })?;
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
            &truth,
            &target.camera,
            CORRESPONDENCES_PER_PAIR,
        )
        .ok()
    });
    Ok(PairRecord {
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
    let pose = summarize_pose_errors(&errors).map_err(|e| TrainerError::Kernel {
        op: "metrics".into(),
        reason: e.to_string(),
    })?;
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
    out.push_str("| method | pairs | R acc 5/10/45 deg | R mean | R med | t acc 5/10/25 cm | t mean | t med | chamfer (m) | s/pair |\n");
    out.push_str("|---|---|---|---|---|---|---|---|---|---|\n");
    for s in summaries {
        out.push_str(&format!(
            "| {} | {} | {} | {:.2} | {:.2} | {} | {:.2} | {:.2} | {} | {:.3} |\n",
            s.method,
            s.pairs,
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
    out
}
