//! The SyncMatch-style baseline training modes of the paper's comparison (paper, "Adding
//! Spatial Coherence To Other Methods" and "Adding Modules to Other Methods"), behind the
//! same [`StepOutput`] as the paper's method so the training loop dispatches on
//! [`Method`]:
//!
//! - [`ratio`]: differentiable Lowe-ratio nearest-neighbour matches;
//! - [`syncmatch`]: SyncMatch, SyncMatch+PE and SyncMatch+GC;
//! - [`gt_anchors`]: ground-truth anchors and SyncMatch+DE+SC.

pub mod gt_anchors;
pub mod ratio;
pub mod syncmatch;

use anchorreg_geometry::Se3;
use anchorreg_geometry::sync::{PairwisePose, SyncOptions, synchronize};
use tch::Tensor;

use crate::TrainerError;
use crate::config::{Method, TrainConfig};
use crate::pipeline::{self, StepOutput};
use anchorreg::bridge::Tape;
use anchorreg::kernels::SyncStepOp;
use anchorreg::pipeline::clip::PreparedClip;
use anchorreg::pipeline::inner::{PairMatch, to_se3};
use anchorreg_network::FeatureNetwork;

/// Most pixels per view that enter the nearest-neighbour matching (a regular stride over
/// the 1/2-resolution grid keeps the `N x N` similarity matrices bounded).
pub const MAX_MATCH_POINTS: usize = 1024;
/// Matches kept per pair after the ratio test (the highest weights).
pub const TOP_K: usize = 256;
/// Random subsets tried by the randomized weighted Procrustes.
pub const PROCRUSTES_SUBSETS: usize = 32;
/// Matches per random subset of the randomized weighted Procrustes.
pub const PROCRUSTES_SUBSET_SIZE: usize = 8;
/// Metres by which a ground-truth anchor's moved point may miss the measured point it
/// lands on (3D distance).
pub const GT_DEPTH_TOLERANCE: f64 = 0.05;

/// The configuration's name of a method (as in the TOML file).
pub fn method_name(method: Method) -> &'static str {
    match method {
        Method::Ours => "ours",
        Method::SyncMatch => "sync-match",
        Method::SyncMatchPe => "sync-match-pe",
        Method::SyncMatchGc => "sync-match-gc",
        Method::SyncMatchDeSc => "sync-match-de-sc",
    }
}

/// One forward pass of the method `config.method` on a prepared clip: the paper's
/// method goes to [`pipeline::forward`], the baselines to their modules. `step` seeds
/// the random choices (and the paper's warm-up); `train` selects batch statistics.
///
/// # Errors
/// [`TrainerError::GroundTruthRequired`] for SyncMatch+DE+SC on a clip without
/// ground-truth poses; [`TrainerError::NonFinite`] for a NaN or infinite baseline loss;
/// the errors of the kernels and the network otherwise.
pub fn forward(
    net: &FeatureNetwork,
    config: &TrainConfig,
    clip: &PreparedClip,
    step: usize,
    train: bool,
    tape: &mut Tape,
) -> Result<StepOutput, TrainerError> {
    let out = match config.method {
        Method::Ours => return pipeline::forward(net, config, clip, step, train, tape),
        Method::SyncMatch | Method::SyncMatchPe | Method::SyncMatchGc => {
            syncmatch::forward(net, config, clip, step, train, tape)?
        }
        Method::SyncMatchDeSc => gt_anchors::forward(net, config, clip, step, train, tape)?,
    };
    if !out.registration_loss.is_finite() {
        return Err(TrainerError::NonFinite {
            what: format!("{} registration loss", method_name(config.method)),
        });
    }
    Ok(out)
}

/// Every pair `i < j` of `views` views.
pub(crate) fn all_pairs(views: usize) -> Vec<(usize, usize)> {
    (0..views)
        .flat_map(|i| ((i + 1)..views).map(move |j| (i, j)))
        .collect()
}

/// Relative poses `(i, j, T_ij)` of every pair from camera-to-world poses.
pub(crate) fn relative_from_absolute(poses_wc: &[Se3]) -> Vec<(usize, usize, Se3)> {
    all_pairs(poses_wc.len())
        .into_iter()
        .map(|(i, j)| (i, j, Se3::relative(&poses_wc[i], &poses_wc[j])))
        .collect()
}

/// A pairwise estimate entering synchronization: frames `(i, j)`, `T_ij` as
/// `(R [3,3], t [3])` mapping camera `i` into camera `j`, and the confidence `[]`.
pub(crate) struct Edge {
    pub i: usize,
    pub j: usize,
    pub rotation: Tensor,
    pub translation: Tensor,
    pub confidence: Tensor,
}

