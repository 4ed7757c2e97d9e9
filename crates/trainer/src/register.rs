//! The test-time registration path (paper, Test Time) and the library's entry point,
//! [`Registrar`].
//!
//! No anchors are learned or stored at test time. For two frames `i` (source) and `j`
//! (target):
//!
//! 1. coarse matching: Sinkhorn with slack on the 1/4-resolution descriptors, and mutual
//!    best matches of the plan above a threshold, with valid depth in both cells; these
//!    matches play the role of the anchors;
//! 2. the fine maps `Z_i` at 1/2 resolution, with the anchor distance embedding measured
//!    against the 3D points of those matches (the strongest `max_embedding_anchors`);
//! 3. for each match `(r, s)`: its fine position `r^` (the top-left fine pixel of coarse
//!    cell `r`) and `s^`; the `w x w` window of `Z_j` around `s^`; the centre feature
//!    `Z_i(r^)` correlated with every window feature, softmax, expectation: the refined
//!    correspondence (soft-argmax);
//! 4. confidence of a correspondence: plan mass of the coarse match times the heat map's
//!    sharpness; hard matches keep those above `min_confidence`;
//! 5. the pose by weighted Kabsch only (no RANSAC), by default re-solved three times with
//!    Cauchy weights of the residuals (`robust_iterations`, beyond the paper; 0 gives the
//!    paper's single Kabsch);
//! 6. optionally, beyond the paper (`RegistrarConfig::inner_iterations > 0`): the
//!    training-time inner iterations from that pose, with the strongest coarse matches as
//!    the anchors (window Sinkhorn with the spatial-coherence and geometric costs, weighted
//!    Kabsch, GRU update; `pipeline::inner`).
//!
//! The pose confidence is the inlier mass of the final Kabsch, `sum_k c_k [e_k < tau] /
//! sum_k c_k` with residuals `e_k = |T x_k - y_k|` and `tau = inlier_threshold_m`, times
//! `min(1, n_inliers / 30)` so a pose carried by a handful of points is not trusted.
//!
//! Relative poses follow the workspace convention: `T_ij` maps camera-`i` points into
//! camera `j`.

use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

use anchorreg_geometry::Se3;
use anchorreg_geometry::kabsch::kabsch;
use anchorreg_matching::refine::{RefineProblem, soft_argmax};
use anchorreg_matching::similarity::similarity_scores;
use anchorreg_matching::sinkhorn::{SinkhornOptions, SinkhornProblem, sinkhorn_into};
use anchorreg_network::{AnchorGeometry, FeatureNetwork};
use anchorreg_rgbd::preprocess::center_square;
use anchorreg_rgbd::{Clip, RgbdFrame};
use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::TrainerError;
use crate::bridge::Tape;
use crate::export::trajectory::register_frames;
use crate::pipeline::anchors::Anchors;
use crate::pipeline::clip::{PointGrid, PreparedClip};
use crate::pipeline::inner::{PixelSettings, match_pair, to_se3, update_pose};

/// Settings of the test-time path.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RegistrarConfig {
    /// Square network input size (centre crop, resize).
    pub image_size: u32,
    /// Depth beyond this range (metres) is ignored.
    pub max_depth: f32,
    /// Iterations of the coarse Sinkhorn.
    pub coarse_iterations: usize,
    /// Minimum coarse plan mass of a mutual match.
    pub match_threshold: f64,
    /// At most this many coarse matches are refined (the strongest).
    pub max_matches: usize,
    /// At most this many matches serve as anchors of the distance embedding.
    pub max_embedding_anchors: usize,
    /// Side of the refinement window at 1/2 resolution (odd).
    pub window: usize,
    /// Correspondences below this confidence are dropped (hard matches).
    pub min_confidence: f64,
    /// Residual (metres) under which a correspondence counts as an inlier of the pose.
    pub inlier_threshold_m: f64,
    /// Beyond the paper: this many training-time inner iterations (windows around the
    /// coarse matches, spatial-coherence and geometric costs, window Sinkhorn, weighted
    /// Kabsch, GRU update) after the paper's pose; 0 (the default) is the paper's path.
    #[serde(default)]
    pub inner_iterations: usize,
    /// Beyond the paper: re-solves of the weighted Kabsch with each correspondence's
    /// confidence scaled by the Cauchy weight of its residual under the previous pose,
    /// `c_k / (1 + (e_k / tau)^2)` with `tau = inlier_threshold_m`; 0 is the paper's
    /// single weighted Kabsch.
    #[serde(default)]
    pub robust_iterations: usize,
}

