//! Ground-truth anchors and SyncMatch+DE+SC (paper, "Adding Spatial Coherence To Other
//! Methods"): instead of learning anchors, about 50 correspondences visible in every
//! frame are sampled with the ground-truth poses; they feed the distance embedding and
//! the spatial-coherence cost of the pixel matching, and only the inner iteration runs
//! (pixel matching in windows around the anchors, weighted Kabsch, synchronization).
//!
//! A frame-0 pixel `p` with depth gives the point `x_0`; for every other frame `k` it
//! moves to `x_k = T_0k x_0` (`T_0k = inv(T_wc_k) T_wc_0` maps camera 0 into camera
//! `k`), which must project inside frame `k` onto a pixel (nearest) whose measured,
//! back-projected point lies within [`GT_DEPTH_TOLERANCE`](super::GT_DEPTH_TOLERANCE)
//! of `x_k` in 3D (depth and the lateral offset of the rounding together). The anchor
//! stores, per frame, that pixel and its measured point.

use std::time::Instant;

use anchorreg_geometry::Se3;
use anchorreg_network::FeatureNetwork;
use nalgebra::{Point2, Point3};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use super::{Edge, GT_DEPTH_TOLERANCE, all_pairs, method_name, pair_from_absolute};
use super::{absolute_from_pairs, relative_from_absolute, synchronize_edges};
use crate::TrainerError;
use crate::config::{Method, TrainConfig};
use crate::losses::sequence_weight;
use crate::pipeline::{SkipCounts, StageTimes, StepOutput, fine_window_descriptors};
use anchorreg::bridge::Tape;
use anchorreg::pipeline::anchors::{Anchors, poses_from_anchors};
use anchorreg::pipeline::clip::PreparedClip;
use anchorreg::pipeline::inner::{
    PixelSettings, kabsch_pose, match_pair, to_se3, window_pixel_union,
};

/// Samples up to `count` anchors visible in every frame of `clip` from its ground-truth
/// poses (see the module docs), in a random order seeded by `seed`.
///
/// # Errors
/// [`TrainerError::GroundTruthRequired`] (naming SyncMatch+DE+SC) when the clip has no
/// ground-truth poses.
pub fn sample_gt_anchors(
    clip: &PreparedClip,
    count: usize,
    tolerance: f64,
    seed: u64,
) -> Result<Anchors, TrainerError> {
    let gt = clip
        .gt_poses
        .as_ref()
        .ok_or_else(|| TrainerError::GroundTruthRequired {
            method: method_name(Method::SyncMatchDeSc).into(),
        })?;
    let views = clip.views();
    let to_frame: Vec<Se3> = (0..views).map(|k| Se3::relative(&gt[0], &gt[k])).collect();
    let first = &clip.half[0];
    let mut candidates: Vec<usize> = (0..first.points.len())
        .filter(|&p| first.valid[p])
        .collect();
    candidates.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let mut pixels = Vec::new();
    let mut points = Vec::new();
    for p in candidates {
        if pixels.len() >= count {
            break;
        }
        let x0 = Point3::from(first.points[p]);
        let mut px = vec![Some(Point2::new(
            (p % first.width) as f64,
            (p / first.width) as f64,
        ))];
        let mut pt = vec![Some(first.points[p])];
        for (k, t_0k) in to_frame.iter().enumerate().skip(1) {
            let grid = &clip.half[k];
            let xk = t_0k.transform_point(&x0);
            let Some(uv) = grid.camera.project(&xk) else {
                break;
            };
            let (u, v) = (uv.x.round(), uv.y.round());
            if u < 0.0 || v < 0.0 || u >= grid.width as f64 || v >= grid.height as f64 {
                break;
            }
            let q = v as usize * grid.width + u as usize;
            if !grid.valid[q] || (Point3::from(grid.points[q]) - xk).norm() > tolerance {
                break;
            }
            px.push(Some(Point2::new(u, v)));
            pt.push(Some(grid.points[q]));
        }
        if px.len() == views {
            pixels.push(px);
            points.push(pt);
        }
    }
    Ok(Anchors {
        pixels,
        points,
        cycle_error: 0.0,
    })
}

