//! A small Levenberg-Marquardt solver on nalgebra for refining anchor 3D points by
//! reprojection error.
//!
//! Conventions: `poses_cw[i]` maps **world points into camera `i`** (`x_i = T_cw_i X`,
//! the inverse of the workspace's camera-to-world `T_wc_i`). For each anchor `a` observed
//! at pixels `u_ia` in frames `i`, [`refine_anchor_points`] minimizes
//!
//! `E_a(X_a) = sum_i rho(|pi(K_i, T_cw_i X_a) - u_ia|^2)`
//!
//! with a robust `rho` ([`RobustLoss`]: Huber or Cauchy) by iteratively reweighted
//! least squares: each iteration weighs the residuals by `rho'(s)` and takes a damped
//! Gauss-Newton step `(H + lambda diag(H)) d = -g` with `H = sum w J^T J`,
//! `g = sum w J^T r`, `J = d pi / d p * R_cw_i`. A step is accepted when the robust cost
//! decreases (then `lambda /= 10`), otherwise `lambda *= 10` and the step is retried.
//! Poses are held fixed, so every anchor is an independent 3x3 problem (solved in
//! parallel). Points are initialized from depth back-projection ([`anchor_from_depth`]).
//! [`refine_anchors_and_poses`] optionally refines the poses too (bundle adjustment with a
//! Schur complement on the points; see `joint.rs`).
//!
//! Typed errors: an anchor with fewer than `min_observations` observations, an
//! observation of a frame that does not exist, non-finite input, or an initial point
//! behind (or closer than `min_depth` to) a camera that observes it.

mod joint;
mod robust;

pub use joint::{JointRefinement, refine_anchors_and_poses};
pub use robust::RobustLoss;

use nalgebra::{Matrix3, Point2, Point3, Vector3};
use rayon::prelude::*;

use crate::{GeometryError, PinholeCamera, Se3};

/// One observation of an anchor: the frame and the pixel it was seen at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// Index into the frame lists (`cameras`, `poses_cw`).
    pub frame: usize,
    /// The observed pixel.
    pub pixel: Point2<f64>,
}

/// Settings of [`refine_anchor_points`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmOptions {
    /// The robust loss. Default Huber with `delta = 2` px.
    pub robust: RobustLoss,
    /// Iteration cap per anchor. Default 50.
    pub max_iterations: usize,
    /// Initial damping. Default `1e-3`.
    pub initial_lambda: f64,
    /// Stop when the step is below `step_tolerance * (|X| + step_tolerance)`. Default `1e-10`.
    pub step_tolerance: f64,
    /// Stop when the relative cost decrease is below this. Default `1e-12`.
    pub cost_tolerance: f64,
    /// Anchors need at least this many observations. Default 2 (one ray leaves the depth
    /// undetermined).
    pub min_observations: usize,
    /// Points closer than this to a camera (metres along its axis) are rejected. Default `1e-6`.
    pub min_depth: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        Self {
            robust: RobustLoss::Huber { delta: 2.0 },
            max_iterations: 50,
            initial_lambda: 1e-3,
            step_tolerance: 1e-10,
            cost_tolerance: 1e-12,
            min_observations: 2,
            min_depth: 1e-6,
        }
    }
}

/// What happened to one anchor.
#[derive(Debug, Clone, PartialEq)]
pub struct AnchorReport {
    /// The refined point (world frame).
    pub point: Point3<f64>,
    /// Robust cost `sum rho(s)` at the initial point (px^2).
    pub initial_cost: f64,
    /// Robust cost at the final point (px^2).
    pub final_cost: f64,
    /// Final pixel residual norms `|pi(K_i, T_cw_i X) - u_ia|`, one per observation.
    pub residuals: Vec<f64>,
    /// Final IRLS weights `rho'(s)`, one per observation (small for outliers).
    pub weights: Vec<f64>,
    /// Accepted iterations.
    pub iterations: usize,
    /// Whether a stopping criterion (small step, small cost decrease, zero gradient, or no
    /// further decrease possible) was met before `max_iterations`.
    pub converged: bool,
}

/// The result of [`refine_anchor_points`].
#[derive(Debug, Clone, PartialEq)]
pub struct Refinement {
    /// One report per anchor, in input order.
    pub anchors: Vec<AnchorReport>,
    /// How many anchors converged.
    pub converged: usize,
    /// Sum of the initial robust costs.
    pub initial_cost: f64,
    /// Sum of the final robust costs.
    pub final_cost: f64,
}

impl Refinement {
    /// The refined points, in input order.
    pub fn points(&self) -> Vec<Point3<f64>> {
        self.anchors.iter().map(|a| a.point).collect()
    }
}

