//! The inner iteration (paper, Pixel Level Matching and Iterative Pose Refinement):
//! windows around the anchors, the cost `D = -P - eta - gamma`, Sinkhorn, weighted
//! Kabsch, the GRU update with the SE(3) retraction, and one synchronization step.
//!
//! [`match_pair`] and [`update_pose`] are the per-pair pieces of one inner iteration; the
//! training crate's forward pass and the optional test-time inner iterations of
//! [`crate::registrar::Registrar`] both call them.

use anchorreg_geometry::sampson::{SampsonOptions, geometric_cost_matrix};
use anchorreg_geometry::{Se3, So3};
use anchorreg_matching::coherence::CoherenceBlock;
use anchorreg_matching::sinkhorn::SinkhornOptions;
use anchorreg_network::{PoseGru, PoseObservation, gru::pose_input};
use nalgebra::{Matrix3, Point2, Point3, Vector3};
use tch::{Kind, Tensor};

use super::anchors::{Anchors, inner};
use super::clip::PointGrid;
use crate::RegisterError;
use crate::bridge::Tape;
use crate::kernels::{CoherenceOp, KabschOp, RetractOp, SinkhornOp};

/// Scores given to window pixels without depth, so that Sinkhorn sends their mass to the
/// dustbin.
const INVALID_SCORE: f64 = -1e3;

/// The matching problem of one frame pair in one inner iteration.
pub struct PairMatch {
    /// The frames.
    pub i: usize,
    /// The frames.
    pub j: usize,
    /// Per window block, the inner plan `M^px` `[w^2, w^2]` (with gradient).
    pub plans: Vec<Tensor>,
    /// Per block, the points of frame `i`'s window pixels `[w^2, 3]` (constant).
    pub source: Vec<Tensor>,
    /// Per block, the points of frame `j`'s window pixels `[w^2, 3]` (constant).
    pub target: Vec<Tensor>,
}

impl PairMatch {
    /// Soft correspondences for Kabsch: for each source pixel `r`, its matched mass
    /// `m_r = sum_s M_rs` and the expected target `sum_s M_rs x_s / m_r`. Weighted Kabsch
    /// on these has the same minimizer as on all `(r, s)` with weights `M_rs`.
    pub fn expected(&self) -> (Tensor, Tensor, Tensor) {
        let src = Tensor::cat(&self.source, 0);
        let mass: Vec<Tensor> = self
            .plans
            .iter()
            .map(|m| m.sum_dim_intlist(1, false, Kind::Float))
            .collect();
        let expected: Vec<Tensor> = self
            .plans
            .iter()
            .zip(&self.target)
            .zip(&mass)
            .map(|((m, t), w)| m.matmul(t) / w.clamp_min(1e-9).unsqueeze(1))
            .collect();
        (src, Tensor::cat(&expected, 0), Tensor::cat(&mass, 0))
    }

    /// The registration loss `sum_rs M_rs |x_s - T x_r|^2 / sum_rs M_rs` under `(R, t)`.
    pub fn registration_loss(&self, rotation: &Tensor, translation: &Tensor) -> Tensor {
        let mut total = Tensor::zeros([], (Kind::Float, rotation.device()));
        let mut mass = Tensor::zeros([], (Kind::Float, rotation.device()));
        for ((m, x), y) in self.plans.iter().zip(&self.source).zip(&self.target) {
            let moved = x.matmul(&rotation.transpose(0, 1)) + translation.unsqueeze(0);
            let residual = (moved.unsqueeze(1) - y.unsqueeze(0))
                .square()
                .sum_dim_intlist(2, false, Kind::Float);
            total += (m * residual).sum(Kind::Float);
            mass += m.sum(Kind::Float);
        }
        total / mass.clamp_min(1e-6)
    }

    /// Mean matched mass per source pixel: the pair's confidence for synchronization.
    pub fn confidence(&self) -> Tensor {
        let rows: i64 = self.plans.iter().map(|m| m.size()[0]).sum();
        let mass =
            self.plans
                .iter()
                .map(|m| m.sum(Kind::Float))
                .fold(None, |acc: Option<Tensor>, m| match acc {
                    Some(a) => Some(a + m),
                    None => Some(m),
                });
        mass.unwrap_or_else(|| Tensor::zeros([], (Kind::Float, tch::Device::Cpu)))
            / rows.max(1) as f64
    }
}