impl Default for RegistrarConfig {
    fn default() -> Self {
        Self {
            // The paper's input size: with the default model 128 leaves about half the
            // held-out rendered pairs within 5 degrees and 5 cm, 256 about 85 %. From 1 to
            // 10 coarse iterations give the same accuracy at 256 (the plan's mutual maxima
            // settle first); 3 keep a margin and cost a third of 10 (docs/results.md).
            image_size: 256,
            max_depth: 6.0,
            coarse_iterations: 3,
            match_threshold: 0.0,
            max_matches: 400,
            max_embedding_anchors: 64,
            window: 5,
            min_confidence: 0.0,
            inlier_threshold_m: 0.05,
            inner_iterations: 0,
            // Three Cauchy re-weightings of the Kabsch: on the rendered tuning set 41/50
            // pairs within 5 cm become 50/50, on SUN3D 15/30 become 29/30; more change
            // nothing (docs/results.md, "Robust re-weighting of the Kabsch").
            robust_iterations: 3,
        }
    }
}

/// One correspondence between the source and the target frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Correspondence {
    /// Pixel in the source frame's original image.
    pub source_pixel: [f64; 2],
    /// Pixel in the target frame's original image (sub-pixel, from the soft-argmax).
    pub target_pixel: [f64; 2],
    /// 3D point in the source camera (metres).
    pub source_point: [f64; 3],
    /// 3D point in the target camera (metres).
    pub target_point: [f64; 3],
    /// Confidence in `[0, 1]`.
    pub confidence: f64,
}

/// Seconds per stage of one registration.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RegistrationTimes {
    /// Preprocessing and point grids.
    pub prepare: f64,
    /// Backbone and descriptors.
    pub features: f64,
    /// Coarse Sinkhorn and mutual matches.
    pub coarse: f64,
    /// Attention over the fine maps and soft-argmax in the windows.
    pub fine: f64,
    /// The optional inner iterations (`RegistrarConfig::inner_iterations`).
    pub inner: f64,
    /// Weighted Kabsch and confidence.
    pub pose: f64,
}

/// The result of registering a source frame `i` to a target frame `j`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Registration {
    /// `T_ij`, mapping source-camera points into the target camera.
    pub t_ij: Se3Json,
    /// The correspondences the pose rests on, most confident first.
    pub correspondences: Vec<Correspondence>,
    /// Pose confidence in `[0, 1]` (module docs).
    pub confidence: f64,
    /// Fraction of the correspondence mass within the inlier threshold.
    pub inlier_fraction: f64,
    /// Time per stage.
    pub times: RegistrationTimes,
}

/// A pose as a row-major 4x4 matrix, for serialization.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Se3Json {
    /// Row-major homogeneous matrix.
    pub matrix: [[f64; 4]; 4],
}

impl From<&Se3> for Se3Json {
    fn from(pose: &Se3) -> Self {
        let m = pose.to_matrix4();
        let mut matrix = [[0.0; 4]; 4];
        for (r, row) in matrix.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = m[(r, c)];
            }
        }
        Self { matrix }
    }
}

impl Se3Json {
    /// Back to an [`Se3`].
    pub fn to_se3(&self) -> Result<Se3, TrainerError> {
        let m = nalgebra::Matrix4::from_fn(|r, c| self.matrix[r][c]);
        Se3::from_matrix4(&m).map_err(|e| TrainerError::Kernel {
            op: "pose".into(),
            reason: e.to_string(),
        })
    }
}

/// The refinement windows of one registration, chosen on the host before any fine feature
/// is computed.
struct WindowSelection {
    /// Per refined match: centre pixel `(u, v)` and flat index on frame `i`'s 1/2 grid, and
    /// its coarse plan mass.
    kept: Vec<(usize, usize, usize, f64)>,
    /// Flat window pixels on frame `j`'s 1/2 grid, `w^2` per kept match (clamped to the map).
    window_index: Vec<i64>,
    /// `(u, v)` of every window pixel.
    coords: Vec<[f64; 2]>,
    /// Whether a window pixel lies inside the map and has depth.
    valid: Vec<bool>,
}

