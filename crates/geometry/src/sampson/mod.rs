//! The paper's geometric cost `gamma_ij(r, s)`: the Sampson error of 2D correspondences
//! under a relative pose, with a reprojection fallback for (nearly) pure rotations.
//!
//! For a pixel `u_r` of frame `i`, a pixel `u_s` of frame `j` (homogeneous, `(u, v, 1)`),
//! the relative pose `T_ij = (R, t)` mapping camera-`i` points into camera `j`, and
//! intrinsics `K_i`, `K_j`:
//!
//! `F = K_j^-T [t]_x R K_i^-1 / |K_j^-T [t]_x R K_i^-1|_F` (unit Frobenius norm),
//!
//! `e = (u_s^T F u_r)^2 / ((F u_r)_1^2 + (F u_r)_2^2 + (F^T u_s)_1^2 + (F^T u_s)_2^2)`,
//!
//! a first-order approximation of the squared pixel distance to the nearest pair that
//! satisfies the epipolar constraint (so it is in px^2). `e` is invariant to the scale of
//! `F`; the normalization only keeps the numbers well scaled. Where the denominator
//! vanishes (both pixels at epipoles) the error is defined as 0.
//!
//! When `|t| < min_baseline` ([`SampsonOptions`], default 1 mm) the epipolar geometry is
//! undefined (`F -> 0`), and the cost is instead the squared reprojection error
//! `|pi(K_j, R x_r + t) - u_s|^2` of the camera-`i` point `x_r` (the back-projection of
//! `u_r` with its depth), also in px^2. Callers therefore pass the points `x_r` whenever
//! they have depth; without them a small baseline is a typed error. In the reprojection
//! branch depths below `min_depth` are clamped (the depth then gets no gradient).
//!
//! [`geometric_cost_vjp`] is the backward pass, producing the pose gradient as a
//! [`PoseGrad`](crate::PoseGrad) (`dL/dR`, `dL/dt`, like Kabsch) and the gradients for the
//! pixels and points; see `vjp.rs`.
//!
//! ```
//! # use anchorreg_geometry::sampson::{geometric_cost, CostKind, SampsonOptions};
//! # use anchorreg_geometry::{PinholeCamera, Se3, Twist};
//! # use approx::assert_relative_eq;
//! # use nalgebra::Point3;
//! let cam = PinholeCamera::new(525.0, 525.0, 319.5, 239.5, 640, 480).unwrap();
//! let t_ij = Se3::exp(&Twist::new(0.2, 0.0, 0.05, 0.0, 0.1, 0.0));
//! let x_r = [Point3::new(0.1, -0.2, 2.0), Point3::new(-0.4, 0.3, 3.0)];
//! let u_r: Vec<_> = x_r.iter().map(|p| cam.project(p).unwrap()).collect();
//! let mut u_s: Vec<_> = x_r
//!     .iter()
//!     .map(|p| cam.project(&t_ij.transform_point(p)).unwrap())
//!     .collect();
//! u_s[1].y += 2.0; // move the second match off its epipolar line
//! let opts = SampsonOptions::default();
//! let cost = geometric_cost(&t_ij, &cam, &cam, &u_r, &u_s, None, &opts).unwrap();
//! assert_eq!(cost.kind, CostKind::Sampson);
//! assert_relative_eq!(cost.errors[0], 0.0, epsilon = 1e-12);
//! assert!(cost.errors[1] > 0.0 && cost.errors[1] <= 4.0 + 1e-9);
//! ```

mod vjp;

use nalgebra::{Matrix3, Point2, Point3, Vector3};

use crate::so3::hat;
use crate::{GeometryError, PinholeCamera, Se3};

pub use vjp::{GeometricCostGrad, geometric_cost_matrix_vjp, geometric_cost_vjp};

/// Denominators of the Sampson error below this count as zero.
const DENOMINATOR_EPS: f64 = 1e-24;

/// Thresholds of [`geometric_cost`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampsonOptions {
    /// Baselines `|t|` (metres) below this use the reprojection error. Default `1e-3`.
    pub min_baseline: f64,
    /// Depth clamp (metres) of the reprojection branch. Default `1e-6`.
    pub min_depth: f64,
}

impl Default for SampsonOptions {
    fn default() -> Self {
        Self {
            min_baseline: 1e-3,
            min_depth: 1e-6,
        }
    }
}

