//! Joint refinement of anchor points and camera poses (bundle adjustment) by
//! Levenberg-Marquardt with a Schur complement on the points.
//!
//! Every residual `r = pi(K_i, T_cw_i X_a) - u_ia` involves one pose and one point, so
//! the damped normal equations have block-diagonal pose-pose (6x6) and point-point (3x3)
//! parts. Points are eliminated:
//! `S = H_pp - sum_a H_pa H_aa^-1 H_ap`, `S d_p = -(g_p - sum_a H_pa H_aa^-1 g_a)`,
//! `d_a = -H_aa^-1 (g_a + H_ap d_p)`. Poses are updated by the right retraction
//! `T_cw_i <- T_cw_i Exp(d_i)`, for which `d p / d [v; omega] = R [I, -[X]_x]`.
//! Frames listed as fixed are not updated (at least one is required; with a single fixed
//! frame the global scale is a flat direction that only the damping and the
//! depth-initialized points hold; fix two frames with distinct centres to remove it).

use nalgebra::{
    DMatrix, DVector, Matrix2x3, Matrix3, Matrix3x6, Matrix6, Point3, Vector2, Vector3, Vector6,
};

use super::{Frames, LmOptions, Observation, validate};
use crate::so3::hat;
use crate::{GeometryError, PinholeCamera, Se3};

/// The result of [`refine_anchors_and_poses`].
#[derive(Debug, Clone, PartialEq)]
pub struct JointRefinement {
    /// Refined world-to-camera poses (fixed frames unchanged).
    pub poses_cw: Vec<Se3>,
    /// Refined anchor points (world frame).
    pub points: Vec<Point3<f64>>,
    /// Final pixel residual norms, per anchor and observation.
    pub residuals: Vec<Vec<f64>>,
    /// Final IRLS weights, per anchor and observation.
    pub weights: Vec<Vec<f64>>,
    /// Robust cost at the start (px^2).
    pub initial_cost: f64,
    /// Robust cost at the end (px^2).
    pub final_cost: f64,
    /// Accepted iterations.
    pub iterations: usize,
    /// Whether a stopping criterion was met before `max_iterations`.
    pub converged: bool,
}

struct Linearized {
    r: Vector2<f64>,
    w: f64,
    j_point: Matrix2x3<f64>,
    j_pose: nalgebra::Matrix2x6<f64>,
}

fn linearize(
    frames: &Frames<'_>,
    ob: &Observation,
    x: &Point3<f64>,
    o: &LmOptions,
) -> Option<Linearized> {
    let (r, j_point) = frames.residual(ob, x, o.min_depth)?;
    let pose = &frames.poses_cw[ob.frame];
    let rot = pose.rotation.matrix();
    let mut dp = Matrix3x6::zeros();
    dp.fixed_view_mut::<3, 3>(0, 0).copy_from(rot);
    dp.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-rot * hat(&x.coords)));
    // j_point = J_pi R, so J_pi = j_point R^T.
    let j_pose = j_point * rot.transpose() * dp;
    Some(Linearized {
        r,
        w: o.robust.weight(r.norm_squared()),
        j_point,
        j_pose,
    })
}

fn total_cost(
    frames: &Frames<'_>,
    points: &[Point3<f64>],
    observations: &[Vec<Observation>],
    o: &LmOptions,
) -> Option<f64> {
    let mut c = 0.0;
    for (x, obs) in points.iter().zip(observations) {
        c += frames.cost(obs, x, o)?;
    }
    Some(c)
}

