//! Dense refinement of a relative pose on two depth maps: robust point-to-plane ICP with
//! projective data association, coarse to fine (beyond the paper; the registrar's
//! optional last stage).
//!
//! At each level every `stride`-th source pixel with depth is moved by the current
//! `T_ij`, projected into the target camera and paired with the target point at the
//! nearest pixel, whose normal comes from the neighbours `stride` pixels away. A pair
//! further apart than the level's `max_distance_m`, or whose normals differ by more than
//! `max_normal_angle_deg`, is dropped. The residual is the point-to-plane distance
//!
//! ```text
//! r_k = n_k . (T p_k - q_k)
//! ```
//!
//! weighted by Tukey's biweight `w_k = (1 - (r_k / c)^2)^2` for `|r_k| < c`
//! (`c = max_distance_m`). One Gauss-Newton step linearizes the left update
//! `Exp(xi) T` (`xi = [v; omega]`): `r_k(xi) ~ r_k + n_k . v + (x_k x n_k) . omega` with
//! `x_k = T p_k`, solves `(J^T W J) xi = -J^T W r` and sets `T <- Exp(xi) T`.
//!
//! [`refine_jointly`] adds the reprojection error of given pixel matches to the same
//! steps, each term scaled by its noise (equations in its docs).
//!
//! [`overlap`] is the acceptance test's measure: the fraction of sampled source points
//! whose associated target point lies within a distance.
//!
//! ```
//! use anchorreg_geometry::icp::{IcpOptions, point_to_plane_icp};
//! use anchorreg_geometry::{PinholeCamera, Se3, Twist};
//! use approx::assert_relative_eq;
//!
//! // A box corner seen by two cameras; the target camera is the source camera moved.
//! # let camera = PinholeCamera::new(300.0, 300.0, 159.5, 119.5, 320, 240)?;
//! # let depth_of = |pose_cw: &Se3| anchorreg_geometry::icp::test_scene_depth(&camera, pose_cw);
//! let truth = Se3::exp(&Twist::new(0.05, -0.02, 0.03, 0.02, -0.03, 0.01));
//! let (source, target) = (depth_of(&Se3::identity()), depth_of(&truth));
//! let fit = point_to_plane_icp(&camera, &source, &camera, &target, &Se3::identity(),
//!                              &IcpOptions::default())?;
//! assert_relative_eq!(fit.pose.translation, truth.translation, epsilon = 2e-3);
//! # Ok::<(), anchorreg_geometry::GeometryError>(())
//! ```

mod cloud;
mod joint;

pub use cloud::OrganizedCloud;
pub use joint::{JointOptions, JointResult, MatchTerm, PixelMatch, refine_jointly};

use nalgebra::{Matrix6, Point3, Vector6};
use serde::{Deserialize, Serialize};

use crate::{GeometryError, PinholeCamera, Se3};

/// One level of the coarse-to-fine schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IcpLevel {
    /// Every `stride`-th source pixel is used, and normals span `stride` pixels.
    pub stride: usize,
    /// Pairs further apart are dropped; also the robust kernel's scale (metres).
    pub max_distance_m: f64,
    /// Gauss-Newton steps at this level (fewer when the update falls below 1e-7).
    pub iterations: usize,
}

/// The schedule and the rejection rules.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IcpOptions {
    /// Levels, coarse first.
    pub levels: Vec<IcpLevel>,
    /// Pairs whose normals differ by more than this (degrees) are dropped.
    pub max_normal_angle_deg: f64,
    /// A step with fewer pairs than this stops the refinement with an error.
    pub min_pairs: usize,
}

impl Default for IcpOptions {
    /// Three levels for VGA depth, strides 8, 4, 2 with 10, 5 and 2.5 cm gates and 10, 8,
    /// 5 steps; normals within 30 degrees; at least 100 pairs.
    fn default() -> Self {
        Self {
            levels: vec![
                IcpLevel {
                    stride: 8,
                    max_distance_m: 0.10,
                    iterations: 10,
                },
                IcpLevel {
                    stride: 4,
                    max_distance_m: 0.05,
                    iterations: 8,
                },
                IcpLevel {
                    stride: 2,
                    max_distance_m: 0.025,
                    iterations: 5,
                },
            ],
            max_normal_angle_deg: 30.0,
            min_pairs: 100,
        }
    }
}

