//! One forward pass of the paper's method over a clip, as the training step and the
//! validation run it: anchor learning (outer iteration) and pixel matching with pose
//! refinement (inner iteration), producing the losses and the estimated poses. The stages
//! it shares with test time live in [`anchorreg::pipeline`].

use std::time::Instant;

use anchorreg_geometry::Se3;
use anchorreg_geometry::sync::{PairwisePose, SyncOptions, synchronize};
use anchorreg_network::FeatureNetwork;
use tch::{Kind, Tensor};

use crate::TrainerError;
use crate::config::TrainConfig;
use crate::losses::{CycleEstimate, cycle_consistency_loss, sequence_weight};
use anchorreg::bridge::Tape;
use anchorreg::kernels::SyncStepOp;
use anchorreg::pipeline::anchors::{
    AnchorSelection, Anchors, coarse_matching, extract_anchors, inner as inner_block,
    poses_from_anchors, refine_anchors, refine_anchors_and_poses_of_clip,
};
use anchorreg::pipeline::clip::PreparedClip;
use anchorreg::pipeline::inner::{
    PixelSettings, WindowDescriptors, match_pair, to_se3, update_pose, window_pixel_union,
};

/// Seconds spent in each stage of a forward pass.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct StageTimes {
    /// Backbone and descriptor heads.
    pub features: f64,
    /// Coarse Sinkhorn between every pair.
    pub coarse_matching: f64,
    /// Multi-matching, initial poses and anchor refinement.
    pub multi_matching: f64,
    /// Attention, windows, costs and pixel Sinkhorn.
    pub fine_matching: f64,
    /// Kabsch, GRU, retraction and synchronization.
    pub pose_block: f64,
}

/// What a forward pass left out instead of failing, counted so that `steps.jsonl` shows it
/// (each is summed over the inner iterations where it can recur).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SkipCounts {
    /// Frame pairs without an initial pose from their anchors (fewer than 3 shared anchors,
    /// or a degenerate Kabsch).
    pub anchor_pairs: usize,
    /// 1 when the synchronization of the anchors' poses failed and every view started at
    /// the identity.
    pub anchor_sync: usize,
    /// Anchors whose refinement failed (they keep their depth points), over the outer
    /// iterations.
    pub anchors_unrefined: usize,
    /// Pair-iterations without a pixel-matching problem (no shared anchor).
    pub pairs_unmatched: usize,
    /// Shared anchors without a window (a pixel missing in one of the frames).
    pub windows: usize,
    /// Pair-iterations whose weighted Kabsch failed (no pose update, no loss term).
    pub pose_updates: usize,
    /// Inner iterations whose synchronization step failed (the pairs' own poses were used).
    pub sync_steps: usize,
    /// Pair-iterations whose new pose was not a rotation (the previous pose was kept).
    pub poses_kept: usize,
    /// Inner iterations whose host-side synchronization failed (the previous absolute
    /// poses were kept).
    pub absolute_sync: usize,
    /// 1 when a step past the warm-up found no anchor: no pixel matching ran and only the
    /// cycle loss, the one that makes anchors appear, trained.
    pub no_anchors: usize,
}

impl SkipCounts {
    /// Whether nothing was left out.
    pub fn is_empty(&self) -> bool {
        *self == Self::default()
    }
}

/// What a forward pass produced.
pub struct StepOutput {
    /// The total loss (with gradient).
    pub loss: Tensor,
    /// The cycle-consistency part (value).
    pub cycle_loss: f64,
    /// The weighted registration part (value; 0 during the anchor warm-up).
    pub registration_loss: f64,
    /// Number of anchors found.
    pub anchors: usize,
    /// The multi-matching's cycle error.
    pub anchor_cycle_error: f64,
    /// Final camera-to-world estimates, view 0 at the identity.
    pub poses_wc: Vec<Se3>,
    /// Final relative estimates `(i, j, T_ij)`, `T_ij` mapping camera `i` into camera `j`.
    pub relative: Vec<(usize, usize, Se3)>,
    /// Time per stage.
    pub times: StageTimes,
    /// What was left out along the way.
    pub skips: SkipCounts,
}

/// The paper's periodic re-optimization of the anchor locations by reprojection error,
/// with the poses of views `1..` when `with_poses`. Returns the anchors left unrefined.
fn refine_anchor_locations(
    anchors: &mut Anchors,
    clip: &PreparedClip,
    poses_wc: &mut [Se3],
    with_poses: bool,
) -> usize {
    if with_poses {
        refine_anchors_and_poses_of_clip(anchors, &clip.half, poses_wc).0
    } else {
        refine_anchors(anchors, &clip.half, poses_wc)
    }
}