/// Jointly refines anchor points and the poses of the frames not listed in
/// `fixed_frames`, by robust reprojection error. Inputs as in
/// [`refine_anchor_points`](super::refine_anchor_points); `poses_cw` map world to camera.
pub fn refine_anchors_and_poses(
    cameras: &[PinholeCamera],
    poses_cw: &[Se3],
    initial: &[Point3<f64>],
    observations: &[Vec<Observation>],
    fixed_frames: &[usize],
    options: &LmOptions,
) -> Result<JointRefinement, GeometryError> {
    validate(
        &Frames { cameras, poses_cw },
        initial,
        observations,
        options,
    )?;
    if fixed_frames.is_empty() {
        return Err(GeometryError::InvalidValue {
            what: "number of fixed frames",
            value: 0.0,
            reason: "at least one frame must be fixed to remove the gauge freedom",
        });
    }
    if let Some(&f) = fixed_frames.iter().find(|&&f| f >= cameras.len()) {
        return Err(GeometryError::InvalidValue {
            what: "fixed frame index",
            value: f as f64,
            reason: "no such frame",
        });
    }
    let n_frames = cameras.len();
    // Position of each free frame in the reduced system.
    let mut slot = vec![None; n_frames];
    let mut n_free = 0;
    for (i, s) in slot.iter_mut().enumerate() {
        if !fixed_frames.contains(&i) {
            *s = Some(n_free);
            n_free += 1;
        }
    }
    let dim = 6 * n_free;
    let mut poses = poses_cw.to_vec();
    let mut points = initial.to_vec();
    let o = options;
    let initial_cost = total_cost(
        &Frames {
            cameras,
            poses_cw: &poses,
        },
        &points,
        observations,
        o,
    )
    .unwrap_or(f64::INFINITY);
    let mut cost = initial_cost;
    let mut lambda = o.initial_lambda;
    let mut iterations = 0;
    let mut converged = false;

    'outer: while iterations < o.max_iterations {
        let frames = Frames {
            cameras,
            poses_cw: &poses,
        };
        // Linearize every observation once per outer iteration.
        let lin: Vec<Vec<Option<Linearized>>> = points
            .iter()
            .zip(observations)
            .map(|(x, obs)| obs.iter().map(|ob| linearize(&frames, ob, x, o)).collect())
            .collect();
        let mut h_pp = vec![Matrix6::zeros(); n_free];
        let mut g_p = DVector::zeros(dim);
        let mut h_ll = vec![Matrix3::zeros(); points.len()];
        let mut g_l = vec![Vector3::zeros(); points.len()];
        for (a, (obs, l)) in observations.iter().zip(&lin).enumerate() {
            for (ob, li) in obs.iter().zip(l) {
                let Some(li) = li else { continue };
                h_ll[a] += li.w * li.j_point.transpose() * li.j_point;
                g_l[a] += li.w * li.j_point.transpose() * li.r;
                if let Some(s) = slot[ob.frame] {
                    h_pp[s] += li.w * li.j_pose.transpose() * li.j_pose;
                    let gp: Vector6<f64> = li.w * li.j_pose.transpose() * li.r;
                    let mut seg = g_p.rows_mut(6 * s, 6);
                    seg += gp;
                }
            }
        }
        let grad_max = g_p
            .amax()
            .max(g_l.iter().map(|g| g.amax()).fold(0.0, f64::max));
        if grad_max <= f64::EPSILON * (1.0 + cost) {
            converged = true;
            break;
        }
        loop {
            let mut s_mat = DMatrix::zeros(dim, dim);
            for (s, h) in h_pp.iter().enumerate() {
                let mut d = *h;
                for k in 0..6 {
                    d[(k, k)] += lambda * h[(k, k)].max(1e-12);
                }
                s_mat.view_mut((6 * s, 6 * s), (6, 6)).copy_from(&d);
            }
            let mut rhs = g_p.clone();
            let mut inv_ll = Vec::with_capacity(points.len());
            let mut ok = true;
            for (a, (obs, l)) in observations.iter().zip(&lin).enumerate() {
                let mut d = h_ll[a];
                for k in 0..3 {
                    d[(k, k)] += lambda * h_ll[a][(k, k)].max(1e-12);
                }
                let Some(inv) = d.try_inverse() else {
                    ok = false;
                    break;
                };
                // H_ap blocks per observation of a free frame: 3x6.
                let blocks: Vec<(usize, nalgebra::Matrix3x6<f64>)> = obs
                    .iter()
                    .zip(l)
                    .filter_map(|(ob, li)| {
                        let li = li.as_ref()?;
                        let s = slot[ob.frame]?;
                        Some((s, li.w * li.j_point.transpose() * li.j_pose))
                    })
                    .collect();
                for (s1, b1) in &blocks {
                    let left = b1.transpose() * inv;
                    for (s2, b2) in &blocks {
                        let mut v = s_mat.view_mut((6 * s1, 6 * s2), (6, 6));
                        v -= left * b2;
                    }
                    let t: Vector6<f64> = left * g_l[a];
                    let mut seg = rhs.rows_mut(6 * s1, 6);
                    seg -= t;
                }
                inv_ll.push((inv, blocks));
            }
            let step_p = if ok && dim > 0 {
                s_mat.cholesky().map(|c| c.solve(&(-&rhs)))
            } else if ok {
                Some(DVector::zeros(0))
            } else {
                None
            };
            if let Some(dp) = step_p.filter(|d| d.iter().all(|v| v.is_finite())) {
                let mut cand_poses = poses.clone();
                for (i, s) in slot.iter().enumerate() {
                    if let Some(s) = s {
                        let xi = Vector6::from_iterator(dp.rows(6 * s, 6).iter().copied());
                        cand_poses[i] = poses[i].retract(&xi);
                    }
                }
                let mut cand_points = points.clone();
                let mut step_norm2 = dp.norm_squared();
                for (a, (inv, blocks)) in inv_ll.iter().enumerate() {
                    let mut rhs_a = g_l[a];
                    for (s, b) in blocks {
                        rhs_a += b * dp.rows(6 * s, 6);
                    }
                    let da = -(inv * rhs_a);
                    step_norm2 += da.norm_squared();
                    cand_points[a] = points[a] + da;
                }
                let frames_c = Frames {
                    cameras,
                    poses_cw: &cand_poses,
                };
                if let Some(c) = total_cost(&frames_c, &cand_points, observations, o)
                    && c < cost
                {
                    let decrease = cost - c;
                    poses = cand_poses;
                    points = cand_points;
                    cost = c;
                    iterations += 1;
                    lambda = (lambda * 0.1).max(1e-12);
                    let scale: f64 = points
                        .iter()
                        .map(|p| p.coords.norm_squared())
                        .sum::<f64>()
                        .sqrt();
                    if step_norm2.sqrt() <= o.step_tolerance * (scale + o.step_tolerance)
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
                converged = true;
                break 'outer;
            }
        }
    }
    let frames = Frames {
        cameras,
        poses_cw: &poses,
    };
    let mut residuals = Vec::with_capacity(points.len());
    let mut weights = Vec::with_capacity(points.len());
    for (x, obs) in points.iter().zip(observations) {
        let s: Vec<f64> = obs
            .iter()
            .map(|ob| {
                frames
                    .residual(ob, x, o.min_depth)
                    .map_or(f64::INFINITY, |(r, _)| r.norm_squared())
            })
            .collect();
        residuals.push(s.iter().map(|v| v.sqrt()).collect());
        weights.push(s.iter().map(|v| o.robust.weight(*v)).collect());
    }
    Ok(JointRefinement {
        poses_cw: poses,
        points,
        residuals,
        weights,
        initial_cost,
        final_cost: cost,
        iterations,
        converged,
    })
}