/// What [`point_to_plane_icp`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpResult {
    /// The refined `T_ij`.
    pub pose: Se3,
    /// Pairs of the last step.
    pub pairs: usize,
    /// Root-mean-square point-to-plane residual of the last step's pairs (metres).
    pub rmse_m: f64,
    /// Gauss-Newton steps taken over all levels.
    pub steps: usize,
}

/// Refines `initial` (`T_ij`, source camera `i` into target camera `j`) on the two depth
/// maps (see the module docs). Fails on a depth map of the wrong length, a non-finite
/// start, invalid options, or a step with fewer than `min_pairs` pairs
/// ([`GeometryError::TooFewPoints`]).
pub fn point_to_plane_icp(
    source_camera: &PinholeCamera,
    source_depth: &[f32],
    target_camera: &PinholeCamera,
    target_depth: &[f32],
    initial: &Se3,
    options: &IcpOptions,
) -> Result<IcpResult, GeometryError> {
    let source = OrganizedCloud::from_depth(source_camera, source_depth)?;
    let target = OrganizedCloud::from_depth(target_camera, target_depth)?;
    refine_clouds(&source, &target, initial, options)
}

/// [`point_to_plane_icp`] on clouds already back-projected (a caller that also measures
/// their [`cloud_overlap`] builds them once).
pub fn refine_clouds(
    source: &OrganizedCloud,
    target: &OrganizedCloud,
    initial: &Se3,
    options: &IcpOptions,
) -> Result<IcpResult, GeometryError> {
    let options = JointOptions {
        icp: options.clone(),
        match_weight: 0.0,
        match_term: MatchTerm::default(),
        min_matches: 0,
    };
    refine_jointly(source, target, &[], initial, &options).map(|joint| joint.icp)
}

/// The fraction of the source's valid pixels (every `stride`-th) whose projective partner
/// in the target lies within `max_distance_m` under `t_ij`; 0 when the source has none.
pub fn overlap(
    source_camera: &PinholeCamera,
    source_depth: &[f32],
    target_camera: &PinholeCamera,
    target_depth: &[f32],
    t_ij: &Se3,
    stride: usize,
    max_distance_m: f64,
) -> Result<f64, GeometryError> {
    let source = OrganizedCloud::from_depth(source_camera, source_depth)?;
    let target = OrganizedCloud::from_depth(target_camera, target_depth)?;
    Ok(cloud_overlap(
        &source,
        &target,
        t_ij,
        stride,
        max_distance_m,
    ))
}

/// [`overlap`] of clouds already back-projected.
pub fn cloud_overlap(
    source: &OrganizedCloud,
    target: &OrganizedCloud,
    t_ij: &Se3,
    stride: usize,
    max_distance_m: f64,
) -> f64 {
    let samples = source.sample(stride);
    if samples.is_empty() {
        return 0.0;
    }
    let close = samples
        .iter()
        .filter(|(_, p)| {
            let x = t_ij.transform_point(p);
            target
                .pixel_of(&x)
                .and_then(|(u, v)| target.point(u, v))
                .is_some_and(|q| (x - q).norm() <= max_distance_m)
        })
        .count();
    close as f64 / samples.len() as f64
}

/// `J^T W J`, `J^T W r` and the residual sums of one step.
struct NormalEquations {
    hessian: Matrix6<f64>,
    gradient: Vector6<f64>,
    squared: f64,
    weight: f64,
    pairs: usize,
}

impl NormalEquations {
    fn zero() -> Self {
        Self {
            hessian: Matrix6::zeros(),
            gradient: Vector6::zeros(),
            squared: 0.0,
            weight: 0.0,
            pairs: 0,
        }
    }
}