/// Registers RGB-D frames with a trained network: the library's entry point.
///
/// ```
/// use anchorreg_network::{FeatureNetwork, NetworkConfig};
/// use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence};
/// use anchorreg_trainer::register::{Registrar, RegistrarConfig};
/// # let settings = RenderSettings::square(128)?;
/// # let scene = SyntheticSequence::generate(1, 12, &settings, &SequenceConfig::for_image(128, 128), None)?;
/// # let (source, target) = (scene.frame(0)?, scene.frame(10)?);
/// // An untrained network here; `Registrar::from_checkpoint` loads trained weights.
/// let net = FeatureNetwork::with_seed(&NetworkConfig::default(), tch::Device::Cpu, 0)?;
/// let registrar = Registrar::new(net, RegistrarConfig::default());
/// let result = registrar.register(&source, &target)?;
/// let t_ij = result.t_ij.to_se3()?; // maps source-camera points into the target camera
/// assert!((0.0..=1.0).contains(&result.confidence));
/// assert!(t_ij.translation.norm().is_finite());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct Registrar {
    net: FeatureNetwork,
    config: RegistrarConfig,
    coarse_scratch: Mutex<CoarseScratch>,
}

/// The coarse matching's `m x n` buffers (67 MB each at 256 x 256 input), kept between
/// registrations so that their pages are not faulted in again for every pair.
#[derive(Debug, Default)]
struct CoarseScratch {
    scores: Vec<f32>,
    plan: Vec<f32>,
}

fn host(t: &Tensor) -> Result<Vec<f64>, TrainerError> {
    Vec::<f64>::try_from(t.detach().to_kind(Kind::Double).contiguous().view([-1]))
        .map_err(TrainerError::torch("tensor to host"))
}

/// Maps a pixel of the preprocessed `size x size` grid of side `grid` back to the
/// original image (centre crop, pixel centres at integers).
fn to_original(frame: &RgbdFrame, grid: usize, u: f64, v: f64) -> [f64; 2] {
    let (x0, y0, side) = center_square(frame.camera.width, frame.camera.height);
    let s = f64::from(side) / grid as f64;
    [
        (u + 0.5) * s - 0.5 + f64::from(x0),
        (v + 0.5) * s - 0.5 + f64::from(y0),
    ]
}

/// Fine Sinkhorn iterations of the optional inner iterations: those of the CPU preset the
/// default model was trained with.
pub const INNER_SINKHORN_ITERATIONS: usize = 20;
/// Scale (px) of the Sampson error in the geometric cost of the inner iterations (the
/// training configuration's `geometric_scale_px`).
pub const INNER_GEOMETRIC_SCALE_PX: f64 = 2.0;
/// Stopping tolerance of the coarse Sinkhorn (relative row-marginal violation); the plan
/// is computed in `f32`, whose rounding allows no tighter test.
pub const COARSE_TOLERANCE: f64 = 1e-5;

/// Coarse matching of the two frames: scores `<f_i, f_j> / tau` of the unit descriptors,
/// Sinkhorn with slack (fast path, `f32`), mutual best matches of the inner block with
/// plan mass at least `match_threshold` and depth in both cells, strongest first, at most
/// `max_matches`. Returns `(cell in i, cell in j, plan mass)`.
fn coarse_matches(
    scratch: &mut CoarseScratch,
    descriptors: &Tensor,
    temperature: f64,
    dustbin: f64,
    qi: &PointGrid,
    qj: &PointGrid,
    cfg: &RegistrarConfig,
) -> Result<Vec<(usize, usize, f64)>, TrainerError> {
    let size = descriptors.size();
    let (d, cells) = (size[1], size[2] * size[3]);
    // Only the descriptors (2 x D x cells) cross to the host; the m x n scores are written
    // straight into the buffer the Sinkhorn reads.
    let host = Vec::<f32>::try_from(
        descriptors
            .to_device(tch::Device::Cpu)
            .to_kind(Kind::Float)
            .contiguous()
            .view([-1]),
    )
    .map_err(TrainerError::torch("coarse descriptors to host"))?;
    let cells = usize::try_from(cells).unwrap_or(0);
    let d = usize::try_from(d).unwrap_or(0);
    let (frame_i, frame_j) = host.split_at(d * cells);
    let scores = &mut scratch.scores;
    similarity_scores(
        frame_i,
        frame_j,
        d,
        cells,
        cells,
        (1.0 / temperature) as f32,
        scores,
    )
    .map_err(|e| TrainerError::Kernel {
        op: "coarse scores".into(),
        reason: e.to_string(),
    })?;
    let (m, n) = (qi.points.len(), qj.points.len());
    if (m, n) != (cells, cells) {
        return Err(TrainerError::Data {
            reason: format!("coarse grids of {m} and {n} cells for descriptor maps of {cells}"),
        });
    }
    let problem = SinkhornProblem::new(scores, m, n, dustbin as f32);
    let plan = sinkhorn_into(
        &problem,
        &SinkhornOptions::to_tolerance(COARSE_TOLERANCE, cfg.coarse_iterations.max(1)),
        std::mem::take(&mut scratch.plan),
    )
    .map_err(|e| TrainerError::Kernel {
        op: "coarse sinkhorn".into(),
        reason: e.to_string(),
    })?;
    let mut matches: Vec<(usize, usize, f64)> = mutual_best(&plan.plan, m, n, cfg.match_threshold)
        .into_iter()
        .filter(|&(r, s, _)| qi.valid[r] && qj.valid[s])
        .collect();
    scratch.plan = plan.plan;
    matches.sort_by(|a, b| b.2.total_cmp(&a.2));
    matches.truncate(cfg.max_matches);
    Ok(matches)
}

