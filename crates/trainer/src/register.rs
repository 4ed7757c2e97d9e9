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
//! 5. the pose by weighted Kabsch only (no RANSAC).
//!
//! The pose confidence is the inlier mass of the final Kabsch, `sum_k c_k [e_k < tau] /
//! sum_k c_k` with residuals `e_k = |T x_k - y_k|` and `tau = inlier_threshold_m`, times
//! `min(1, n_inliers / 30)` so a pose carried by a handful of points is not trusted.
//!
//! Relative poses follow the workspace convention: `T_ij` maps camera-`i` points into
//! camera `j`.

use std::path::Path;
use std::time::Instant;

use anchorreg_geometry::Se3;
use anchorreg_geometry::kabsch::kabsch;
use anchorreg_geometry::sync::{PairwisePose, SyncOptions, synchronize};
use anchorreg_matching::hard_match::{HardMatchOptions, from_plan};
use anchorreg_matching::refine::{RefineProblem, soft_argmax};
use anchorreg_matching::sinkhorn::{SinkhornOptions, SinkhornProblem, sinkhorn};
use anchorreg_network::{AnchorGeometry, FeatureNetwork};
use anchorreg_rgbd::preprocess::center_square;
use anchorreg_rgbd::{Clip, RgbdFrame};
use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::TrainerError;
use crate::pipeline::clip::{PointGrid, PreparedClip};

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
}