/// The learned scalars and switches the pixel-level matching reads.
pub struct PixelSettings<'a> {
    /// Softmax temperature of the feature similarity.
    pub temperature: &'a Tensor,
    /// Fine Sinkhorn dustbin score.
    pub dustbin: &'a Tensor,
    /// `sigma` of the spatial-coherence cost.
    pub sigma_spatial: &'a Tensor,
    /// Window side.
    pub window: usize,
    /// Sinkhorn iterations.
    pub iterations: usize,
    /// Use the spatial-coherence cost (SC).
    pub spatial_coherence: bool,
    /// Use the geometric cost (GC).
    pub geometric_cost: bool,
    /// The Sampson error is divided by this squared scale (px^2) before entering `D`.
    pub geometric_scale_px: f64,
}

/// Every pixel of each view that [`match_pair`] reads for some pair: the union of the
/// windows of side `window` around the view's anchors shared with another view, as flat
/// `y * width + x` indices of the view's grid, sorted. The attention's queries are only
/// needed here ([`anchorreg_network::FeatureNetwork::refine_map_at`]).
pub fn window_pixel_union(anchors: &Anchors, grids: &[PointGrid], window: usize) -> Vec<Vec<i64>> {
    let views = grids.len();
    (0..views)
        .map(|v| {
            let mut read = vec![false; grids[v].width * grids[v].height];
            for a in 0..anchors.len() {
                let shared_elsewhere = (0..views).any(|u| u != v && anchors.points[a][u].is_some());
                if let (Some(c), Some(_), true) =
                    (anchors.pixels[a][v], anchors.points[a][v], shared_elsewhere)
                {
                    for p in window_pixels(&grids[v], &c, window) {
                        read[p] = true;
                    }
                }
            }
            (0..read.len() as i64)
                .filter(|&p| read[p as usize])
                .collect()
        })
        .collect()
}

/// The fine descriptors of the pixels the windows read, gathered from the `[V, D, H, W]`
/// map once per forward pass. Each window then indexes this compact `[P_v, D]` block, so
/// autograd's backward of a window gather zero-fills a block of `P_v` rows, not the whole
/// map of every view (at 256 px a map gather's backward writes 25 MB, and a step gathers
/// some 800 windows).
pub struct WindowDescriptors {
    /// Per view, `[P_v, D]`: the descriptors of its gathered pixels.
    rows: Vec<Tensor>,
    /// Per view and grid pixel: its row in `rows`, or -1 where it was not gathered.
    slot: Vec<Vec<i64>>,
}

impl WindowDescriptors {
    /// Gathers the pixels `pixels[v]` (flat `y * W + x`, e.g. [`window_pixel_union`]) of
    /// each view of `descriptors` (`[V, D, H, W]`).
    pub fn gather(descriptors: &Tensor, pixels: &[Vec<i64>]) -> Self {
        let size = descriptors.size();
        let (views, dim, area) = (size[0], size[1], size[2] * size[3]);
        let flat = descriptors.view([views, dim, area]);
        let device = descriptors.device();
        let mut rows = Vec::with_capacity(pixels.len());
        let mut slot = Vec::with_capacity(pixels.len());
        for (v, list) in pixels.iter().enumerate() {
            let mut lookup = vec![-1i64; area as usize];
            for (k, &p) in list.iter().enumerate() {
                lookup[p as usize] = k as i64;
            }
            let index = Tensor::from_slice(list).to_device(device);
            rows.push(flat.get(v as i64).index_select(1, &index).transpose(0, 1));
            slot.push(lookup);
        }
        Self { rows, slot }
    }

    /// Every pixel of every view (the test-time inner iterations, which take no
    /// gradient).
    pub fn every_pixel(descriptors: &Tensor) -> Self {
        let size = descriptors.size();
        let all: Vec<i64> = (0..size[2] * size[3]).collect();
        Self::gather(descriptors, &vec![all; size[0] as usize])
    }

    /// `[n, D]` descriptors of `pixels` of `view`; a pixel that was not gathered is
    /// [`RegisterError::Shape`].
    fn window(&self, view: usize, pixels: &[usize]) -> Result<Tensor, RegisterError> {
        let slots: Vec<i64> = pixels
            .iter()
            .map(|&p| self.slot[view].get(p).copied().unwrap_or(-1))
            .collect();
        if slots.iter().any(|&s| s < 0) {
            return Err(RegisterError::Shape {
                what: format!("window pixels of view {view} outside the gathered descriptors"),
                expected: vec![pixels.len() as i64],
                got: vec![slots.iter().filter(|&&s| s >= 0).count() as i64],
            });
        }
        let rows = &self.rows[view];
        Ok(rows.index_select(0, &Tensor::from_slice(&slots).to_device(rows.device())))
    }
}

