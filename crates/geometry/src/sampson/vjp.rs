//! The backward pass of [`geometric_cost`](super::geometric_cost).
//!
//! Sampson branch, per correspondence with upstream `g = dL/de`, `a = F u_r`,
//! `b = F^T u_s`, `n = u_s^T F u_r`, `d = a_1^2 + a_2^2 + b_1^2 + b_2^2`, `P = diag(1, 1, 0)`:
//! `c_n = 2 g n / d`, `c_d = -g n^2 / d^2`,
//! `dL/dF += c_n u_s u_r^T + 2 c_d (P a u_r^T + u_s (P b)^T)`,
//! `dL/du_r = c_n b + 2 c_d F^T P a`, `dL/du_s = c_n a + 2 c_d F P b` (first two entries).
//! Then through the normalization `F = F_0 / |F_0|`: `dL/dF_0 = (G - F <F, G>) / |F_0|`;
//! through `F_0 = K_j^-T E K_i^-1`: `dL/dE = K_j^-1 dL/dF_0 K_i^-T`; and through
//! `E = [t]_x R`: `dL/dR = -[t]_x dL/dE`, `dL/dt = skew_grad(dL/dE R^T)`.
//!
//! Reprojection branch: with `p = R x_r + t` and `rho = pi(K_j, p) - u_s`,
//! `dL/dp = 2 g J_pi^T rho` (no `z` column when the depth is clamped),
//! `dL/dR += dL/dp x_r^T`, `dL/dt += dL/dp`, `dL/dx_r = R^T dL/dp`, `dL/du_s = -2 g rho`.

use nalgebra::{Matrix3, Point2, Point3, Vector2, Vector3};

use super::{CostKind, DENOMINATOR_EPS, SampsonOptions, fundamental_matrix, validate};
use crate::so3::{hat, skew_grad};
use crate::{GeometryError, PinholeCamera, PoseGrad, Se3};

/// Gradients of a loss with respect to the inputs of
/// [`geometric_cost`](super::geometric_cost).
#[derive(Debug, Clone, PartialEq)]
pub struct GeometricCostGrad {
    /// The branch that was differentiated.
    pub kind: CostKind,
    /// `dL/dR`, `dL/dt` of the relative pose `T_ij`.
    pub pose: PoseGrad,
    /// `dL/du_r` (zero in the reprojection branch).
    pub d_u_r: Vec<Vector2<f64>>,
    /// `dL/du_s`.
    pub d_u_s: Vec<Vector2<f64>>,
    /// `dL/dx_r` (empty when no points were given; zero in the Sampson branch).
    pub d_x_r: Vec<Vector3<f64>>,
}

/// The vector-Jacobian product of [`geometric_cost`](super::geometric_cost): given the
/// upstream gradients `d_errors[k] = dL/de_k`, returns the gradients with respect to the
/// pose (as `dL/dR`, `dL/dt`; use [`PoseGrad::right_tangent`] for a twist), the pixels and
/// the points. Takes the same inputs as the forward pass.
pub fn geometric_cost_vjp(
    t_ij: &Se3,
    cam_i: &PinholeCamera,
    cam_j: &PinholeCamera,
    u_r: &[Point2<f64>],
    u_s: &[Point2<f64>],
    x_r: Option<&[Point3<f64>]>,
    options: &SampsonOptions,
    d_errors: &[f64],
) -> Result<GeometricCostGrad, GeometryError> {
    let kind = validate(t_ij, u_r, u_s, x_r, options)?;
    if d_errors.len() != u_r.len() {
        return Err(GeometryError::LengthMismatch {
            what: "upstream gradients d_errors",
            expected: u_r.len(),
            found: d_errors.len(),
        });
    }
    if let Some(k) = d_errors.iter().position(|g| !g.is_finite()) {
        return Err(GeometryError::NonFiniteAt {
            what: "upstream gradients d_errors",
            index: k,
        });
    }
    let n = u_r.len();
    let mut out = GeometricCostGrad {
        kind,
        pose: PoseGrad::zeros(),
        d_u_r: vec![Vector2::zeros(); n],
        d_u_s: vec![Vector2::zeros(); n],
        d_x_r: x_r.map_or_else(Vec::new, |_| vec![Vector3::zeros(); n]),
    };
    match (kind, x_r) {
        (CostKind::Reprojection, Some(x)) => {
            reprojection_vjp(t_ij, cam_j, x, u_s, options, d_errors, &mut out)
        }
        _ => sampson_vjp(t_ij, cam_i, cam_j, u_r, u_s, d_errors, &mut out),
    }
    Ok(out)
}