/// The fine descriptors `Z` at the window pixels: the anchor-aware attention (with the
/// distance embedding measured against the anchors' current 3D points, when the network
/// uses it) and the fine head, gathered once for every window of the pass.
pub(crate) fn fine_window_descriptors(
    net: &FeatureNetwork,
    features: &Tensor,
    anchors: &Anchors,
    clip: &PreparedClip,
    window_pixels: &[Vec<i64>],
) -> Result<WindowDescriptors, TrainerError> {
    let views = clip.views();
    let fine = if net.attention().uses_distance_embedding() {
        // The distance embedding measures each pixel against its frame's anchors.
        let k = anchors.len() as i64;
        let mut points = vec![0f32; views * anchors.len() * 3];
        let mut valid = vec![false; views * anchors.len()];
        for a in 0..anchors.len() {
            for v in 0..views {
                if let Some(p) = anchors.points[a][v] {
                    points[(v * anchors.len() + a) * 3..(v * anchors.len() + a) * 3 + 3]
                        .copy_from_slice(&p.map(|c| c as f32));
                    valid[v * anchors.len() + a] = true;
                }
            }
        }
        let anchor_points = Tensor::from_slice(&points)
            .view([views as i64, k, 3])
            .to_device(net.device());
        let anchor_valid = Tensor::from_slice(&valid)
            .view([views as i64, k])
            .to_device(net.device());
        let geometry = anchorreg_network::AnchorGeometry {
            points: &clip.half_points,
            point_valid: Some(&clip.half_valid),
            anchors: &anchor_points,
            anchor_valid: Some(&anchor_valid),
        };
        refine(net, features, Some(&geometry), clip, window_pixels)?
    } else {
        refine(net, features, None, clip, window_pixels)?
    };
    Ok(WindowDescriptors::gather(
        &net.fine_descriptors(&fine)?,
        window_pixels,
    ))
}

fn relative_from_absolute(poses_wc: &[Se3]) -> Vec<(usize, usize, Se3)> {
    let mut out = Vec::new();
    for i in 0..poses_wc.len() {
        for j in (i + 1)..poses_wc.len() {
            out.push((i, j, Se3::relative(&poses_wc[i], &poses_wc[j])));
        }
    }
    out
}