/// Which cost [`geometric_cost`] evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CostKind {
    /// The Sampson error of the unit-norm fundamental matrix.
    Sampson,
    /// The squared reprojection error of `x_r` into frame `j` (small baseline).
    Reprojection,
}

/// Per-correspondence geometric costs (px^2) and the branch that produced them.
#[derive(Debug, Clone, PartialEq)]
pub struct GeometricCost {
    /// Which cost was evaluated.
    pub kind: CostKind,
    /// One cost per correspondence.
    pub errors: Vec<f64>,
}

/// The unnormalized fundamental matrix `F_0 = K_j^-T [t]_x R K_i^-1` of the relative
/// pose `T_ij` (camera `i` to camera `j`): `u_s^T F_0 u_r = 0` for exact matches.
pub fn fundamental_matrix(
    t_ij: &Se3,
    cam_i: &PinholeCamera,
    cam_j: &PinholeCamera,
) -> Matrix3<f64> {
    cam_j.k_inverse().transpose()
        * hat(&t_ij.translation)
        * t_ij.rotation.matrix()
        * cam_i.k_inverse()
}

/// The Sampson error of one correspondence under a fundamental matrix `F` (any scale).
pub fn sampson_error(f: &Matrix3<f64>, u_r: &Point2<f64>, u_s: &Point2<f64>) -> f64 {
    let ur = Vector3::new(u_r.x, u_r.y, 1.0);
    let us = Vector3::new(u_s.x, u_s.y, 1.0);
    let a = f * ur;
    let b = f.transpose() * us;
    let n = us.dot(&a);
    let d = a.x * a.x + a.y * a.y + b.x * b.x + b.y * b.y;
    if d > DENOMINATOR_EPS { n * n / d } else { 0.0 }
}

/// The signed Sampson distance `u_s^T F u_r / sqrt((F u_r)_1^2 + (F u_r)_2^2 +
/// (F^T u_s)_1^2 + (F^T u_s)_2^2)` in pixels (the square root of [`sampson_error`] with
/// its sign, for Gauss-Newton); `None` at an epipole (vanishing denominator).
pub fn sampson_distance(f: &Matrix3<f64>, u_r: &Point2<f64>, u_s: &Point2<f64>) -> Option<f64> {
    let (ur, us) = (u_r.to_homogeneous(), u_s.to_homogeneous());
    let (a, b) = (f * ur, f.transpose() * us);
    let d = a.x * a.x + a.y * a.y + b.x * b.x + b.y * b.y;
    (d > DENOMINATOR_EPS).then(|| us.dot(&a) / d.sqrt())
}

/// The squared reprojection error `|pi(K_j, T_ij x_r) - u_s|^2` with the depth clamped to
/// `min_depth`.
pub fn reprojection_error(
    t_ij: &Se3,
    cam_j: &PinholeCamera,
    x_r: &Point3<f64>,
    u_s: &Point2<f64>,
    min_depth: f64,
) -> f64 {
    let p = t_ij.transform_point(x_r);
    let z = p.z.max(min_depth);
    let du = cam_j.fx * p.x / z + cam_j.cx - u_s.x;
    let dv = cam_j.fy * p.y / z + cam_j.cy - u_s.y;
    du * du + dv * dv
}

pub(crate) fn validate(
    t_ij: &Se3,
    u_r: &[Point2<f64>],
    u_s: &[Point2<f64>],
    x_r: Option<&[Point3<f64>]>,
    options: &SampsonOptions,
) -> Result<CostKind, GeometryError> {
    if u_s.len() != u_r.len() {
        return Err(GeometryError::LengthMismatch {
            what: "pixels u_s",
            expected: u_r.len(),
            found: u_s.len(),
        });
    }
    if let Some(x) = x_r
        && x.len() != u_r.len()
    {
        return Err(GeometryError::LengthMismatch {
            what: "points x_r",
            expected: u_r.len(),
            found: x.len(),
        });
    }
    if !(t_ij.rotation.matrix().iter().all(|v| v.is_finite())
        && t_ij.translation.iter().all(|v| v.is_finite()))
    {
        return Err(GeometryError::NonFinite {
            what: "relative pose T_ij",
        });
    }
    for (what, pts) in [("pixels u_r", u_r), ("pixels u_s", u_s)] {
        if let Some(k) = pts
            .iter()
            .position(|p| !(p.x.is_finite() && p.y.is_finite()))
        {
            return Err(GeometryError::NonFiniteAt { what, index: k });
        }
    }
    if let Some(x) = x_r
        && let Some(k) = x
            .iter()
            .position(|p| !p.coords.iter().all(|c| c.is_finite()))
    {
        return Err(GeometryError::NonFiniteAt {
            what: "points x_r",
            index: k,
        });
    }
    let baseline = t_ij.translation.norm();
    if baseline >= options.min_baseline {
        return Ok(CostKind::Sampson);
    }
    if x_r.is_none() {
        return Err(GeometryError::InvalidValue {
            what: "baseline |t| (m)",
            value: baseline,
            reason: "below min_baseline and no points x_r given for the reprojection fallback",
        });
    }
    Ok(CostKind::Reprojection)
}