/// Mutual best matches of the inner `m x n` block of an augmented `(m + 1) x (n + 1)`
/// row-major plan, with value at least `threshold`: `(row, col, value)` in row order.
/// The dustbins take no part in the maxima (as in SuperGlue), so a diffuse plan still
/// yields its strongest matches; ties go to the first index. The same matches as
/// `hard_match::from_plan` with `mutual` and without `slack` on the inner block, in one
/// row-major pass over the `f32` plan (no inner copy, no strided column scan: at 256 x 256
/// input the plan has 4097^2 entries), split into row blocks scanned in parallel whose
/// column maxima are merged in row order.
fn mutual_best(plan: &[f32], m: usize, n: usize, threshold: f64) -> Vec<(usize, usize, f64)> {
    use rayon::prelude::*;
    type Best = (f32, usize);
    const BLOCKS: usize = 8;
    let c = n + 1;
    let rows_per_block = m.div_ceil(BLOCKS).max(1);
    let scan = |block: usize| -> (Vec<Best>, Vec<Best>) {
        let rows = block * rows_per_block..((block + 1) * rows_per_block).min(m);
        let mut col_best = vec![(f32::NEG_INFINITY, usize::MAX); n];
        let mut row_best = Vec::with_capacity(rows.len());
        for i in rows {
            let mut best = (f32::NEG_INFINITY, usize::MAX);
            for (j, (&v, cb)) in plan[i * c..i * c + n].iter().zip(&mut col_best).enumerate() {
                if v > best.0 {
                    best = (v, j);
                }
                if v > cb.0 {
                    *cb = (v, i);
                }
            }
            row_best.push(best);
        }
        (row_best, col_best)
    };
    let blocks = m.div_ceil(rows_per_block);
    let scanned: Vec<(Vec<Best>, Vec<Best>)> = (0..blocks).into_par_iter().map(scan).collect();
    // Earlier blocks hold smaller rows: a later block wins a column only with a larger value.
    let mut col_best = vec![(f32::NEG_INFINITY, usize::MAX); n];
    for (_, block_cols) in &scanned {
        for (best, &candidate) in col_best.iter_mut().zip(block_cols) {
            if candidate.0 > best.0 {
                *best = candidate;
            }
        }
    }
    scanned
        .into_iter()
        .flat_map(|(rows, _)| rows)
        .enumerate()
        .filter(|&(i, (v, j))| j < n && f64::from(v) >= threshold && col_best[j].1 == i)
        .map(|(i, (v, j))| (i, j, f64::from(v)))
        .collect()
}

impl Registrar {
    /// A registrar over a network.
    pub fn new(net: FeatureNetwork, config: RegistrarConfig) -> Self {
        Self {
            net,
            config,
            coarse_scratch: Mutex::default(),
        }
    }

    /// Loads the network from a checkpoint written by the trainer.
    pub fn from_checkpoint(path: &Path, config: RegistrarConfig) -> Result<Self, TrainerError> {
        let net = FeatureNetwork::load(path, anchorreg_network::default_device())?;
        Ok(Self::new(net, config))
    }

    /// The network.
    pub fn network(&self) -> &FeatureNetwork {
        &self.net
    }

    /// The settings.
    pub fn config(&self) -> &RegistrarConfig {
        &self.config
    }

    /// Replaces the settings (the network stays).
    pub fn set_config(&mut self, config: RegistrarConfig) {
        self.config = config;
    }

    /// Registers `source` (frame `i`) to `target` (frame `j`).
    pub fn register(
        &self,
        source: &RgbdFrame,
        target: &RgbdFrame,
    ) -> Result<Registration, TrainerError> {
        tch::no_grad(|| self.register_inner(source, target))
    }

