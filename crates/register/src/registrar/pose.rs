//! The pose (paper, Test Time, step 5): weighted Kabsch of the correspondences, re-weighted
//! by the Cauchy weights of their residuals, and its confidence; beyond the paper, the
//! optional training-time inner iterations from that pose.

use anchorreg_geometry::Se3;
use anchorreg_geometry::kabsch::kabsch;
use anchorreg_network::FeatureNetwork;
use nalgebra::{Point2, Point3};
use tch::Tensor;

use super::{Correspondence, Registrar, RegistrationStatus};
use crate::RegisterError;
use crate::bridge::Tape;
use crate::pipeline::anchors::Anchors;
use crate::pipeline::clip::{PointGrid, PreparedClip};
use crate::pipeline::inner::{PixelSettings, WindowDescriptors, match_pair, to_se3, update_pose};

/// Fine Sinkhorn iterations of the optional inner iterations: those of the CPU preset the
/// default model was trained with.
pub const INNER_SINKHORN_ITERATIONS: usize = 20;
/// Scale (px) of the Sampson error in the geometric cost of the inner iterations (the
/// training configuration's `geometric_scale_px`).
pub const INNER_GEOMETRIC_SCALE_PX: f64 = 2.0;
/// The pose of the correspondences, with its confidence and how it was reached.
pub(super) struct PoseEstimate {
    pub(super) pose: Se3,
    pub(super) confidence: f64,
    pub(super) inlier_fraction: f64,
    pub(super) status: RegistrationStatus,
}

impl Registrar {
    /// Beyond the paper: the training-time inner iterations on the pair, started from the
    /// paper's pose `t_ij`. The anchor matches play the role of the anchors (their cell
    /// centres on the 1/2-resolution grid and their depth points); each iteration builds the
    /// `w x w` window problems around them with the spatial-coherence and geometric costs
    /// under the current pose, solves them with Sinkhorn, and updates the pose by weighted
    /// Kabsch and the GRU step ([`match_pair`], [`update_pose`]). With two frames the
    /// synchronization step is the identity. Stops early (keeping the last pose, and saying
    /// why) where a step yields no window or a non-finite pose.
    pub(super) fn inner_iterations(
        &self,
        net: &FeatureNetwork,
        prepared: &PreparedClip,
        fine: &Tensor,
        matches: &[(usize, usize, f64)],
        t_ij: Se3,
    ) -> Result<(Se3, Option<String>), RegisterError> {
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
            window: self.config.window,
            iterations: INNER_SINKHORN_ITERATIONS,
            spatial_coherence: true,
            geometric_cost: true,
            geometric_scale_px: INNER_GEOMETRIC_SCALE_PX,
        };
        let gru = net.pose_gru();
        let mut hidden = gru.initial_hidden(1);
        let mut tape = Tape::new();
        let mut current = t_ij;
        let windows = WindowDescriptors::every_pixel(fine);
        for iteration in 0..self.config.inner_iterations {
            let stopped = |why: &str| {
                format!(
                    "inner iteration {} of {}: {why}; the pose of the iteration before is kept",
                    iteration + 1,
                    self.config.inner_iterations
                )
            };
            let Some(pair) = match_pair(
                &mut tape,
                &windows,
                &anchors,
                &prepared.half,
                0,
                1,
                &current,
                &settings,
            )?
            else {
                return Ok((current, Some(stopped("no window with depth"))));
            };
            let Some((r, t)) = update_pose(
                &mut tape,
                gru,
                &mut hidden,
                &pair,
                &current,
                true,
                self.config.pose_update,
            )?
            else {
                return Ok((current, Some(stopped("the weighted Kabsch found no pose"))));
            };
            match to_se3(&r, &t) {
                Ok(pose) if pose.translation.iter().all(|v| v.is_finite()) => current = pose,
                _ => return Ok((current, Some(stopped("a non-finite pose")))),
            }
        }
        Ok((current, None))
    }

    /// Weighted Kabsch and the pose confidence; the identity with zero confidence and
    /// [`RegistrationStatus::Failed`] where the correspondences cannot fix a pose.
    pub(super) fn pose(&self, correspondences: &[Correspondence]) -> PoseEstimate {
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
        let solution = match kabsch(&src, &dst, &weights) {
            Ok(solution) => solution,
            Err(e) => {
                return PoseEstimate {
                    pose: Se3::identity(),
                    confidence: 0.0,
                    inlier_fraction: 0.0,
                    status: RegistrationStatus::Failed {
                        reason: format!(
                            "weighted Kabsch on {} correspondences: {e}",
                            correspondences.len()
                        ),
                    },
                };
            }
        };
        let mut status = RegistrationStatus::Ok;
        let mut pose = solution.pose;
        let tau = self.config.inlier_threshold_m.max(1e-6);
        for round in 0..self.config.robust_iterations {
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
                Err(e) => {
                    status = RegistrationStatus::Degenerate {
                        reason: format!(
                            "robust re-weighting {}: {e}; the previous pose is kept",
                            round + 1
                        ),
                    };
                    break;
                }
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
        PoseEstimate {
            pose,
            confidence: fraction * (inliers as f64 / 30.0).min(1.0),
            inlier_fraction: fraction,
            status,
        }
    }
}