/// Runs the paper's method on a prepared clip. `step` is the training step (the anchor
/// warm-up depends on it); `train` selects batch statistics in the backbone.
pub fn forward(
    net: &FeatureNetwork,
    config: &TrainConfig,
    clip: &PreparedClip,
    step: usize,
    train: bool,
    tape: &mut Tape,
) -> Result<StepOutput, TrainerError> {
    let mut times = StageTimes::default();
    let views = clip.views();
    let pipe = &config.pipeline;
    let scalars = net.scalars();
    let temperature = scalars.temperature();

    let clock = Instant::now();
    let backbone = net.extract(&clip.images, train)?;
    let descriptors = net.coarse_descriptors(&backbone.features)?;
    times.features += clock.elapsed().as_secs_f64();

    let clock = Instant::now();
    let coarse = coarse_matching(
        tape,
        &descriptors,
        &temperature,
        &scalars.coarse_dustbin(),
        pipe.coarse_sinkhorn_iterations,
    )?;
    let estimate = match pipe.cycle_probes {
        0 => CycleEstimate::Exact,
        probes => CycleEstimate::Stochastic {
            probes: probes as i64,
        },
    };
    let mut cycle = Tensor::zeros([], (Kind::Float, net.device()));
    for (_, _, plan) in &coarse.plans {
        let s = inner_block(plan);
        cycle += cycle_consistency_loss(&s, &s.transpose(0, 1), estimate).to_kind(Kind::Float);
    }
    let cycle = cycle / coarse.plans.len().max(1) as f64;
    times.coarse_matching += clock.elapsed().as_secs_f64();

    let clock = Instant::now();
    let selection = AnchorSelection {
        universe: pipe.universe_size,
        max_anchors: pipe.max_anchors,
        min_views: pipe.anchors.min_views,
        upsampled: pipe.anchors.upsampled,
        seed: config.optim.seed ^ step as u64,
    };
    let mut anchors: Anchors = extract_anchors(&coarse, clip, &descriptors, &selection)?;
    let mut skips = SkipCounts::default();
    let initial = poses_from_anchors(&anchors, views);
    skips.anchor_pairs = initial.pairs_skipped;
    skips.anchor_sync = usize::from(!initial.synchronized);
    let mut poses_wc = initial.poses_wc;
    skips.anchors_unrefined +=
        refine_anchor_locations(&mut anchors, clip, &mut poses_wc, pipe.anchors.refine_poses);
    times.multi_matching += clock.elapsed().as_secs_f64();

    let cycle_value = cycle.double_value(&[]);
    let mut loss = &cycle * config.pipeline.cycle_weight;
    let warming_up = step < pipe.anchor_warmup_steps;
    let mut registration_value = 0.0;
    let mut relative = relative_from_absolute(&poses_wc);

    if !warming_up && !anchors.is_empty() {
        let clock = Instant::now();
        let window_pixels = window_pixel_union(&anchors, &clip.half, pipe.window);
        let mut fine_descriptors =
            fine_window_descriptors(net, &backbone.features, &anchors, clip, &window_pixels)?;
        times.fine_matching += clock.elapsed().as_secs_f64();
        let settings = PixelSettings {
            temperature: &temperature,
            dustbin: &scalars.fine_dustbin(),
            sigma_spatial: &scalars.sigma_spatial(),
            window: pipe.window,
            iterations: pipe.fine_sinkhorn_iterations,
            spatial_coherence: config.components.spatial_coherence,
            geometric_cost: config.components.geometric_cost,
            geometric_scale_px: pipe.geometric_scale_px,
        };
        let pairs: Vec<(usize, usize)> = (0..views)
            .flat_map(|i| ((i + 1)..views).map(move |j| (i, j)))
            .collect();
        let gru = net.pose_gru();
        let total_inner = pipe.inner_iterations * pipe.outer_iterations;
        let mut registration = Tensor::zeros([], (Kind::Float, net.device()));
        let mut registered = 0;
        let mut iteration = 0;
        for outer in 0..pipe.outer_iterations {
            if outer > 0 {
                let clock = Instant::now();
                skips.anchors_unrefined += refine_anchor_locations(
                    &mut anchors,
                    clip,
                    &mut poses_wc,
                    pipe.anchors.refine_poses,
                );
                // The distance embedding follows the re-optimized anchor locations.
                fine_descriptors = fine_window_descriptors(
                    net,
                    &backbone.features,
                    &anchors,
                    clip,
                    &window_pixels,
                )?;
                times.multi_matching += clock.elapsed().as_secs_f64();
            }
            let mut hidden: Vec<Tensor> = pairs.iter().map(|_| gru.initial_hidden(1)).collect();
            let mut current: Vec<Se3> = pairs
                .iter()
                .map(|&(i, j)| Se3::relative(&poses_wc[i], &poses_wc[j]))
                .collect();
            for _ in 0..pipe.inner_iterations {
                let clock = Instant::now();
                let mut matched = Vec::new();
                for (p, &(i, j)) in pairs.iter().enumerate() {
                    if let Some(m) = match_pair(
                        tape,
                        &fine_descriptors,
                        &anchors,
                        &clip.half,
                        i,
                        j,
                        &current[p],
                        &settings,
                    )? {
                        skips.windows += anchors.shared(i, j).len() - m.plans.len();
                        matched.push((p, m));
                    } else {
                        skips.pairs_unmatched += 1;
                    }
                }
                times.fine_matching += clock.elapsed().as_secs_f64();
                let clock = Instant::now();
                let mut estimates: Vec<(usize, Tensor, Tensor)> = Vec::new();
                for (p, m) in &matched {
                    if let Some((r, t)) = update_pose(
                        tape,
                        gru,
                        &mut hidden[*p],
                        m,
                        &current[*p],
                        config.components.pose_block,
                        pipe.pose_update,
                    )? {
                        estimates.push((*p, r, t));
                    } else {
                        skips.pose_updates += 1;
                    }
                }
                // One synchronization step over the views, each pair weighted by its mean
                // soft-correspondence mass.
                let mut synced: Option<(Tensor, Tensor)> = None;
                if config.components.pose_block && views >= 3 && estimates.len() >= 2 {
                    let edges: Vec<(usize, usize)> =
                        estimates.iter().map(|(p, ..)| pairs[*p]).collect();
                    let rs = Tensor::stack(
                        &estimates
                            .iter()
                            .map(|e| e.1.shallow_clone())
                            .collect::<Vec<_>>(),
                        0,
                    );
                    let ts = Tensor::stack(
                        &estimates
                            .iter()
                            .map(|e| e.2.shallow_clone())
                            .collect::<Vec<_>>(),
                        0,
                    );
                    let confidence: Vec<Tensor> = estimates
                        .iter()
                        .map(|(p, ..)| {
                            matched
                                .iter()
                                .find(|(q, _)| q == p)
                                .map(|(_, m)| m.confidence())
                                .unwrap_or_default()
                        })
                        .collect();
                    let cs = Tensor::stack(&confidence, 0);
                    let op = SyncStepOp::new(views, edges, poses_wc.clone());
                    match tape.apply(Box::new(op), &[&rs, &ts, &cs]) {
                        Ok(out) => {
                            synced = Some((out[0].shallow_clone(), out[1].shallow_clone()));
                        }
                        Err(_) => skips.sync_steps += 1,
                    }
                }
                let weight = sequence_weight(iteration, total_inner, pipe.loss_decay);
                let mut iteration_loss = Tensor::zeros([], (Kind::Float, net.device()));
                let mut counted = 0;
                for (p, r, t) in &estimates {
                    let (i, j) = pairs[*p];
                    let (r_ij, t_ij) = match &synced {
                        Some((rw, tw)) => {
                            let (ri, rj) = (rw.get(i as i64), rw.get(j as i64));
                            let rj_t = rj.transpose(0, 1);
                            (
                                rj_t.matmul(&ri),
                                rj_t.matmul(&(tw.get(i as i64) - tw.get(j as i64)).unsqueeze(1))
                                    .squeeze_dim(1),
                            )
                        }
                        None => (r.shallow_clone(), t.shallow_clone()),
                    };
                    let m = &matched
                        .iter()
                        .find(|(q, _)| q == p)
                        .expect("estimate of a matched pair")
                        .1;
                    iteration_loss += m.registration_loss(&r_ij, &t_ij);
                    counted += 1;
                    match to_se3(&r_ij, &t_ij) {
                        Ok(pose) => current[*p] = pose,
                        Err(_) => skips.poses_kept += 1,
                    }
                }
                if counted > 0 {
                    registration += iteration_loss * (weight / counted as f64);
                    registered += counted;
                }
                poses_wc = match &synced {
                    Some((rw, tw)) => (0..views)
                        .map(|v| to_se3(&rw.get(v as i64), &tw.get(v as i64)))
                        .collect::<Result<Vec<_>, _>>()?,
                    None => {
                        let edges: Vec<PairwisePose> = pairs
                            .iter()
                            .zip(&current)
                            .map(|(&(i, j), t_ij)| PairwisePose {
                                i,
                                j,
                                t_ij: *t_ij,
                                confidence: 1.0,
                            })
                            .collect();
                        match synchronize(views, &edges, &SyncOptions::default()) {
                            Ok(sync) => sync.poses,
                            Err(_) => {
                                skips.absolute_sync += 1;
                                poses_wc
                            }
                        }
                    }
                };
                iteration += 1;
                times.pose_block += clock.elapsed().as_secs_f64();
            }
            relative = pairs
                .iter()
                .zip(&current)
                .map(|(&(i, j), t)| (i, j, *t))
                .collect();
        }
        if registered == 0 {
            // Training on the cycle loss alone here would pass off a step without any pose
            // estimate as a registration step; the step is skipped instead.
            return Err(every_pair_failed(&skips));
        }
        registration_value = registration.double_value(&[]);
        loss += registration;
    } else if !warming_up {
        // Without anchors no pose was estimated, so none can be trained on; the cycle loss
        // still trains, since it is what makes anchors appear.
        skips.no_anchors = 1;
    }
    Ok(StepOutput {
        loss,
        cycle_loss: cycle_value,
        registration_loss: registration_value,
        anchors: anchors.len(),
        anchor_cycle_error: anchors.cycle_error,
        poses_wc,
        relative,
        times,
        skips,
    })
}

/// `Z` on the 1/2-resolution map. With the exact softmax only the pixels the windows read
/// attend (queries there, keys everywhere: [`FeatureNetwork::refine_map_at`]), so neither
/// the forward pass nor what autograd keeps holds a tokens x tokens matrix; linear
/// attention costs `O(L)` and runs over the full map.
fn refine(
    net: &FeatureNetwork,
    features: &Tensor,
    geometry: Option<&anchorreg_network::AnchorGeometry<'_>>,
    clip: &PreparedClip,
    window_pixels: &[Vec<i64>],
) -> Result<Tensor, TrainerError> {
    let grid = &clip.half[0];
    let tokens = grid.width * grid.height;
    if net.config().attention.mode.uses_softmax(tokens) {
        Ok(net.refine_map_at(features, geometry, window_pixels)?)
    } else {
        Ok(net.refine(features, geometry)?)
    }
}

/// The error of a step past the anchor warm-up in which no pair gave a registration term.
fn every_pair_failed(skips: &SkipCounts) -> TrainerError {
    TrainerError::EveryPairFailed {
        method: "ours".into(),
        reason: format!(
            "no frame pair gave a registration term (left out: {})",
            serde_json::to_string(skips).unwrap_or_default()
        ),
    }
}