    fn register_inner(
        &self,
        source: &RgbdFrame,
        target: &RgbdFrame,
    ) -> Result<Registration, TrainerError> {
        let cfg = &self.config;
        let mut times = RegistrationTimes::default();
        let clock = Instant::now();
        let clip = Clip {
            frames: vec![source.clone(), target.clone()],
        };
        let prepared = PreparedClip::new(&clip, cfg.image_size, cfg.max_depth, self.net.device())?;
        for (grid, frame) in prepared.quarter.iter().zip(&clip.frames) {
            if grid.valid_fraction() == 0.0 {
                return Err(TrainerError::Data {
                    reason: format!("frame {} has no valid depth", frame.name),
                });
            }
        }
        times.prepare = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let backbone = self.net.extract(&prepared.images, false)?;
        let descriptors = self.net.coarse_descriptors(&backbone.features)?;
        times.features = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let scalars = self.net.scalars();
        let temperature = scalars.temperature().double_value(&[]);
        let (qi, qj) = (&prepared.quarter[0], &prepared.quarter[1]);
        // A registration that panicked mid-way leaves only stale buffer contents, which
        // every use overwrites.
        let mut scratch = self
            .coarse_scratch
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let matches = coarse_matches(
            &mut scratch,
            &descriptors,
            temperature,
            scalars.coarse_dustbin().double_value(&[]),
            qi,
            qj,
            cfg,
        )?;
        drop(scratch);
        times.coarse = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        // The paper's path reads only the centre pixels of frame i and the windows of
        // frame j; the optional inner iterations read whole window maps.
        let correspondences = if matches.is_empty() {
            Vec::new()
        } else {
            let windows = self.select_windows(&prepared, &matches);
            self.refine_matches(
                &prepared,
                &backbone.features,
                &matches,
                &windows,
                temperature,
                source,
                target,
            )?
        };
        let fine = if cfg.inner_iterations > 0 && !matches.is_empty() {
            Some(self.fine_descriptors(&prepared, &backbone.features, &matches)?)
        } else {
            None
        };
        times.fine = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let kept: Vec<Correspondence> = correspondences
            .into_iter()
            .filter(|c| c.confidence >= cfg.min_confidence)
            .collect();
        let (mut pose, confidence, inlier_fraction) = self.pose(&kept);
        times.pose = clock.elapsed().as_secs_f64();

        if let (true, Some(fine)) = (cfg.inner_iterations > 0, &fine) {
            let clock = Instant::now();
            pose = self.inner_iterations(&prepared, fine, &matches, pose)?;
            times.inner = clock.elapsed().as_secs_f64();
        }
        Ok(Registration {
            t_ij: Se3Json::from(&pose),
            correspondences: kept,
            confidence,
            inlier_fraction,
            times,
        })
    }