/// Pixels of the window of side `w` centred at `c` (rounded to the nearest pixel, ties
/// down, clamped inside the grid). Ties down: an anchor at the centre `2u + 0.5` of a
/// coarse cell's 2x2 fine block gets the block's top-left pixel `2u`, the fine position
/// test time gives a coarse match, so training and test time centre windows alike.
fn window_pixels(grid: &PointGrid, c: &Point2<f64>, w: usize) -> Vec<usize> {
    let half = (w / 2) as i64;
    let nearest_tie_down = |v: f64| (v - 0.5).ceil() as i64;
    let cu = nearest_tie_down(c.x).clamp(half, grid.width as i64 - 1 - half);
    let cv = nearest_tie_down(c.y).clamp(half, grid.height as i64 - 1 - half);
    let mut out = Vec::with_capacity(w * w);
    for dv in -half..=half {
        for du in -half..=half {
            out.push(((cv + dv) as usize) * grid.width + (cu + du) as usize);
        }
    }
    out
}

fn points_tensor(grid: &PointGrid, pixels: &[usize]) -> Tensor {
    let flat: Vec<f32> = pixels
        .iter()
        .flat_map(|&p| grid.points[p].map(|c| c as f32))
        .collect();
    Tensor::from_slice(&flat).view([pixels.len() as i64, 3])
}

fn pixel_points(grid: &PointGrid, pixels: &[usize]) -> Vec<Point2<f64>> {
    pixels
        .iter()
        .map(|&p| Point2::new((p % grid.width) as f64, (p / grid.width) as f64))
        .collect()
}

/// Builds and solves the pixel matching of pair `(i, j)` under the current `T_ij`:
/// one `w^2 x w^2` Sinkhorn problem per shared anchor.
#[allow(clippy::too_many_arguments)]
pub fn match_pair(
    tape: &mut Tape,
    descriptors: &WindowDescriptors,
    anchors: &Anchors,
    grids: &[PointGrid],
    i: usize,
    j: usize,
    t_ij: &Se3,
    settings: &PixelSettings<'_>,
) -> Result<Option<PairMatch>, RegisterError> {
    let shared = anchors.shared(i, j);
    if shared.is_empty() {
        return Ok(None);
    }
    let (gi, gj) = (&grids[i], &grids[j]);
    let w = settings.window;
    let anchors_i: Vec<[f64; 3]> = shared
        .iter()
        .filter_map(|&a| anchors.points[a][i])
        .collect();
    let anchors_j: Vec<[f64; 3]> = shared
        .iter()
        .filter_map(|&a| anchors.points[a][j])
        .collect();
    let mut blocks = Vec::new();
    let mut windows = Vec::new();
    for &a in &shared {
        let (Some(ci), Some(cj)) = (anchors.pixels[a][i], anchors.pixels[a][j]) else {
            continue;
        };
        let (wi, wj) = (window_pixels(gi, &ci, w), window_pixels(gj, &cj, w));
        blocks.push(CoherenceBlock {
            rows: wi.clone(),
            cols: wj.clone(),
        });
        windows.push((wi, wj));
    }
    let eta = if settings.spatial_coherence {
        let op = CoherenceOp::new(
            gi.points.clone(),
            gj.points.clone(),
            anchors_i,
            anchors_j,
            blocks,
        );
        Some(
            tape.apply(Box::new(op), &[settings.sigma_spatial])?
                .remove(0),
        )
    } else {
        None
    };
    let sinkhorn_options = SinkhornOptions::to_tolerance(1e-6, settings.iterations);
    let sampson = SampsonOptions::default();
    let mut result = PairMatch {
        i,
        j,
        plans: Vec::new(),
        source: Vec::new(),
        target: Vec::new(),
    };
    for (b, (wi, wj)) in windows.iter().enumerate() {
        let zi = descriptors.window(i, wi)?; // [w^2, D]
        let zj = descriptors.window(j, wj)?;
        let mut scores = zi.matmul(&zj.transpose(0, 1)) / settings.temperature;
        if let Some(eta) = &eta {
            scores -= eta.get(b as i64).to_kind(Kind::Float);
        }
        if settings.geometric_cost {
            let x_r: Vec<Point3<f64>> = wi.iter().map(|&p| Point3::from(gi.points[p])).collect();
            let cost = geometric_cost_matrix(
                t_ij,
                &gi.camera,
                &gj.camera,
                &pixel_points(gi, wi),
                &pixel_points(gj, wj),
                Some(&x_r),
                &sampson,
            )
            .map_err(RegisterError::geometry("geometric cost"))?;
            let scale = settings.geometric_scale_px * settings.geometric_scale_px;
            let gamma: Vec<f32> = cost.errors.iter().map(|e| (e / scale) as f32).collect();
            scores -= Tensor::from_slice(&gamma).view([wi.len() as i64, wj.len() as i64]);
        }
        let valid_i: Vec<bool> = wi.iter().map(|&p| gi.valid[p]).collect();
        let valid_j: Vec<bool> = wj.iter().map(|&p| gj.valid[p]).collect();
        let mask = Tensor::from_slice(&valid_i)
            .view([-1, 1])
            .logical_and(&Tensor::from_slice(&valid_j).view([1, -1]));
        let scores = scores.where_self(&mask, &Tensor::from(INVALID_SCORE as f32));
        let plan = tape
            .apply(
                Box::new(SinkhornOp::new(sinkhorn_options)),
                &[&scores, settings.dustbin],
            )?
            .remove(0);
        let valid_rows = Tensor::from_slice(&valid_i)
            .to_kind(Kind::Float)
            .unsqueeze(1);
        let valid_cols = Tensor::from_slice(&valid_j)
            .to_kind(Kind::Float)
            .unsqueeze(0);
        result.plans.push(inner(&plan) * valid_rows * valid_cols);
        result.source.push(points_tensor(gi, wi));
        result.target.push(points_tensor(gj, wj));
    }
    Ok(if result.plans.is_empty() {
        None
    } else {
        Some(result)
    })
}