/// The depth term's system at `pose`; the pairs' absolute residuals go to `residuals`
/// when given (the joint refinement's noise scale).
fn normal_equations(
    samples: &[(Point3<f64>, nalgebra::Vector3<f64>)],
    target: &OrganizedCloud,
    pose: &Se3,
    level: &IcpLevel,
    cos_limit: f64,
    mut residuals: Option<&mut Vec<f64>>,
) -> NormalEquations {
    let mut out = NormalEquations::zero();
    let c = level.max_distance_m;
    for (p, n_source) in samples {
        let x = pose.transform_point(p);
        let Some((u, v)) = target.pixel_of(&x) else {
            continue;
        };
        let (Some(q), Some(n)) = (target.point(u, v), target.normal(u, v, level.stride)) else {
            continue;
        };
        if (x - q).norm() > c || pose.transform_vector(n_source).dot(&n) < cos_limit {
            continue;
        }
        let r = n.dot(&(x - q));
        if let Some(sink) = residuals.as_deref_mut() {
            sink.push(r.abs());
        }
        let w = (1.0 - (r / c).powi(2)).powi(2);
        let j = Vector6::new(
            n.x,
            n.y,
            n.z,
            x.y * n.z - x.z * n.y,
            x.z * n.x - x.x * n.z,
            x.x * n.y - x.y * n.x,
        );
        out.hessian += j * j.transpose() * w;
        out.gradient += j * (w * r);
        out.squared += w * r * r;
        out.weight += w;
        out.pairs += 1;
    }
    out
}

fn check_options(options: &IcpOptions) -> Result<(), GeometryError> {
    if options.levels.is_empty() {
        return Err(GeometryError::EmptyInput { what: "ICP levels" });
    }
    for level in &options.levels {
        if level.stride == 0 {
            return Err(GeometryError::InvalidValue {
                what: "ICP level stride",
                value: 0.0,
                reason: "must be positive",
            });
        }
        if !(level.max_distance_m.is_finite() && level.max_distance_m > 0.0) {
            return Err(GeometryError::InvalidValue {
                what: "ICP level max_distance_m",
                value: level.max_distance_m,
                reason: "must be positive and finite",
            });
        }
    }
    if !(0.0..=180.0).contains(&options.max_normal_angle_deg) {
        return Err(GeometryError::InvalidValue {
            what: "ICP max_normal_angle_deg",
            value: options.max_normal_angle_deg,
            reason: "must lie in [0, 180]",
        });
    }
    Ok(())
}