/// The geometric cost of each correspondence `(u_r[k], u_s[k])` under the relative pose
/// `T_ij` (camera `i` to camera `j`): the Sampson error, or the reprojection error of
/// `x_r[k]` (camera-`i` points) when the baseline is below `min_baseline`. See the
/// [module docs](crate::sampson).
pub fn geometric_cost(
    t_ij: &Se3,
    cam_i: &PinholeCamera,
    cam_j: &PinholeCamera,
    u_r: &[Point2<f64>],
    u_s: &[Point2<f64>],
    x_r: Option<&[Point3<f64>]>,
    options: &SampsonOptions,
) -> Result<GeometricCost, GeometryError> {
    let kind = validate(t_ij, u_r, u_s, x_r, options)?;
    let errors = match (kind, x_r) {
        (CostKind::Reprojection, Some(x)) => x
            .iter()
            .zip(u_s)
            .map(|(x, us)| reprojection_error(t_ij, cam_j, x, us, options.min_depth))
            .collect(),
        _ => {
            let f0 = fundamental_matrix(t_ij, cam_i, cam_j);
            let f = f0 / f0.norm();
            u_r.iter()
                .zip(u_s)
                .map(|(ur, us)| sampson_error(&f, ur, us))
                .collect()
        }
    };
    Ok(GeometricCost { kind, errors })
}

/// The dense cost matrix `gamma(r, s)` for every pair of `u_r` (rows) and `u_s`
/// (columns), row-major `u_r.len() x u_s.len()`, with the same branch rule as
/// [`geometric_cost`] (the reprojection branch needs `x_r`, one per `u_r`).
pub fn geometric_cost_matrix(
    t_ij: &Se3,
    cam_i: &PinholeCamera,
    cam_j: &PinholeCamera,
    u_r: &[Point2<f64>],
    u_s: &[Point2<f64>],
    x_r: Option<&[Point3<f64>]>,
    options: &SampsonOptions,
) -> Result<GeometricCost, GeometryError> {
    // Validate u_s against itself (lengths differ here by design).
    let kind = validate(t_ij, u_r, u_r, x_r, options)?;
    validate(
        t_ij,
        u_s,
        u_s,
        None,
        &SampsonOptions {
            min_baseline: 0.0,
            ..*options
        },
    )?;
    let mut errors = Vec::with_capacity(u_r.len() * u_s.len());
    match (kind, x_r) {
        (CostKind::Reprojection, Some(x)) => {
            for p in x {
                for us in u_s {
                    errors.push(reprojection_error(t_ij, cam_j, p, us, options.min_depth));
                }
            }
        }
        _ => {
            let f0 = fundamental_matrix(t_ij, cam_i, cam_j);
            let f = f0 / f0.norm();
            // Precompute F^T u_s once per column.
            let cols: Vec<(Vector3<f64>, Vector3<f64>)> = u_s
                .iter()
                .map(|us| {
                    let h = Vector3::new(us.x, us.y, 1.0);
                    (h, f.transpose() * h)
                })
                .collect();
            for ur in u_r {
                let a = f * Vector3::new(ur.x, ur.y, 1.0);
                let aa = a.x * a.x + a.y * a.y;
                for (us, b) in &cols {
                    let n = us.dot(&a);
                    let d = aa + b.x * b.x + b.y * b.y;
                    errors.push(if d > DENOMINATOR_EPS { n * n / d } else { 0.0 });
                }
            }
        }
    }
    Ok(GeometricCost { kind, errors })
}