/// Weighted Kabsch of a pair's soft correspondences as a bridged op: `(R, t)` tensors.
pub fn kabsch_pose(tape: &mut Tape, pair: &PairMatch) -> Result<(Tensor, Tensor), RegisterError> {
    let (src, dst, weights) = pair.expected();
    let mut pose = tape.apply(
        Box::new(KabschOp::default()),
        &[&src.to_kind(Kind::Float), &dst, &weights],
    )?;
    let t = pose.pop().unwrap_or_default();
    let r = pose.pop().unwrap_or_default();
    Ok((r, t))
}

/// Where the GRU's update `xi` is applied (paper, Iterative Pose Refinement:
/// `T^{t+1} = T^t Exp(dT)`). The paper leaves open what `T^t` is: the section first obtains
/// "the transformation update" `dT*` by weighted Kabsch, then retracts by the GRU's twist.
/// The two readings are the two variants; docs/method.md compares them by training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseUpdateForm {
    /// The running-pose reading, `T^{t+1} = T^t Exp(xi)` with `T^t` the previous
    /// iteration's pose: the weighted-Kabsch estimate enters only as the GRU's observation
    /// (its twist `delta_K` relative to `T^t` and the correspondences' residuals under
    /// `T^t`), so the registration loss reaches the matching only through that
    /// observation.
    Paper,
    /// The Kabsch-update reading (the default): the Kabsch solution is the update `dT*`
    /// that `T^t` has taken, `T^t = Kabsch(M)`, and the GRU's twist retracts it,
    /// `T^{t+1} = Kabsch(M) Exp(xi)`; the loss reaches the matching through the Kabsch.
    #[default]
    KabschRetraction,
}