/// SyncMatch+DE+SC on a prepared clip: ground-truth anchors (`pipeline.max_anchors` of
/// them, the paper's about 50), the distance embedding from them, then
/// `pipeline.inner_iterations` rounds of window matching with the spatial-coherence cost
/// (no geometric cost), weighted Kabsch and one synchronization step, with the
/// sequence-weighted registration loss. The first poses come from the anchors' depth
/// points alone.
///
/// # Errors
/// [`TrainerError::GroundTruthRequired`] without ground-truth poses;
/// [`TrainerError::Config`] for a network without the distance embedding;
/// [`TrainerError::Data`] when no anchor is visible in every frame.
pub fn forward(
    net: &FeatureNetwork,
    config: &TrainConfig,
    clip: &PreparedClip,
    step: usize,
    train: bool,
    tape: &mut Tape,
) -> Result<StepOutput, TrainerError> {
    let name = method_name(Method::SyncMatchDeSc);
    let pipe = &config.pipeline;
    let views = clip.views();
    let mut times = StageTimes::default();

    let clock = Instant::now();
    let anchors = sample_gt_anchors(
        clip,
        pipe.max_anchors,
        GT_DEPTH_TOLERANCE,
        config.optim.seed ^ step as u64,
    )?;
    if anchors.is_empty() {
        return Err(TrainerError::Data {
            reason: format!("{name}: no ground-truth anchor is visible in every frame"),
        });
    }
    if !net.attention().uses_distance_embedding() {
        return Err(TrainerError::Config {
            reason: format!("{name} needs a network with the distance embedding enabled"),
        });
    }
    times.multi_matching += clock.elapsed().as_secs_f64();

    let clock = Instant::now();
    let backbone = net.extract(&clip.images, train)?;
    // As in Ours: with the exact softmax only the pixels the windows read attend.
    let window_pixels = window_pixel_union(&anchors, &clip.half, pipe.window);
    let descriptors =
        fine_window_descriptors(net, &backbone.features, &anchors, clip, &window_pixels)?;
    times.features += clock.elapsed().as_secs_f64();

    let scalars = net.scalars();
    let (temperature, dustbin, sigma) = (
        scalars.temperature(),
        scalars.fine_dustbin(),
        scalars.sigma_spatial(),
    );
    let settings = PixelSettings {
        temperature: &temperature,
        dustbin: &dustbin,
        sigma_spatial: &sigma,
        window: pipe.window,
        iterations: pipe.fine_sinkhorn_iterations,
        spatial_coherence: true,
        geometric_cost: false,
        geometric_scale_px: pipe.geometric_scale_px,
    };
    let pairs = all_pairs(views);
    let initial = poses_from_anchors(&anchors, views);
    let skips = SkipCounts {
        anchor_pairs: initial.pairs_skipped,
        anchor_sync: usize::from(!initial.synchronized),
        ..SkipCounts::default()
    };
    let mut poses_wc = initial.poses_wc;
    let mut total = Tensor::zeros([], (Kind::Float, net.device()));
    let iterations = pipe.inner_iterations.max(1);
    for iteration in 0..iterations {
        let clock = Instant::now();
        let mut matched = Vec::new();
        for &(i, j) in &pairs {
            let t_ij = Se3::relative(&poses_wc[i], &poses_wc[j]);
            if let Some(m) = match_pair(
                tape,
                &descriptors,
                &anchors,
                &clip.half,
                i,
                j,
                &t_ij,
                &settings,
            )? {
                matched.push(m);
            }
        }
        times.fine_matching += clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let mut estimates = Vec::new();
        for m in matched {
            if let Ok((r, t)) = kabsch_pose(tape, &m) {
                estimates.push((m, r, t));
            }
        }
        if estimates.is_empty() {
            return Err(TrainerError::EveryPairFailed {
                method: name.to_string(),
                reason: "no frame pair has a Kabsch solution".into(),
            });
        }
        let edges = Edge::from_estimates(&estimates);
        let synced = synchronize_edges(tape, views, &edges, Some(&poses_wc))?;
        let mut loss = Tensor::zeros([], (Kind::Float, net.device()));
        let mut pairwise = Vec::new();
        for (m, r, t) in &estimates {
            let (r_ij, t_ij) = match &synced {
                Some((rw, tw, _)) => pair_from_absolute(rw, tw, m.i, m.j),
                None => (r.shallow_clone(), t.shallow_clone()),
            };
            loss += m.registration_loss(&r_ij, &t_ij);
            pairwise.push((m.i, m.j, to_se3(&r_ij, &t_ij)?));
        }
        let weight = sequence_weight(iteration, iterations, pipe.loss_decay);
        total += loss * (weight / estimates.len() as f64);
        poses_wc = match synced {
            Some((_, _, host)) => host,
            None => absolute_from_pairs(views, &pairwise),
        };
        times.pose_block += clock.elapsed().as_secs_f64();
    }
    let registration_loss = total.double_value(&[]);
    Ok(StepOutput {
        loss: total,
        cycle_loss: 0.0,
        registration_loss,
        anchors: anchors.len(),
        anchor_cycle_error: 0.0,
        relative: relative_from_absolute(&poses_wc),
        poses_wc,
        times,
        skips,
    })
}