/// Depth of a test scene for examples and tests: the inside of a box (floor at `y = 1`,
/// back wall at `z = 4`, side walls at `x = -2` and `x = 1.5`, ceiling at `y = -1.2`,
/// world coordinates) with two balls in it (planes alone let ICP slide along them), seen
/// from a camera with world-to-camera pose `pose_cw`, ray-cast at every pixel centre.
#[doc(hidden)]
pub fn test_scene_depth(camera: &PinholeCamera, pose_cw: &Se3) -> Vec<f32> {
    let pose_wc = pose_cw.inverse();
    // Planes n . X = d in world coordinates.
    let planes = [
        (nalgebra::Vector3::new(0.0, 1.0, 0.0), 1.0),
        (nalgebra::Vector3::new(0.0, 1.0, 0.0), -1.2),
        (nalgebra::Vector3::new(0.0, 0.0, 1.0), 4.0),
        (nalgebra::Vector3::new(1.0, 0.0, 0.0), -2.0),
        (nalgebra::Vector3::new(1.0, 0.0, 0.0), 1.5),
    ];
    let (w, h) = (camera.width as usize, camera.height as usize);
    let origin = pose_wc.translation;
    (0..w * h)
        .map(|k| {
            let ray_c = camera
                .backproject((k % w) as f64, (k / w) as f64, 1.0)
                .coords;
            let ray_w = pose_wc.transform_vector(&ray_c);
            let hit = planes
                .iter()
                .filter_map(|(n, d)| {
                    let denom = n.dot(&ray_w);
                    (denom.abs() > 1e-9).then(|| (d - n.dot(&origin)) / denom)
                })
                .filter(|s| *s > 1e-6)
                .fold(f64::INFINITY, f64::min);
            let balls = [
                (nalgebra::Vector3::new(0.4, 0.3, 2.6), 0.45),
                (nalgebra::Vector3::new(-0.7, -0.4, 3.2), 0.35),
            ];
            let hit = balls.iter().fold(hit, |best, (centre, radius)| {
                // |origin + s ray - centre|^2 = radius^2, nearest root in front.
                let oc = origin - centre;
                let (a, b, c) = (
                    ray_w.dot(&ray_w),
                    2.0 * ray_w.dot(&oc),
                    oc.dot(&oc) - radius * radius,
                );
                let disc = b * b - 4.0 * a * c;
                if disc < 0.0 {
                    return best;
                }
                let s = (-b - disc.sqrt()) / (2.0 * a);
                if s > 1e-6 { best.min(s) } else { best }
            });
            // `hit` scales the ray whose camera z is 1, so it is the depth itself.
            if hit.is_finite() { hit as f32 } else { 0.0 }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Twist;
    use crate::metrics::pose_error;

    /// Half VGA: one pixel is about 1 cm at the back wall.
    fn camera() -> PinholeCamera {
        PinholeCamera::new(300.0, 300.0, 159.5, 119.5, 320, 240).unwrap()
    }

    #[test]
    fn recovers_a_small_motion_from_a_perturbed_start() {
        let cam = camera();
        let truth = Se3::exp(&Twist::new(0.08, 0.03, -0.06, 0.03, 0.05, -0.02));
        let source = test_scene_depth(&cam, &Se3::identity());
        let target = test_scene_depth(&cam, &truth);
        for (k, start) in [
            Se3::identity(),
            truth * Se3::exp(&Twist::new(0.04, -0.03, 0.02, -0.03, 0.02, 0.04)),
        ]
        .iter()
        .enumerate()
        {
            let fit =
                point_to_plane_icp(&cam, &source, &cam, &target, start, &IcpOptions::default())
                    .unwrap();
            let e = pose_error(&fit.pose, &truth).unwrap();
            assert!(
                e.rotation_deg < 0.05 && e.translation_cm < 0.2,
                "start {k}: {e:?} after {} steps",
                fit.steps
            );
            assert!(fit.rmse_m < 1e-3, "start {k}: rmse {}", fit.rmse_m);
        }
    }

    #[test]
    fn overlap_is_full_at_the_truth_and_lower_away_from_it() {
        let cam = camera();
        let truth = Se3::exp(&Twist::new(0.05, 0.0, 0.02, 0.0, 0.04, 0.0));
        let source = test_scene_depth(&cam, &Se3::identity());
        let target = test_scene_depth(&cam, &truth);
        let at = |pose: &Se3| overlap(&cam, &source, &cam, &target, pose, 2, 0.02).unwrap();
        let (right, wrong) = (at(&truth), at(&Se3::identity()));
        // Nearest-pixel association on slanted surfaces costs a few percent.
        assert!(right > 0.8, "{right}");
        assert!(wrong < right - 0.2, "{wrong} vs {right}");
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let cam = camera();
        let depth = test_scene_depth(&cam, &Se3::identity());
        let opts = IcpOptions::default();
        let short = point_to_plane_icp(&cam, &depth[..10], &cam, &depth, &Se3::identity(), &opts);
        assert!(matches!(short, Err(GeometryError::LengthMismatch { .. })));
        let empty = vec![0.0f32; depth.len()];
        let none = point_to_plane_icp(&cam, &empty, &cam, &depth, &Se3::identity(), &opts);
        assert!(
            matches!(none, Err(GeometryError::TooFewPoints { .. })),
            "{none:?}"
        );
        let mut nan_pose = Se3::identity();
        nan_pose.translation.x = f64::NAN;
        let nan = point_to_plane_icp(&cam, &depth, &cam, &depth, &nan_pose, &opts);
        assert!(matches!(nan, Err(GeometryError::NonFinite { .. })));
        let mut bad = opts.clone();
        bad.levels[0].stride = 0;
        assert!(point_to_plane_icp(&cam, &depth, &cam, &depth, &Se3::identity(), &bad).is_err());
        // NaN depth is invalid depth (a tenth of the pixels, scattered).
        let mut holes = depth.clone();
        for (k, z) in holes.iter_mut().enumerate() {
            if (k.wrapping_mul(2_654_435_761) >> 7) % 10 == 0 {
                *z = f32::NAN;
            }
        }
        let fit = point_to_plane_icp(&cam, &holes, &cam, &depth, &Se3::identity(), &opts);
        assert!(fit.is_ok(), "{fit:?}");
    }
}