    /// The anchors of the distance embedding and of the inner iterations: the strongest
    /// `max_embedding_anchors` coarse matches.
    fn anchor_matches<'m>(&self, matches: &'m [(usize, usize, f64)]) -> &'m [(usize, usize, f64)] {
        &matches[..matches.len().min(self.config.max_embedding_anchors)]
    }

    /// The anchor points of the distance embedding, `[2, K, 3]`: the depth points of the
    /// strongest `max_embedding_anchors` matches in each frame.
    fn embedding_anchors(
        &self,
        prepared: &PreparedClip,
        matches: &[(usize, usize, f64)],
    ) -> Tensor {
        let (qi, qj) = (&prepared.quarter[0], &prepared.quarter[1]);
        let anchors = self.anchor_matches(matches);
        let k = anchors.len();
        let mut points = Vec::with_capacity(2 * k * 3);
        for frame in 0..2 {
            for &(r, s, _) in anchors {
                let p = if frame == 0 {
                    qi.points[r]
                } else {
                    qj.points[s]
                };
                points.extend(p.map(|c| c as f32));
            }
        }
        Tensor::from_slice(&points).view([2, k as i64, 3])
    }

    /// The geometry of the distance embedding on the 1/2-resolution grids, against
    /// `anchors` ([`Self::embedding_anchors`]); `None` where the network has no embedding.
    fn embedding_geometry<'a>(
        &self,
        prepared: &'a PreparedClip,
        anchors: &'a Tensor,
    ) -> Option<AnchorGeometry<'a>> {
        self.net
            .attention()
            .uses_distance_embedding()
            .then_some(AnchorGeometry {
                points: &prepared.half_points,
                point_valid: Some(&prepared.half_valid),
                anchors,
                anchor_valid: None,
            })
    }

    /// The fine descriptor maps `[2, D, S/2, S/2]`: `Z` over the full 1/2-resolution map
    /// (as in training), with the distance embedding measured against the anchor matches.
    fn fine_descriptors(
        &self,
        prepared: &PreparedClip,
        features: &Tensor,
        matches: &[(usize, usize, f64)],
    ) -> Result<Tensor, TrainerError> {
        let anchors = self.embedding_anchors(prepared, matches);
        let geometry = self.embedding_geometry(prepared, &anchors);
        let fine = self.net.refine(features, geometry.as_ref())?;
        Ok(self.net.fine_descriptors(&fine)?)
    }

    /// Fine descriptors `[P, D]` at the centre pixels of frame `i` and `[U, D]` at the
    /// distinct window pixels of frame `j` only ([`FeatureNetwork::refine_at`]: the same
    /// values as the rows of [`Self::fine_descriptors`]); `window_rows` maps every window
    /// entry to its row.
    fn sparse_descriptors(
        &self,
        prepared: &PreparedClip,
        features: &Tensor,
        matches: &[(usize, usize, f64)],
        windows: &WindowSelection,
    ) -> Result<(Tensor, Tensor, Vec<i64>), TrainerError> {
        let length = prepared.half[1].width * prepared.half[1].height;
        let mut row_of = vec![-1i64; length];
        let mut distinct = Vec::new();
        let window_rows: Vec<i64> = windows
            .window_index
            .iter()
            .map(|&p| {
                let slot = &mut row_of[p as usize];
                if *slot < 0 {
                    *slot = distinct.len() as i64;
                    distinct.push(p);
                }
                *slot
            })
            .collect();
        let anchors = self.embedding_anchors(prepared, matches);
        let geometry = self.embedding_geometry(prepared, &anchors);
        let rows = self.net.refine_at(
            features,
            geometry.as_ref(),
            &[windows.kept.iter().map(|k| k.2 as i64).collect(), distinct],
        )?;
        let centres = self.net.fine_row_descriptors(&rows[0])?;
        let targets = self.net.fine_row_descriptors(&rows[1])?;
        Ok((centres, targets, window_rows))
    }

    /// The windows of the matches whose centre has depth and whose window holds a pixel
    /// with depth (host side, before any feature is computed).
    fn select_windows(
        &self,
        prepared: &PreparedClip,
        matches: &[(usize, usize, f64)],
    ) -> WindowSelection {
        let cfg = &self.config;
        let (qi, qj) = (&prepared.quarter[0], &prepared.quarter[1]);
        let (hi, hj) = (&prepared.half[0], &prepared.half[1]);
        let fine_pixel =
            |grid: &PointGrid, cell: usize| (2 * (cell % grid.width), 2 * (cell / grid.width));
        let half = (cfg.window / 2) as i64;
        let w2 = cfg.window * cfg.window;
        let mut selection = WindowSelection {
            kept: Vec::with_capacity(matches.len()),
            window_index: Vec::with_capacity(matches.len() * w2),
            coords: Vec::with_capacity(matches.len() * w2),
            valid: Vec::with_capacity(matches.len() * w2),
        };
        for &(r, s, mass) in matches {
            let (ur, vr) = fine_pixel(qi, r);
            let (us, vs) = fine_pixel(qj, s);
            let centre = vr * hi.width + ur;
            if !hi.valid[centre] {
                continue;
            }
            let start = selection.valid.len();
            for dv in -half..=half {
                for du in -half..=half {
                    let (u, v) = (us as i64 + du, vs as i64 + dv);
                    let inside =
                        u >= 0 && v >= 0 && (u as usize) < hj.width && (v as usize) < hj.height;
                    let (cu, cv) = (
                        u.clamp(0, hj.width as i64 - 1) as usize,
                        v.clamp(0, hj.height as i64 - 1) as usize,
                    );
                    let index = cv * hj.width + cu;
                    selection.window_index.push(index as i64);
                    selection.coords.push([cu as f64, cv as f64]);
                    selection.valid.push(inside && hj.valid[index]);
                }
            }
            if !selection.valid[start..].iter().any(|v| *v) {
                selection.window_index.truncate(start);
                selection.coords.truncate(start);
                selection.valid.truncate(start);
                continue;
            }
            selection.kept.push((ur, vr, centre, mass));
        }
        selection
    }

    /// Soft-argmax refinement of every match in one batch: the centre features of frame
    /// `i` and the `w x w` window features of frame `j`, computed at those pixels only, are
    /// correlated by one batched matrix product, so only the `M x w^2` correlations are
    /// copied to the host, where the soft-argmax of each window runs.
    fn refine_matches(
        &self,
        prepared: &PreparedClip,
        features: &Tensor,
        matches: &[(usize, usize, f64)],
        selection: &WindowSelection,
        temperature: f64,
        source: &RgbdFrame,
        target: &RgbdFrame,
    ) -> Result<Vec<Correspondence>, TrainerError> {
        let (hi, hj) = (&prepared.half[0], &prepared.half[1]);
        let w2 = self.config.window * self.config.window;
        let kept = &selection.kept;
        if kept.is_empty() {
            return Ok(Vec::new());
        }
        let (coords, valid) = (&selection.coords, &selection.valid);
        // Tensor side: [M, D] centres, [M, w^2, D] windows, [M, w^2] correlations.
        let (centres, targets, rows) =
            self.sparse_descriptors(prepared, features, matches, selection)?;
        let windows =
            targets.index_select(0, &Tensor::from_slice(&rows).to_device(targets.device()));
        let d = centres.size()[1];
        let windows = windows.view([kept.len() as i64, w2 as i64, d]);
        let correlation = host(&windows.bmm(&centres.unsqueeze(2)))?;
        let mut out = Vec::with_capacity(kept.len());
        for (k, &(ur, vr, centre, mass)) in kept.iter().enumerate() {
            let window = k * w2..(k + 1) * w2;
            // The correlations enter as one-channel window features against a unit centre,
            // so the soft-argmax's score is `<Z_i(r^), Z_j(p)> / tau` as before batching.
            let problem = RefineProblem {
                centre: &[1.0],
                window: &correlation[window.clone()],
                coords: &coords[window.clone()],
                valid: Some(&valid[window]),
            };
            let Ok(refined) = soft_argmax(&problem, temperature) else {
                continue;
            };
            let [u, v] = refined.position;
            let nearest = (v.round() as usize).min(hj.height - 1) * hj.width
                + (u.round() as usize).min(hj.width - 1);
            if !hj.valid[nearest] {
                continue;
            }
            let z = hj.points[nearest][2];
            let y = hj.camera.backproject(u, v, z);
            out.push(Correspondence {
                source_pixel: to_original(source, hi.width, ur as f64, vr as f64),
                target_pixel: to_original(target, hj.width, u, v),
                source_point: hi.points[centre],
                target_point: [y.x, y.y, y.z],
                confidence: (mass * refined.sharpness).clamp(0.0, 1.0),
            });
        }
        out.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
        Ok(out)
    }

    /// Beyond the paper: the training-time inner iterations on the pair, started from the
    /// paper's pose `t_ij`. The anchor matches play the role of the anchors (their cell
    /// centres on the 1/2-resolution grid and their depth points); each iteration builds the
    /// `w x w` window problems around them with the spatial-coherence and geometric costs
    /// under the current pose, solves them with Sinkhorn, and updates the pose by weighted
    /// Kabsch and the GRU step ([`match_pair`], [`update_pose`]). With two frames the
    /// synchronization step is the identity. Stops early (keeping the last pose) where a
    /// step yields no window or a non-finite pose.
    fn inner_iterations(
        &self,
        prepared: &PreparedClip,
        fine: &Tensor,
        matches: &[(usize, usize, f64)],
        t_ij: Se3,
    ) -> Result<Se3, TrainerError> {
        let (qi, qj) = (&prepared.quarter[0], &prepared.quarter[1]);
        let centre = |grid: &PointGrid, cell: usize| {
            let (cu, cv) = ((cell % grid.width) as f64, (cell / grid.width) as f64);
            Point2::new(2.0 * cu + 0.5, 2.0 * cv + 0.5)
        };
        let anchor_matches = self.anchor_matches(matches);
        let anchors = Anchors {
            pixels: anchor_matches
                .iter()
                .map(|&(r, s, _)| vec![Some(centre(qi, r)), Some(centre(qj, s))])
                .collect(),
            points: anchor_matches
                .iter()
                .map(|&(r, s, _)| vec![Some(qi.points[r]), Some(qj.points[s])])
                .collect(),
            cycle_error: 0.0,
        };
        let scalars = self.net.scalars();
        let (temperature, dustbin, sigma) = (
            scalars.temperature(),
            scalars.fine_dustbin(),
            scalars.sigma_spatial(),
        );
        let settings = PixelSettings {
            temperature: &temperature,
            dustbin: &dustbin,
            sigma_spatial: &sigma,
            window: self.config.window,
            iterations: INNER_SINKHORN_ITERATIONS,
            spatial_coherence: true,
            geometric_cost: true,
            geometric_scale_px: INNER_GEOMETRIC_SCALE_PX,
        };
        let gru = self.net.pose_gru();
        let mut hidden = gru.initial_hidden(1);
        let mut tape = Tape::new();
        let mut current = t_ij;
        for _ in 0..self.config.inner_iterations {
            let Some(pair) = match_pair(
                &mut tape,
                fine,
                &anchors,
                &prepared.half,
                0,
                1,
                &current,
                &settings,
            )?
            else {
                break;
            };
            let Some((r, t)) = update_pose(&mut tape, gru, &mut hidden, &pair, &current, true)?
            else {
                break;
            };
            match to_se3(&r, &t) {
                Ok(pose) if pose.translation.iter().all(|v| v.is_finite()) => current = pose,
                _ => break,
            }
        }
        Ok(current)
    }

    /// Weighted Kabsch and the pose confidence; the identity with zero confidence where
    /// the correspondences cannot fix a pose.
    fn pose(&self, correspondences: &[Correspondence]) -> (Se3, f64, f64) {
        let src: Vec<Point3<f64>> = correspondences
            .iter()
            .map(|c| Point3::from(c.source_point))
            .collect();
        let dst: Vec<Point3<f64>> = correspondences
            .iter()
            .map(|c| Point3::from(c.target_point))
            .collect();
        let weights: Vec<f64> = correspondences
            .iter()
            .map(|c| c.confidence.max(1e-9))
            .collect();
        let Ok(solution) = kabsch(&src, &dst, &weights) else {
            return (Se3::identity(), 0.0, 0.0);
        };
        let mut pose = solution.pose;
        let tau = self.config.inlier_threshold_m.max(1e-6);
        for _ in 0..self.config.robust_iterations {
            let robust: Vec<f64> = src
                .iter()
                .zip(&dst)
                .zip(&weights)
                .map(|((x, y), w)| {
                    let e = (pose.transform_point(x) - y).norm() / tau;
                    (w / (1.0 + e * e)).max(1e-12)
                })
                .collect();
            match kabsch(&src, &dst, &robust) {
                Ok(solution) => pose = solution.pose,
                Err(_) => break,
            }
        }
        let (mut inlier_mass, mut total, mut inliers) = (0.0, 0.0, 0usize);
        for ((x, y), w) in src.iter().zip(&dst).zip(&weights) {
            total += w;
            if (pose.transform_point(x) - y).norm() < self.config.inlier_threshold_m {
                inlier_mass += w;
                inliers += 1;
            }
        }
        let fraction = if total > 0.0 {
            inlier_mass / total
        } else {
            0.0
        };
        (pose, fraction * (inliers as f64 / 30.0).min(1.0), fraction)
    }

    /// Registers a sequence: every pair `(k, k + 1)` (and `(k, k + 2)` where present)
    /// pairwise, then transformation synchronization weighted by the pose confidences.
    /// Returns camera-to-world poses with frame 0 at the identity; needs two frames or more.
    /// The same as [`register_frames`] over frames already in memory.
    pub fn register_sequence(&self, frames: &[RgbdFrame]) -> Result<Vec<Se3>, TrainerError> {
        register_frames(self, frames.len(), |k| Ok(frames[k].clone()), |_| {})
            .map(|result| result.poses)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use anchorreg_matching::hard_match::{HardMatchOptions, from_plan};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn mutual_best_equals_the_matching_crates_mutual_hard_matches() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for (m, n) in [(1, 1), (3, 5), (17, 9), (40, 40), (0, 4), (4, 0)] {
            // Augmented plan with a dustbin row and column that must not take part; a few
            // duplicated values exercise the first-index tie rule.
            let mut plan: Vec<f32> = (0..(m + 1) * (n + 1))
                .map(|_| rng.random_range(0.0..1.0f32))
                .collect();
            plan[0] = plan[1.min(n)];
            let inner: Vec<f64> = (0..m)
                .flat_map(|i| (0..n).map(move |j| (i, j)))
                .map(|(i, j)| f64::from(plan[i * (n + 1) + j]))
                .collect();
            for threshold in [0.0, 0.5] {
                let options = HardMatchOptions {
                    threshold,
                    mutual: true,
                    slack: false,
                    top_k: None,
                };
                let mut expected: Vec<(usize, usize)> = from_plan(&inner, m, n, &options)
                    .unwrap()
                    .iter()
                    .map(|h| (h.row, h.col))
                    .collect();
                expected.sort_unstable();
                let got: Vec<(usize, usize)> = mutual_best(&plan, m, n, threshold)
                    .iter()
                    .map(|&(i, j, _)| (i, j))
                    .collect();
                assert_eq!(got, expected, "{m} x {n}, threshold {threshold}");
            }
        }
    }
}