/// The world point of pixel `(u, v)` at depth `z` in a camera with world-to-camera pose
/// `T_cw`: `T_cw^-1 backproject(u, v, z)`. Rejects non-positive or non-finite depth.
pub fn anchor_from_depth(
    camera: &PinholeCamera,
    pose_cw: &Se3,
    pixel: &Point2<f64>,
    depth: f64,
) -> Result<Point3<f64>, GeometryError> {
    if !(depth.is_finite() && depth > 0.0) {
        return Err(GeometryError::InvalidValue {
            what: "anchor depth",
            value: depth,
            reason: "must be finite and positive",
        });
    }
    if !(pixel.x.is_finite() && pixel.y.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "anchor pixel",
        });
    }
    Ok(pose_cw
        .inverse()
        .transform_point(&camera.backproject(pixel.x, pixel.y, depth)))
}

struct Frames<'a> {
    cameras: &'a [PinholeCamera],
    poses_cw: &'a [Se3],
}

impl Frames<'_> {
    /// Residual `pi(K, T X) - u`, its Jacobian with respect to `X`, or `None` when the
    /// point is closer than `min_depth`.
    fn residual(
        &self,
        obs: &Observation,
        x: &Point3<f64>,
        min_depth: f64,
    ) -> Option<(nalgebra::Vector2<f64>, nalgebra::Matrix2x3<f64>)> {
        let pose = &self.poses_cw[obs.frame];
        let p = pose.transform_point(x);
        if p.z < min_depth {
            return None;
        }
        let (uv, j) = self.cameras[obs.frame].project_with_jacobian(&p)?;
        Some((uv - obs.pixel, j * pose.rotation.matrix()))
    }

    fn cost(&self, obs: &[Observation], x: &Point3<f64>, o: &LmOptions) -> Option<f64> {
        let mut c = 0.0;
        for ob in obs {
            let (r, _) = self.residual(ob, x, o.min_depth)?;
            c += o.robust.rho(r.norm_squared());
        }
        Some(c)
    }
}

fn validate(
    frames: &Frames<'_>,
    initial: &[Point3<f64>],
    observations: &[Vec<Observation>],
    options: &LmOptions,
) -> Result<(), GeometryError> {
    if frames.poses_cw.len() != frames.cameras.len() {
        return Err(GeometryError::LengthMismatch {
            what: "poses_cw",
            expected: frames.cameras.len(),
            found: frames.poses_cw.len(),
        });
    }
    if observations.len() != initial.len() {
        return Err(GeometryError::LengthMismatch {
            what: "anchor observation lists",
            expected: initial.len(),
            found: observations.len(),
        });
    }
    if !options.robust.is_valid() {
        return Err(GeometryError::InvalidValue {
            what: "robust loss parameter",
            value: match options.robust {
                RobustLoss::Huber { delta } => delta,
                RobustLoss::Cauchy { scale } => scale,
                RobustLoss::Squared => 0.0,
            },
            reason: "must be finite and positive",
        });
    }
    if let Some(k) = frames.poses_cw.iter().position(|p| {
        !(p.rotation.matrix().iter().all(|v| v.is_finite())
            && p.translation.iter().all(|v| v.is_finite()))
    }) {
        return Err(GeometryError::NonFiniteAt {
            what: "poses_cw",
            index: k,
        });
    }
    for (a, (x, obs)) in initial.iter().zip(observations).enumerate() {
        if !x.coords.iter().all(|v| v.is_finite()) {
            return Err(GeometryError::NonFiniteAt {
                what: "initial anchor points",
                index: a,
            });
        }
        let needed = options.min_observations.max(1);
        if obs.len() < needed {
            return Err(GeometryError::TooFewObservations {
                anchor: a,
                found: obs.len(),
                needed,
            });
        }
        for ob in obs {
            if ob.frame >= frames.cameras.len() {
                return Err(GeometryError::InvalidValue {
                    what: "observation frame index",
                    value: ob.frame as f64,
                    reason: "no such frame",
                });
            }
            if !(ob.pixel.x.is_finite() && ob.pixel.y.is_finite()) {
                return Err(GeometryError::NonFiniteAt {
                    what: "observation pixels of anchor",
                    index: a,
                });
            }
            let depth = frames.poses_cw[ob.frame].transform_point(x).z;
            if depth < options.min_depth {
                return Err(GeometryError::BehindCamera {
                    what: "initial anchor point",
                    index: a,
                    depth,
                });
            }
        }
    }
    Ok(())
}