impl Default for RegistrarConfig {
    fn default() -> Self {
        Self {
            image_size: 128,
            max_depth: 6.0,
            coarse_iterations: 50,
            match_threshold: 0.0,
            max_matches: 400,
            max_embedding_anchors: 64,
            window: 5,
            min_confidence: 0.0,
            inlier_threshold_m: 0.05,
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

impl Registrar {
    /// A registrar over a network.
    pub fn new(net: FeatureNetwork, config: RegistrarConfig) -> Self {
        Self { net, config }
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
        let size = descriptors.size();
        let flat = descriptors.view([size[0], size[1], -1]);
        let scores = host(&(flat.get(0).transpose(0, 1).matmul(&flat.get(1)) / temperature))?;
        let (qi, qj) = (&prepared.quarter[0], &prepared.quarter[1]);
        let (m, n) = (qi.points.len(), qj.points.len());
        let problem =
            SinkhornProblem::new(&scores, m, n, scalars.coarse_dustbin().double_value(&[]));
        let plan = sinkhorn(
            &problem,
            &SinkhornOptions::to_tolerance(1e-6, cfg.coarse_iterations),
        )
        .map_err(|e| TrainerError::Kernel {
            op: "coarse sinkhorn".into(),
            reason: e.to_string(),
        })?;
        // Mutual best matches of the inner block: the dustbins take no part in the maxima
        // (as in SuperGlue), so a diffuse plan still yields its strongest matches.
        let options = HardMatchOptions {
            threshold: cfg.match_threshold,
            mutual: true,
            slack: false,
            top_k: None,
        };
        let mut matches: Vec<(usize, usize, f64)> = from_plan(&plan.inner_plan(), m, n, &options)
            .map_err(|e| TrainerError::Kernel {
                op: "coarse matches".into(),
                reason: e.to_string(),
            })?
            .into_iter()
            .filter(|h| qi.valid[h.row] && qj.valid[h.col])
            .map(|h| (h.row, h.col, h.confidence))
            .collect();
        matches.sort_by(|a, b| b.2.total_cmp(&a.2));
        matches.truncate(cfg.max_matches);
        times.coarse = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let (hi, hj) = (&prepared.half[0], &prepared.half[1]);
        let correspondences = if matches.is_empty() {
            Vec::new()
        } else {
            self.refine_matches(
                &prepared,
                &backbone.features,
                &matches,
                temperature,
                hi,
                hj,
                source,
                target,
            )?
        };
        times.fine = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let kept: Vec<Correspondence> = correspondences
            .into_iter()
            .filter(|c| c.confidence >= cfg.min_confidence)
            .collect();
        let (pose, confidence, inlier_fraction) = self.pose(&kept);
        times.pose = clock.elapsed().as_secs_f64();
        Ok(Registration {
            t_ij: Se3Json::from(&pose),
            correspondences: kept,
            confidence,
            inlier_fraction,
            times,
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn refine_matches(
        &self,
        prepared: &PreparedClip,
        features: &Tensor,
        matches: &[(usize, usize, f64)],
        temperature: f64,
        hi: &PointGrid,
        hj: &PointGrid,
        source: &RgbdFrame,
        target: &RgbdFrame,
    ) -> Result<Vec<Correspondence>, TrainerError> {
        let cfg = &self.config;
        let (qi, qj) = (&prepared.quarter[0], &prepared.quarter[1]);
        let fine_pixel =
            |grid: &PointGrid, cell: usize| (2 * (cell % grid.width), 2 * (cell / grid.width));
        let fine = if self.net.attention().uses_distance_embedding() {
            let k = matches.len().min(cfg.max_embedding_anchors);
            let mut points = Vec::with_capacity(2 * k * 3);
            for frame in 0..2 {
                for &(r, s, _) in &matches[..k] {
                    let p = if frame == 0 {
                        qi.points[r]
                    } else {
                        qj.points[s]
                    };
                    points.extend(p.map(|c| c as f32));
                }
            }
            let anchors = Tensor::from_slice(&points).view([2, k as i64, 3]);
            let geometry = AnchorGeometry {
                points: &prepared.half_points,
                point_valid: Some(&prepared.half_valid),
                anchors: &anchors,
                anchor_valid: None,
            };
            self.net.refine(features, Some(&geometry))?
        } else {
            self.net.refine(features, None)?
        };
        let fine = self.net.fine_descriptors(&fine)?;
        let d = fine.size()[1] as usize;
        let maps: Vec<Vec<f64>> = (0..2)
            .map(|f| host(&fine.get(f).view([d as i64, -1]).transpose(0, 1)))
            .collect::<Result<_, _>>()?;
        let half = (cfg.window / 2) as i64;
        let mut out = Vec::with_capacity(matches.len());
        for &(r, s, mass) in matches {
            let (ur, vr) = fine_pixel(qi, r);
            let (us, vs) = fine_pixel(qj, s);
            let centre_index = vr * hi.width + ur;
            if !hi.valid[centre_index] {
                continue;
            }
            let mut window = Vec::new();
            let mut coords = Vec::new();
            let mut valid = Vec::new();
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
                    window.extend_from_slice(&maps[1][index * d..(index + 1) * d]);
                    coords.push([cu as f64, cv as f64]);
                    valid.push(inside && hj.valid[index]);
                }
            }
            if !valid.iter().any(|v| *v) {
                continue;
            }
            let problem = RefineProblem {
                centre: &maps[0][centre_index * d..(centre_index + 1) * d],
                window: &window,
                coords: &coords,
                valid: Some(&valid),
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
                source_point: hi.points[centre_index],
                target_point: [y.x, y.y, y.z],
                confidence: (mass * refined.sharpness).clamp(0.0, 1.0),
            });
        }
        out.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
        Ok(out)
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
        let pose = solution.pose;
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
    /// Returns camera-to-world poses with frame 0 at the identity.
    pub fn register_sequence(&self, frames: &[RgbdFrame]) -> Result<Vec<Se3>, TrainerError> {
        let mut edges = Vec::new();
        for i in 0..frames.len() {
            for j in (i + 1)..(i + 3).min(frames.len()) {
                let r = self.register(&frames[i], &frames[j])?;
                let confidence = if j == i + 1 {
                    r.confidence.max(1e-3)
                } else {
                    r.confidence
                };
                edges.push(PairwisePose {
                    i,
                    j,
                    t_ij: r.t_ij.to_se3()?,
                    confidence,
                });
            }
        }
        synchronize(frames.len(), &edges, &SyncOptions::default())
            .map(|s| s.poses)
            .map_err(|e| TrainerError::Kernel {
                op: "synchronization".into(),
                reason: e.to_string(),
            })
    }
}