fn sampson_vjp(
    t_ij: &Se3,
    cam_i: &PinholeCamera,
    cam_j: &PinholeCamera,
    u_r: &[Point2<f64>],
    u_s: &[Point2<f64>],
    d_errors: &[f64],
    out: &mut GeometricCostGrad,
) {
    let f0 = fundamental_matrix(t_ij, cam_i, cam_j);
    let norm = f0.norm();
    let f = f0 / norm;
    let mut g_f = Matrix3::zeros();
    for k in 0..u_r.len() {
        let g = d_errors[k];
        let ur = Vector3::new(u_r[k].x, u_r[k].y, 1.0);
        let us = Vector3::new(u_s[k].x, u_s[k].y, 1.0);
        let a = f * ur;
        let b = f.transpose() * us;
        let num = us.dot(&a);
        let d = a.x * a.x + a.y * a.y + b.x * b.x + b.y * b.y;
        if d <= DENOMINATOR_EPS || g == 0.0 {
            continue;
        }
        let cn = 2.0 * g * num / d;
        let cd = -g * num * num / (d * d);
        let pa = Vector3::new(a.x, a.y, 0.0);
        let pb = Vector3::new(b.x, b.y, 0.0);
        g_f += cn * us * ur.transpose() + (2.0 * cd) * (pa * ur.transpose() + us * pb.transpose());
        let dur = cn * b + (2.0 * cd) * (f.transpose() * pa);
        let dus = cn * a + (2.0 * cd) * (f * pb);
        out.d_u_r[k] = Vector2::new(dur.x, dur.y);
        out.d_u_s[k] = Vector2::new(dus.x, dus.y);
    }
    let g_f0 = (g_f - f * f.dot(&g_f)) / norm;
    let g_e = cam_j.k_inverse() * g_f0 * cam_i.k_inverse().transpose();
    let r = t_ij.rotation.matrix();
    out.pose.d_rotation = -hat(&t_ij.translation) * g_e;
    out.pose.d_translation = skew_grad(&(g_e * r.transpose()));
}

fn reprojection_vjp(
    t_ij: &Se3,
    cam_j: &PinholeCamera,
    x_r: &[Point3<f64>],
    u_s: &[Point2<f64>],
    options: &SampsonOptions,
    d_errors: &[f64],
    out: &mut GeometricCostGrad,
) {
    let r = t_ij.rotation.matrix();
    for k in 0..x_r.len() {
        let g = d_errors[k];
        let p = t_ij.transform_point(&x_r[k]);
        let clamped = p.z < options.min_depth;
        let z = p.z.max(options.min_depth);
        let rho = Vector2::new(
            cam_j.fx * p.x / z + cam_j.cx - u_s[k].x,
            cam_j.fy * p.y / z + cam_j.cy - u_s[k].y,
        );
        let mut gp = Vector3::new(
            2.0 * g * rho.x * cam_j.fx / z,
            2.0 * g * rho.y * cam_j.fy / z,
            0.0,
        );
        if !clamped {
            gp.z = -2.0 * g * (rho.x * cam_j.fx * p.x + rho.y * cam_j.fy * p.y) / (z * z);
        }
        out.pose.d_rotation += gp * x_r[k].coords.transpose();
        out.pose.d_translation += gp;
        out.d_x_r[k] = r.transpose() * gp;
        out.d_u_s[k] = -2.0 * g * rho;
    }
}

/// The vector-Jacobian product of
/// [`geometric_cost_matrix`](super::geometric_cost_matrix): `d_errors` is row-major
/// `u_r.len() x u_s.len()`; the returned `d_u_r` and `d_x_r` have one entry per row and
/// `d_u_s` one per column (each summed over the other index).
pub fn geometric_cost_matrix_vjp(
    t_ij: &Se3,
    cam_i: &PinholeCamera,
    cam_j: &PinholeCamera,
    u_r: &[Point2<f64>],
    u_s: &[Point2<f64>],
    x_r: Option<&[Point3<f64>]>,
    options: &SampsonOptions,
    d_errors: &[f64],
) -> Result<GeometricCostGrad, GeometryError> {
    let (nr, ns) = (u_r.len(), u_s.len());
    if d_errors.len() != nr * ns {
        return Err(GeometryError::LengthMismatch {
            what: "upstream gradients d_errors (rows x columns)",
            expected: nr * ns,
            found: d_errors.len(),
        });
    }
    if let Some(x) = x_r
        && x.len() != nr
    {
        return Err(GeometryError::LengthMismatch {
            what: "points x_r",
            expected: nr,
            found: x.len(),
        });
    }
    // Expand to pairs; the pairwise VJP validates the values.
    let pr: Vec<Point2<f64>> = u_r
        .iter()
        .flat_map(|p| std::iter::repeat_n(*p, ns))
        .collect();
    let ps: Vec<Point2<f64>> = (0..nr).flat_map(|_| u_s.iter().copied()).collect();
    let px: Option<Vec<Point3<f64>>> =
        x_r.map(|x| x.iter().flat_map(|p| std::iter::repeat_n(*p, ns)).collect());
    let pairs = geometric_cost_vjp(
        t_ij,
        cam_i,
        cam_j,
        &pr,
        &ps,
        px.as_deref(),
        options,
        d_errors,
    )?;
    let mut out = GeometricCostGrad {
        kind: pairs.kind,
        pose: pairs.pose,
        d_u_r: vec![Vector2::zeros(); nr],
        d_u_s: vec![Vector2::zeros(); ns],
        d_x_r: if x_r.is_some() {
            vec![Vector3::zeros(); nr]
        } else {
            Vec::new()
        },
    };
    for r in 0..nr {
        for s in 0..ns {
            let k = r * ns + s;
            out.d_u_r[r] += pairs.d_u_r[k];
            out.d_u_s[s] += pairs.d_u_s[k];
            if !pairs.d_x_r.is_empty() {
                out.d_x_r[r] += pairs.d_x_r[k];
            }
        }
    }
    Ok(out)
}