impl Edge {
    /// The edges of pairwise Kabsch estimates `(match, R_ij, t_ij)`, each weighted by the
    /// mean soft-correspondence mass of its match.
    pub(crate) fn from_estimates(estimates: &[(PairMatch, Tensor, Tensor)]) -> Vec<Edge> {
        estimates
            .iter()
            .map(|(m, r, t)| Edge {
                i: m.i,
                j: m.j,
                rotation: r.shallow_clone(),
                translation: t.shallow_clone(),
                confidence: m.confidence(),
            })
            .collect()
    }
}

/// Synchronized camera-to-world poses `(R_wc [V,3,3], t_wc [V,3])` with gradient and on
/// the host. The forward value is one [`SyncStepOp`] warm-started at `warm`, or, without
/// a warm start, at the host solution of the same edges (so that the step sits at its
/// fixed point and its VJP is the gradient of the synchronized poses). `None` when fewer
/// than 3 views or 2 edges make synchronization meaningless, or it fails.
pub(crate) fn synchronize_edges(
    tape: &mut Tape,
    views: usize,
    edges: &[Edge],
    warm: Option<&[Se3]>,
) -> Result<Option<(Tensor, Tensor, Vec<Se3>)>, TrainerError> {
    if views < 3 || edges.len() < 2 {
        return Ok(None);
    }
    let warm = match warm {
        Some(w) => w.to_vec(),
        None => {
            let mut host = Vec::with_capacity(edges.len());
            for e in edges {
                host.push(PairwisePose {
                    i: e.i,
                    j: e.j,
                    t_ij: to_se3(&e.rotation, &e.translation)?,
                    confidence: e.confidence.double_value(&[]).max(1e-6),
                });
            }
            match synchronize(views, &host, &SyncOptions::default()) {
                Ok(s) => s.poses,
                Err(_) => return Ok(None),
            }
        }
    };
    let rs = Tensor::stack(
        &edges
            .iter()
            .map(|e| e.rotation.shallow_clone())
            .collect::<Vec<_>>(),
        0,
    );
    let ts = Tensor::stack(
        &edges
            .iter()
            .map(|e| e.translation.shallow_clone())
            .collect::<Vec<_>>(),
        0,
    );
    let cs = Tensor::stack(
        &edges
            .iter()
            .map(|e| e.confidence.shallow_clone())
            .collect::<Vec<_>>(),
        0,
    );
    let op = SyncStepOp::new(views, edges.iter().map(|e| (e.i, e.j)).collect(), warm);
    let Ok(out) = tape.apply(Box::new(op), &[&rs, &ts, &cs]) else {
        return Ok(None);
    };
    let (rw, tw) = (out[0].shallow_clone(), out[1].shallow_clone());
    let host = (0..views)
        .map(|v| to_se3(&rw.get(v as i64), &tw.get(v as i64)))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Some((rw, tw, host)))
}

/// `T_ij = inv(T_wc_j) T_wc_i` as `(R [3,3], t [3])` tensors from synchronized
/// camera-to-world tensors; it maps camera `i` into camera `j`.
pub(crate) fn pair_from_absolute(rw: &Tensor, tw: &Tensor, i: usize, j: usize) -> (Tensor, Tensor) {
    let (ri, rj) = (rw.get(i as i64), rw.get(j as i64));
    let rj_t = rj.transpose(0, 1);
    (
        rj_t.matmul(&ri),
        rj_t.matmul(&(tw.get(i as i64) - tw.get(j as i64)).unsqueeze(1))
            .squeeze_dim(1),
    )
}

/// Camera-to-world poses from pairwise host estimates (host synchronization with unit
/// confidence), or chained from view 0 along `(0, k)` edges when it fails.
pub(crate) fn absolute_from_pairs(views: usize, pairs: &[(usize, usize, Se3)]) -> Vec<Se3> {
    let edges: Vec<PairwisePose> = pairs
        .iter()
        .map(|&(i, j, t_ij)| PairwisePose {
            i,
            j,
            t_ij,
            confidence: 1.0,
        })
        .collect();
    synchronize(views, &edges, &SyncOptions::default())
        .map(|s| s.poses)
        .unwrap_or_else(|_| {
            (0..views)
                .map(|k| {
                    pairs
                        .iter()
                        .find(|(i, j, _)| *i == 0 && *j == k)
                        // T_0k maps camera 0 into camera k: T_wc_k = inv(T_0k) with view 0
                        // at the identity.
                        .map(|(_, _, t)| t.inverse())
                        .unwrap_or_else(Se3::identity)
                })
                .collect()
        })
}