/// The pose update of one matched pair in one inner iteration, from its current estimate
/// `current` (`T_ij`, camera `i` into camera `j`): weighted Kabsch of the soft
/// correspondences ([`kabsch_pose`]); with the pose block, the GRU step observing the
/// Kabsch pose (its `hidden` state updated in place) and the retraction of `form`:
/// `T^t Exp(xi)` ([`PoseUpdateForm::Paper`]) or `T_kabsch Exp(xi)`.
/// Returns `(R [3,3], t [3])` on the tape, or `None` where Kabsch fails.
pub fn update_pose(
    tape: &mut Tape,
    gru: &PoseGru,
    hidden: &mut Tensor,
    pair: &PairMatch,
    current: &Se3,
    pose_block: bool,
    form: PoseUpdateForm,
) -> Result<Option<(Tensor, Tensor)>, RegisterError> {
    let Ok((r, t)) = kabsch_pose(tape, pair) else {
        return Ok(None);
    };
    if !pose_block {
        return Ok(Some((r, t)));
    }
    let kabsch_host = to_se3(&r, &t)?;
    let (r_prev, t_prev) = from_se3(current);
    let twist_of = |xi: anchorreg_geometry::Twist| {
        Tensor::from_slice(&xi.iter().map(|v| *v as f32).collect::<Vec<_>>()).view([1, 6])
    };
    let (src, dst, w) = pair.expected();
    let observation = PoseObservation {
        source: &src.unsqueeze(0),
        target: &dst.unsqueeze(0),
        weights: &w.unsqueeze(0),
        rotation: &r_prev.unsqueeze(0),
        translation: &t_prev.unsqueeze(0),
        current_twist: &twist_of(current.log()),
        kabsch_delta: &twist_of(current.local(&kabsch_host)),
    };
    let update = gru.step(hidden, &pose_input(&observation)?)?;
    *hidden = update.hidden;
    let twist = update.twist.squeeze_dim(0);
    let (base_r, base_t) = match form {
        // The running pose is a constant here: the pose passed between iterations is
        // detached, as in training's inner loop.
        PoseUpdateForm::Paper => (r_prev.to_device(r.device()), t_prev.to_device(t.device())),
        PoseUpdateForm::KabschRetraction => (r, t),
    };
    let moved = tape.apply(Box::new(RetractOp::default()), &[&base_r, &base_t, &twist])?;
    Ok(Some((moved[0].shallow_clone(), moved[1].shallow_clone())))
}

/// A pose tensor pair `(R [3,3], t [3])` on the host.
pub fn to_se3(rotation: &Tensor, translation: &Tensor) -> Result<Se3, RegisterError> {
    let r = Vec::<f64>::try_from(
        rotation
            .detach()
            .to_kind(Kind::Double)
            .contiguous()
            .view([-1]),
    )
    .map_err(RegisterError::torch("rotation to host"))?;
    let t = Vec::<f64>::try_from(
        translation
            .detach()
            .to_kind(Kind::Double)
            .contiguous()
            .view([-1]),
    )
    .map_err(RegisterError::torch("translation to host"))?;
    let rotation =
        So3::from_matrix(Matrix3::from_row_slice(&r)).map_err(RegisterError::geometry("pose"))?;
    Ok(Se3::new(rotation, Vector3::from_column_slice(&t)))
}

/// A host pose as `(R [3,3], t [3])` float tensors (no gradient).
pub fn from_se3(pose: &Se3) -> (Tensor, Tensor) {
    let m = pose.rotation.matrix();
    let r: Vec<f32> = (0..3)
        .flat_map(|a| (0..3).map(move |b| m[(a, b)] as f32))
        .collect();
    let t: Vec<f32> = pose.translation.iter().map(|v| *v as f32).collect();
    (Tensor::from_slice(&r).view([3, 3]), Tensor::from_slice(&t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use anchorreg_geometry::PinholeCamera;

    #[test]
    fn a_coarse_cell_centre_gets_the_top_left_pixel_and_others_the_nearest() {
        let grid = PointGrid {
            width: 16,
            height: 16,
            points: vec![[0.0, 0.0, 1.0]; 256],
            valid: vec![true; 256],
            camera: PinholeCamera::new(10.0, 10.0, 8.0, 8.0, 16, 16).unwrap(),
        };
        // Cell (3, 4) of the 1/4 grid: its fine block is x 6..8, y 8..10, centre (6.5, 8.5).
        let centre = window_pixels(&grid, &Point2::new(6.5, 8.5), 3);
        assert_eq!(centre[4], 8 * 16 + 6);
        for (c, nearest) in [
            ((6.9, 8.2), (7, 8)),
            ((6.2, 8.6), (6, 9)),
            ((7.0, 9.0), (7, 9)),
        ] {
            let window = window_pixels(&grid, &Point2::new(c.0, c.1), 3);
            assert_eq!(window[4], nearest.1 * 16 + nearest.0, "{c:?}");
        }
    }
}