fn refine_one(
    frames: &Frames<'_>,
    x0: Point3<f64>,
    obs: &[Observation],
    o: &LmOptions,
) -> AnchorReport {
    let mut x = x0;
    // Validation guarantees the initial point is in front of every observing camera.
    let initial_cost = frames.cost(obs, &x, o).unwrap_or(f64::INFINITY);
    let mut cost = initial_cost;
    let mut lambda = o.initial_lambda;
    let mut iterations = 0;
    let mut converged = false;
    'outer: while iterations < o.max_iterations {
        let mut h = Matrix3::zeros();
        let mut g = Vector3::zeros();
        for ob in obs {
            if let Some((r, j)) = frames.residual(ob, &x, o.min_depth) {
                let w = o.robust.weight(r.norm_squared());
                h += w * j.transpose() * j;
                g += w * j.transpose() * r;
            }
        }
        if g.amax() <= f64::EPSILON * (1.0 + cost) {
            converged = true;
            break;
        }
        loop {
            let mut damped = h;
            for k in 0..3 {
                damped[(k, k)] += lambda * h[(k, k)].max(1e-12);
            }
            let step = damped.cholesky().map(|c| c.solve(&-g));
            if let Some(step) = step.filter(|s| s.iter().all(|v| v.is_finite())) {
                let candidate = x + step;
                if let Some(c) = frames.cost(obs, &candidate, o)
                    && c < cost
                {
                    let decrease = cost - c;
                    x = candidate;
                    cost = c;
                    iterations += 1;
                    lambda = (lambda * 0.1).max(1e-12);
                    if step.norm() <= o.step_tolerance * (x.coords.norm() + o.step_tolerance)
                        || decrease <= o.cost_tolerance * cost.max(f64::MIN_POSITIVE)
                    {
                        converged = true;
                        break 'outer;
                    }
                    continue 'outer;
                }
            }
            lambda *= 10.0;
            if lambda > 1e12 {
                // No decrease even for tiny steps: a (numerical) minimum.
                converged = true;
                break 'outer;
            }
        }
    }
    let mut residuals = Vec::with_capacity(obs.len());
    let mut weights = Vec::with_capacity(obs.len());
    for ob in obs {
        let s = frames
            .residual(ob, &x, o.min_depth)
            .map_or(f64::INFINITY, |(r, _)| r.norm_squared());
        residuals.push(s.sqrt());
        weights.push(o.robust.weight(s));
    }
    AnchorReport {
        point: x,
        initial_cost,
        final_cost: cost,
        residuals,
        weights,
        iterations,
        converged,
    }
}

/// Refines anchor points (world frame) by robust reprojection error with the poses held
/// fixed. `cameras[i]` and `poses_cw[i]` (world-to-camera) describe frame `i`;
/// `observations[a]` lists where anchor `a` was seen; `initial[a]` is its starting point
/// (e.g. from [`anchor_from_depth`]). See the [module docs](crate::lm).
pub fn refine_anchor_points(
    cameras: &[PinholeCamera],
    poses_cw: &[Se3],
    initial: &[Point3<f64>],
    observations: &[Vec<Observation>],
    options: &LmOptions,
) -> Result<Refinement, GeometryError> {
    let frames = Frames { cameras, poses_cw };
    validate(&frames, initial, observations, options)?;
    let anchors: Vec<AnchorReport> = initial
        .par_iter()
        .zip(observations.par_iter())
        .map(|(x, obs)| refine_one(&frames, *x, obs, options))
        .collect();
    Ok(Refinement {
        converged: anchors.iter().filter(|a| a.converged).count(),
        initial_cost: anchors.iter().map(|a| a.initial_cost).sum(),
        final_cost: anchors.iter().map(|a| a.final_cost).sum(),
        anchors,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Twist;
    use crate::numdiff::gradient;
    use approx::assert_relative_eq;

    #[test]
    fn normal_equation_gradient_is_half_the_robust_cost_gradient() {
        let cams = vec![PinholeCamera::new(500.0, 500.0, 320.0, 240.0, 640, 480).unwrap(); 3];
        let poses: Vec<Se3> = (0..3)
            .map(|i| {
                Se3::exp(&Twist::new(
                    0.2 * i as f64,
                    -0.1,
                    0.05,
                    0.02,
                    0.1 * i as f64,
                    0.0,
                ))
            })
            .collect();
        let frames = Frames {
            cameras: &cams,
            poses_cw: &poses,
        };
        let obs: Vec<Observation> = (0..3)
            .map(|i| Observation {
                frame: i,
                pixel: Point2::new(300.0 + 7.0 * i as f64, 250.0 - 30.0 * i as f64),
            })
            .collect();
        let x = Point3::new(0.1, 0.2, 3.0);
        for robust in [
            RobustLoss::Squared,
            RobustLoss::Huber { delta: 2.0 },
            RobustLoss::Cauchy { scale: 5.0 },
        ] {
            let o = LmOptions {
                robust,
                ..LmOptions::default()
            };
            let mut g = Vector3::zeros();
            for ob in &obs {
                let (r, j) = frames.residual(ob, &x, o.min_depth).unwrap();
                g += o.robust.weight(r.norm_squared()) * j.transpose() * r;
            }
            let fd = gradient(
                |p| {
                    frames
                        .cost(&obs, &Point3::new(p[0], p[1], p[2]), &o)
                        .unwrap()
                },
                x.coords.as_slice(),
                1e-6,
            );
            for k in 0..3 {
                assert_relative_eq!(2.0 * g[k], fd[k], max_relative = 1e-6);
            }
        }
    }
}
