//! SyncMatch (El Banani et al. 2023) and two of the paper's module swaps on it.
//!
//! - **SyncMatch**: unit descriptors of `Z` (the fine head over the attention at 1/2
//!   resolution, queries at the matched pixels only, distance embedding off), nearest
//!   neighbours between every pair of views by cosine similarity with Lowe-ratio weights
//!   `w = 1 - d_1 / d_2`, the top-K per pair, weighted Procrustes on randomized subsets
//!   (the subset whose solution has the lowest weighted median residual over all matches
//!   wins, no inlier threshold; the better half of the matches under it gives the
//!   differentiable fit), transformation synchronization, and the weighted registration
//!   loss of the matches under the synchronized poses.
//! - **SyncMatch+PE**: the same matches; the paper's pose block (Kabsch, GRU update with
//!   the SE(3) retraction, one synchronization step) iterated, sequence-weighted loss.
//! - **SyncMatch+GC**: a first SyncMatch pass gives the poses; every candidate pair is
//!   re-scored by `cos - gamma / s^2` with the paper's geometric cost `gamma` and
//!   re-matched; Procrustes, synchronization and the loss run on the new matches.

use std::time::Instant;

use anchorreg_geometry::kabsch::kabsch;
use anchorreg_geometry::sampson::{SampsonOptions, geometric_cost_matrix};
use anchorreg_geometry::{Se3, Twist};
use anchorreg_network::{AnchorGeometry, FeatureNetwork, PoseObservation, gru::pose_input};
use nalgebra::{Point2, Point3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use super::ratio::{RatioMatches, ratio_top_k};
use super::{
    Edge, MAX_MATCH_POINTS, PROCRUSTES_SUBSET_SIZE, PROCRUSTES_SUBSETS, TOP_K, absolute_from_pairs,
    all_pairs, pair_from_absolute, relative_from_absolute, synchronize_edges,
};
use crate::TrainerError;
use crate::config::{Method, TrainConfig};
use crate::losses::sequence_weight;
use crate::pipeline::{SkipCounts, StageTimes, StepOutput};
use anchorreg::bridge::Tape;
use anchorreg::kernels::{KabschOp, RetractOp};
use anchorreg::pipeline::clip::{PointGrid, PreparedClip};
use anchorreg::pipeline::inner::{PairMatch, from_se3, to_se3};

/// Valid-depth pixels of `grid` on the coarsest regular stride that keeps at most `max`
/// of them.
pub fn sample_pixels(grid: &PointGrid, max: usize) -> Vec<usize> {
    let mut stride = 1;
    loop {
        let picked: Vec<usize> = (0..grid.height)
            .step_by(stride)
            .flat_map(|v| (0..grid.width).step_by(stride).map(move |u| (u, v)))
            .map(|(u, v)| v * grid.width + u)
            .filter(|&p| grid.valid[p])
            .collect();
        if picked.len() <= max.max(1) {
            return picked;
        }
        stride += 1;
    }
}

/// Unit descriptors of `Z` at the flat pixels `pixels[v]` of each view's 1/2-resolution
/// grid with the distance embedding off, `[P_v, D]` per view. Only the rows matched are
/// attended ([`FeatureNetwork::refine_at`]: queries at those pixels, keys everywhere), the
/// same values as the full map's rows at a fraction of the cost. A network built with the
/// embedding gets no valid anchor, which its attention turns into a zero embedding.
pub fn plain_descriptors_at(
    net: &FeatureNetwork,
    clip: &PreparedClip,
    features: &Tensor,
    pixels: &[Vec<usize>],
) -> Result<Vec<Tensor>, TrainerError> {
    let pixels: Vec<Vec<i64>> = pixels
        .iter()
        .map(|list| list.iter().map(|&p| p as i64).collect())
        .collect();
    let rows = if net.attention().uses_distance_embedding() {
        let views = clip.views() as i64;
        let anchors = Tensor::zeros([views, 1, 3], (Kind::Float, net.device()));
        let anchor_valid = Tensor::zeros([views, 1], (Kind::Bool, net.device()));
        let geometry = AnchorGeometry {
            points: &clip.half_points,
            point_valid: Some(&clip.half_valid),
            anchors: &anchors,
            anchor_valid: Some(&anchor_valid),
        };
        net.refine_at(features, Some(&geometry), &pixels)?
    } else {
        net.refine_at(features, None, &pixels)?
    };
    rows.iter()
        .map(|r| Ok(net.fine_row_descriptors(r)?))
        .collect()
}

/// The sampled pixels and their descriptors `[N, D]` of every view.
struct Views {
    pixels: Vec<Vec<usize>>,
    descriptors: Vec<Tensor>,
}

impl Views {
    /// The sampled pixels of every view ([`sample_pixels`]) and their descriptors.
    fn new(
        net: &FeatureNetwork,
        clip: &PreparedClip,
        features: &Tensor,
    ) -> Result<Self, TrainerError> {
        let mut pixels = Vec::new();
        for (v, grid) in clip.half.iter().enumerate() {
            let picked = sample_pixels(grid, MAX_MATCH_POINTS);
            if picked.len() < 3 {
                return Err(TrainerError::Data {
                    reason: format!(
                        "view {v} has {} pixels with valid depth, nearest-neighbour \
                         matching needs at least 3",
                        picked.len()
                    ),
                });
            }
            pixels.push(picked);
        }
        let descriptors = plain_descriptors_at(net, clip, features, &pixels)?;
        Ok(Self {
            pixels,
            descriptors,
        })
    }

    /// Cosine similarities `[N_i, N_j]` of the sampled pixels of views `i` and `j`.
    fn similarity(&self, i: usize, j: usize) -> Tensor {
        self.descriptors[i].matmul(&self.descriptors[j].transpose(0, 1))
    }
}

fn points_of(grid: &PointGrid, pixels: &[usize], picks: &[i64]) -> Tensor {
    let flat: Vec<f32> = picks
        .iter()
        .flat_map(|&k| grid.points[pixels[k as usize]].map(|c| c as f32))
        .collect();
    Tensor::from_slice(&flat).view([picks.len() as i64, 3])
}

/// The matches of pair `(i, j)` as a one-block [`PairMatch`] whose plan is the diagonal
/// of the ratio weights, so its soft correspondences, confidence and registration loss
/// are the weighted ones of the matches.
fn as_pair_match(
    clip: &PreparedClip,
    views: &Views,
    i: usize,
    j: usize,
    matches: &RatioMatches,
) -> Result<PairMatch, TrainerError> {
    let query = Vec::<i64>::try_from(&matches.query).map_err(TrainerError::torch("match rows"))?;
    let target =
        Vec::<i64>::try_from(&matches.target).map_err(TrainerError::torch("match columns"))?;
    let device = matches.weights.device();
    Ok(PairMatch {
        i,
        j,
        plans: vec![matches.weights.diag(0)],
        source: vec![points_of(&clip.half[i], &views.pixels[i], &query).to_device(device)],
        target: vec![points_of(&clip.half[j], &views.pixels[j], &target).to_device(device)],
    })
}

fn host_points(points: &Tensor) -> Result<Vec<Point3<f64>>, TrainerError> {
    let flat = Vec::<f64>::try_from(points.to_kind(Kind::Double).contiguous().view([-1]))
        .map_err(TrainerError::torch("points to host"))?;
    Ok(flat
        .chunks_exact(3)
        .map(|c| Point3::new(c[0], c[1], c[2]))
        .collect())
}

/// The weighted median of `values`: the smallest value whose cumulative weight (in
/// ascending order) reaches half the total.
fn weighted_median(values: &[f64], weights: &[f64]) -> f64 {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let half = 0.5 * weights.iter().sum::<f64>();
    let mut acc = 0.0;
    for &k in &order {
        acc += weights[k];
        if acc >= half {
            return values[k];
        }
    }
    order.last().map_or(f64::INFINITY, |&k| values[k])
}

/// Weighted Procrustes on randomized subsets, without an inlier threshold:
/// [`PROCRUSTES_SUBSETS`] random subsets of [`PROCRUSTES_SUBSET_SIZE`] matches are solved
/// on the host; the solution with the lowest weighted median of the squared residuals
/// over all matches wins (least median of squares: a weighted mean would prefer the
/// least-squares fit of the outliers); the matches at or below that median are solved
/// again as a bridged [`KabschOp`], so the gradient reaches their ratio weights. `None`
/// when no subset has a solution.
pub fn randomized_procrustes(
    tape: &mut Tape,
    pair: &PairMatch,
    rng: &mut ChaCha8Rng,
) -> Result<Option<(Tensor, Tensor)>, TrainerError> {
    let src_t = &pair.source[0];
    let dst_t = &pair.target[0];
    let weights_t = pair.plans[0].diagonal(0, 0, 1);
    let src = host_points(src_t)?;
    let dst = host_points(dst_t)?;
    let weights = Vec::<f64>::try_from(weights_t.detach().to_kind(Kind::Double))
        .map_err(TrainerError::torch("match weights to host"))?;
    let n = src.len();
    if n < 3 || weights.iter().all(|w| *w <= 0.0) {
        return Ok(None);
    }
    let size = PROCRUSTES_SUBSET_SIZE.clamp(3, n);
    let mut best: Option<(f64, Vec<f64>)> = None;
    for _ in 0..PROCRUSTES_SUBSETS {
        let subset = rand::seq::index::sample(rng, n, size).into_vec();
        let pick = |v: &[Point3<f64>]| subset.iter().map(|&k| v[k]).collect::<Vec<_>>();
        let w: Vec<f64> = subset.iter().map(|&k| weights[k]).collect();
        let Ok(solution) = kabsch(&pick(&src), &pick(&dst), &w) else {
            continue;
        };
        let residuals: Vec<f64> = src
            .iter()
            .zip(&dst)
            .map(|(x, y)| (y - solution.pose.transform_point(x)).norm_squared())
            .collect();
        let median = weighted_median(&residuals, &weights);
        if median.is_finite() && best.as_ref().is_none_or(|(m, _)| median < *m) {
            best = Some((median, residuals));
        }
    }
    let Some((median, residuals)) = best else {
        return Ok(None);
    };
    let kept: Vec<i64> = (0..n)
        .filter(|&k| residuals[k] <= median && weights[k] > 0.0)
        .map(|k| k as i64)
        .collect();
    if kept.len() < 3 {
        return Ok(None);
    }
    let index = Tensor::from_slice(&kept).to_device(src_t.device());
    let out = tape.apply(
        Box::new(KabschOp::default()),
        &[
            &src_t.index_select(0, &index),
            &dst_t.index_select(0, &index),
            &weights_t.index_select(0, &index),
        ],
    );
    match out {
        Ok(pose) => Ok(Some((pose[0].shallow_clone(), pose[1].shallow_clone()))),
        Err(_) => Ok(None),
    }
}

/// Ratio matches of every pair on the scores `score(i, j)`, with their randomized
/// Procrustes estimates.
fn match_and_estimate(
    tape: &mut Tape,
    clip: &PreparedClip,
    views: &Views,
    rng: &mut ChaCha8Rng,
    mut score: impl FnMut(usize, usize) -> Result<Tensor, TrainerError>,
) -> Result<Vec<(PairMatch, Tensor, Tensor)>, TrainerError> {
    let mut out = Vec::new();
    for (i, j) in all_pairs(clip.views()) {
        let matches = ratio_top_k(&score(i, j)?, TOP_K)?;
        let pair = as_pair_match(clip, views, i, j, &matches)?;
        if let Some((r, t)) = randomized_procrustes(tape, &pair, rng)? {
            out.push((pair, r, t));
        }
    }
    Ok(out)
}

/// A loss with the camera-to-world and relative poses it was evaluated at.
type Registered = (Tensor, Vec<Se3>, Vec<(usize, usize, Se3)>);

/// Synchronizes the pair estimates and returns the mean registration loss of the
/// matches under the synchronized poses (the pairwise ones without synchronization),
/// the camera-to-world poses and the relative poses.
fn synchronized_loss(
    tape: &mut Tape,
    views: usize,
    estimates: &[(PairMatch, Tensor, Tensor)],
) -> Result<Registered, TrainerError> {
    let edges = Edge::from_estimates(estimates);
    let synced = synchronize_edges(tape, views, &edges, None)?;
    let device = estimates
        .first()
        .map_or(tch::Device::Cpu, |(_, r, _)| r.device());
    let mut loss = Tensor::zeros([], (Kind::Float, device));
    let mut pairwise = Vec::new();
    for (m, r, t) in estimates {
        let (r_ij, t_ij) = match &synced {
            Some((rw, tw, _)) => pair_from_absolute(rw, tw, m.i, m.j),
            None => (r.shallow_clone(), t.shallow_clone()),
        };
        loss += m.registration_loss(&r_ij, &t_ij);
        pairwise.push((m.i, m.j, to_se3(&r_ij, &t_ij)?));
    }
    let loss = loss / estimates.len().max(1) as f64;
    let poses_wc = match synced {
        Some((_, _, host)) => host,
        None => absolute_from_pairs(views, &pairwise),
    };
    let relative = relative_from_absolute(&poses_wc);
    Ok((loss, poses_wc, relative))
}

/// The geometric cost `gamma / s^2` `[N_i, N_j]` of every sampled pixel pair of views
/// `(i, j)` under `t_ij` (maps camera `i` into camera `j`).
fn geometric_scores(
    clip: &PreparedClip,
    views: &Views,
    i: usize,
    j: usize,
    t_ij: &Se3,
    scale_px: f64,
) -> Result<Tensor, TrainerError> {
    let (gi, gj) = (&clip.half[i], &clip.half[j]);
    let pixel = |g: &PointGrid, p: usize| Point2::new((p % g.width) as f64, (p / g.width) as f64);
    let u_r: Vec<Point2<f64>> = views.pixels[i].iter().map(|&p| pixel(gi, p)).collect();
    let u_s: Vec<Point2<f64>> = views.pixels[j].iter().map(|&p| pixel(gj, p)).collect();
    let x_r: Vec<Point3<f64>> = views.pixels[i]
        .iter()
        .map(|&p| Point3::from(gi.points[p]))
        .collect();
    let cost = geometric_cost_matrix(
        t_ij,
        &gi.camera,
        &gj.camera,
        &u_r,
        &u_s,
        Some(&x_r),
        &SampsonOptions::default(),
    )
    .map_err(TrainerError::geometry("geometric cost"))?;
    let scale = scale_px * scale_px;
    // A non-finite cost (degenerate geometry) rules the candidate out.
    let gamma: Vec<f32> = cost
        .errors
        .iter()
        .map(|e| {
            if e.is_finite() {
                (e / scale) as f32
            } else {
                1e6
            }
        })
        .collect();
    Ok(Tensor::from_slice(&gamma)
        .view([u_r.len() as i64, u_s.len() as i64])
        .to_device(views.descriptors[i].device()))
}

/// SyncMatch, SyncMatch+PE or SyncMatch+GC (by `config.method`) on a prepared clip.
pub fn forward(
    net: &FeatureNetwork,
    config: &TrainConfig,
    clip: &PreparedClip,
    step: usize,
    train: bool,
    tape: &mut Tape,
) -> Result<StepOutput, TrainerError> {
    let method = config.method;
    if !matches!(
        method,
        Method::SyncMatch | Method::SyncMatchPe | Method::SyncMatchGc
    ) {
        return Err(TrainerError::Config {
            reason: format!(
                "method {} is not a SyncMatch nearest-neighbour mode",
                super::method_name(method)
            ),
        });
    }
    let mut times = StageTimes::default();
    let views = clip.views();
    let mut rng = ChaCha8Rng::seed_from_u64(config.optim.seed ^ step as u64);

    let clock = Instant::now();
    let backbone = net.extract(&clip.images, train)?;
    let sampled = Views::new(net, clip, &backbone.features)?;
    times.features += clock.elapsed().as_secs_f64();

    let clock = Instant::now();
    let mut estimates = match_and_estimate(tape, clip, &sampled, &mut rng, |i, j| {
        Ok(sampled.similarity(i, j))
    })?;
    times.fine_matching += clock.elapsed().as_secs_f64();
    if estimates.is_empty() {
        return Err(TrainerError::EveryPairFailed {
            method: super::method_name(method).to_string(),
            reason: "no frame pair has a Procrustes solution".into(),
        });
    }

    let (loss, poses_wc, relative) = match method {
        Method::SyncMatchPe => {
            let clock = Instant::now();
            let out = pose_block(net, config, tape, views, &estimates)?;
            times.pose_block += clock.elapsed().as_secs_f64();
            out
        }
        Method::SyncMatchGc => {
            let clock = Instant::now();
            let (_, first_wc, _) = synchronized_loss(tape, views, &estimates)?;
            times.pose_block += clock.elapsed().as_secs_f64();
            let clock = Instant::now();
            let scale = config.pipeline.geometric_scale_px;
            let rematched =
                match_and_estimate(tape, clip, &sampled, &mut rng, |i, j| {
                    let t_ij = Se3::relative(&first_wc[i], &first_wc[j]);
                    Ok(sampled.similarity(i, j)
                        - geometric_scores(clip, &sampled, i, j, &t_ij, scale)?)
                })?;
            times.fine_matching += clock.elapsed().as_secs_f64();
            if !rematched.is_empty() {
                estimates = rematched;
            }
            let clock = Instant::now();
            let out = synchronized_loss(tape, views, &estimates)?;
            times.pose_block += clock.elapsed().as_secs_f64();
            out
        }
        _ => {
            let clock = Instant::now();
            let out = synchronized_loss(tape, views, &estimates)?;
            times.pose_block += clock.elapsed().as_secs_f64();
            out
        }
    };
    let registration_loss = loss.double_value(&[]);
    Ok(StepOutput {
        loss,
        cycle_loss: 0.0,
        registration_loss,
        anchors: 0,
        anchor_cycle_error: 0.0,
        poses_wc,
        relative,
        times,
        skips: SkipCounts::default(),
    })
}

fn twist_tensor(xi: Twist) -> Tensor {
    Tensor::from_slice(&xi.iter().map(|v| *v as f32).collect::<Vec<_>>()).view([1, 6])
}

/// The paper's pose block on fixed matches: per iteration and pair, the GRU reads the
/// correspondences, the current pose and the Kabsch step and emits a twist that retracts
/// the Kabsch pose; one synchronization step follows; the registration losses of the
/// iterations are weighted by `decay^(T - 1 - t)`. The first poses are the host
/// synchronization of the Procrustes estimates.
fn pose_block(
    net: &FeatureNetwork,
    config: &TrainConfig,
    tape: &mut Tape,
    views: usize,
    estimates: &[(PairMatch, Tensor, Tensor)],
) -> Result<Registered, TrainerError> {
    let pipe = &config.pipeline;
    let gru = net.pose_gru();
    let mut kabsch_host = Vec::with_capacity(estimates.len());
    for (m, r, t) in estimates {
        kabsch_host.push((m.i, m.j, to_se3(r, t)?));
    }
    let mut poses_wc = absolute_from_pairs(views, &kabsch_host);
    let mut current: Vec<Se3> = estimates
        .iter()
        .map(|(m, ..)| Se3::relative(&poses_wc[m.i], &poses_wc[m.j]))
        .collect();
    let mut hidden: Vec<Tensor> = estimates.iter().map(|_| gru.initial_hidden(1)).collect();
    let mut total = Tensor::zeros([], (Kind::Float, net.device()));
    let iterations = pipe.inner_iterations.max(1);
    for iteration in 0..iterations {
        let mut moved = Vec::with_capacity(estimates.len());
        for (p, (m, r, t)) in estimates.iter().enumerate() {
            let (r_prev, t_prev) = from_se3(&current[p]);
            let (src, dst, w) = m.expected();
            let observation = PoseObservation {
                source: &src.unsqueeze(0),
                target: &dst.unsqueeze(0),
                weights: &w.unsqueeze(0),
                rotation: &r_prev.unsqueeze(0),
                translation: &t_prev.unsqueeze(0),
                current_twist: &twist_tensor(current[p].log()),
                kabsch_delta: &twist_tensor(current[p].local(&kabsch_host[p].2)),
            };
            let update = gru.step(&hidden[p], &pose_input(&observation)?)?;
            hidden[p] = update.hidden;
            let twist = update.twist.squeeze_dim(0);
            let out = tape.apply(Box::new(RetractOp::default()), &[r, t, &twist])?;
            moved.push((out[0].shallow_clone(), out[1].shallow_clone()));
        }
        let edges: Vec<Edge> = estimates
            .iter()
            .zip(&moved)
            .map(|((m, ..), (r, t))| Edge {
                i: m.i,
                j: m.j,
                rotation: r.shallow_clone(),
                translation: t.shallow_clone(),
                confidence: m.confidence(),
            })
            .collect();
        let synced = synchronize_edges(tape, views, &edges, Some(&poses_wc))?;
        let mut loss = Tensor::zeros([], (Kind::Float, net.device()));
        for (p, ((m, ..), (r, t))) in estimates.iter().zip(&moved).enumerate() {
            let (r_ij, t_ij) = match &synced {
                Some((rw, tw, _)) => pair_from_absolute(rw, tw, m.i, m.j),
                None => (r.shallow_clone(), t.shallow_clone()),
            };
            loss += m.registration_loss(&r_ij, &t_ij);
            if let Ok(pose) = to_se3(&r_ij, &t_ij) {
                current[p] = pose;
            }
        }
        let weight = sequence_weight(iteration, iterations, pipe.loss_decay);
        total += loss * (weight / estimates.len() as f64);
        poses_wc = match synced {
            Some((_, _, host)) => host,
            None => {
                let pairs: Vec<(usize, usize, Se3)> = estimates
                    .iter()
                    .zip(&current)
                    .map(|((m, ..), t)| (m.i, m.j, *t))
                    .collect();
                absolute_from_pairs(views, &pairs)
            }
        };
    }
    let relative = relative_from_absolute(&poses_wc);
    Ok((total, poses_wc, relative))
}

#[cfg(test)]
mod tests {
    use super::*;
    use anchorreg_geometry::So3;
    use nalgebra::Vector3;
    use rand::Rng;

    fn pair_of(src: &[Point3<f64>], dst: &[Point3<f64>]) -> PairMatch {
        let flat = |p: &[Point3<f64>]| {
            let v: Vec<f32> = p
                .iter()
                .flat_map(|x| [x.x as f32, x.y as f32, x.z as f32])
                .collect();
            Tensor::from_slice(&v).view([p.len() as i64, 3])
        };
        PairMatch {
            i: 0,
            j: 1,
            plans: vec![Tensor::ones([src.len() as i64], (Kind::Float, tch::Device::Cpu)).diag(0)],
            source: vec![flat(src)],
            target: vec![flat(dst)],
        }
    }

    fn pose_error(r: &Tensor, t: &Tensor, truth: &Se3) -> f64 {
        let est = to_se3(r, t).unwrap();
        est.local(truth).norm()
    }

    #[test]
    fn randomized_procrustes_beats_plain_kabsch_under_outliers() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let truth = Se3::new(
            So3::exp(&Vector3::new(0.1, -0.2, 0.05)),
            Vector3::new(0.3, -0.1, 0.2),
        );
        let src: Vec<Point3<f64>> = (0..60)
            .map(|_| {
                Point3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(1.0..3.0),
                )
            })
            .collect();
        let dst: Vec<Point3<f64>> = src
            .iter()
            .enumerate()
            .map(|(k, x)| {
                let y = truth.transform_point(x);
                if k % 5 == 0 {
                    y + Vector3::new(rng.random_range(-1.0..1.0), 1.5, -1.0)
                } else {
                    y
                }
            })
            .collect();
        let pair = pair_of(&src, &dst);
        let mut tape = Tape::new();
        let (r, t) = randomized_procrustes(&mut tape, &pair, &mut rng)
            .unwrap()
            .unwrap();
        let plain = kabsch(&src, &dst, &vec![1.0; src.len()]).unwrap().pose;
        let plain_error = plain.local(&truth).norm();
        let ours = pose_error(&r, &t, &truth);
        // The plain fit is pulled by the outliers; the inlier half fits the truth.
        assert!(plain_error > 0.1, "plain {plain_error}");
        assert!(ours < 1e-3, "{ours} vs plain {plain_error}");
    }

    #[test]
    fn randomized_procrustes_is_exact_without_outliers() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let truth = Se3::new(
            So3::exp(&Vector3::new(-0.3, 0.1, 0.2)),
            Vector3::new(-0.2, 0.4, 0.1),
        );
        let src: Vec<Point3<f64>> = (0..20)
            .map(|_| Point3::new(rng.random(), rng.random(), rng.random::<f64>() + 1.0))
            .collect();
        let dst: Vec<Point3<f64>> = src.iter().map(|x| truth.transform_point(x)).collect();
        let mut tape = Tape::new();
        let (r, t) = randomized_procrustes(&mut tape, &pair_of(&src, &dst), &mut rng)
            .unwrap()
            .unwrap();
        assert!(pose_error(&r, &t, &truth) < 1e-4);
    }

    #[test]
    fn sampled_pixels_are_valid_and_bounded() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (width, height) = (40, 30);
        let valid: Vec<bool> = (0..width * height).map(|_| rng.random_bool(0.7)).collect();
        let grid = PointGrid {
            width,
            height,
            camera: anchorreg_geometry::PinholeCamera::new(30.0, 30.0, 20.0, 15.0, 40, 30).unwrap(),
            points: vec![[0.0, 0.0, 1.0]; width * height],
            valid: valid.clone(),
        };
        for max in [1, 50, 300, 10_000] {
            let picked = sample_pixels(&grid, max);
            assert!(picked.len() <= max, "{} > {max}", picked.len());
            assert!(picked.iter().all(|&p| valid[p]));
        }
        let all = sample_pixels(&grid, 10_000);
        assert_eq!(all.len(), valid.iter().filter(|v| **v).count());
    }
}
