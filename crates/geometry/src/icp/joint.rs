//! Joint refinement on both depth maps and on given pixel matches: the point-to-plane
//! terms of the module's ICP plus an error of each match in pixels, each term scaled by
//! its own noise (beyond the paper).
//!
//! A match `m` is a source pixel `v_m` with its point `p_m` (source camera, metres), the
//! target pixel `u_m` it was matched to and a weight `c_m`. One Gauss-Newton step
//! minimizes
//!
//! ```text
//! E(T) = 1 / (s_d^2 W_d)  * sum_k w_k (n_k . (T p_k - q_k))^2
//!      + l / (s_px^2 W_px) * sum_m c_m w_m e_m(T)^2
//! ```
//!
//! with ICP's pairs and Tukey weights `w_k` (module docs), the matches' error `e_m`
//! ([`MatchTerm`]) and Tukey weights `w_m` with scale `4.685 s_px`, the sums of weights
//! `W_d` and `W_px`, and `l = match_weight`. The errors:
//!
//! - [`MatchTerm::Epipolar`]: the signed Sampson distance of `(v_m, u_m)` under the
//!   fundamental matrix `F = K_j^-T [t]_x R K_i^-1`,
//!   `e_m = u^T F v / sqrt((F v)_1^2 + (F v)_2^2 + (F^T u)_1^2 + (F^T u)_2^2)`: colour
//!   alone, so it sees the pose at the colour images' time even where the depth images
//!   were taken at another (unsynchronized sensors) or warped by a rolling shutter; it
//!   fixes the rotation and the translation's direction, the depth its length. Its
//!   Jacobian is central differences of `e_m` over `Exp(+-h e_k) T`. A step whose
//!   translation is under 1 mm (epipolar geometry undefined) is depth alone.
//! - [`MatchTerm::Reprojection`]: `e_m = |pi(T p_m) - u_m|`, with the Jacobian
//!   `d pi / d x [I | -[x]x]` at `x = T p_m` under the left update `Exp(xi) T`.
//!
//! The noise scales are robust estimates at each level's first step:
//! `s_d = 1.4826 median |r_k|`, and `s_px = 1.4826 median |e_m|` (epipolar, signed) or
//! `median |e_m| / 1.1774` (reprojection: the median length of a 2D Gaussian residual is
//! `1.1774` times its per-axis deviation). Each term is averaged over its pairs:
//! neighbouring depth pixels share the sensor's systematic error, so counting tens of
//! thousands of them as independent would let the pixel count alone decide against a few
//! hundred matches.

use nalgebra::{Matrix2x6, Matrix3, Matrix6, Point2, Point3, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use super::{IcpOptions, IcpResult, OrganizedCloud, check_options};
use crate::sampson::{fundamental_matrix, sampson_distance};
use crate::{GeometryError, PinholeCamera, Se3};

/// Tukey's biweight constant for 95 % efficiency under Gaussian noise.
const TUKEY: f64 = 4.685;
/// Median absolute deviation to standard deviation of a Gaussian.
const MAD_TO_SIGMA: f64 = 1.4826;
/// Median length of a 2D isotropic Gaussian residual, in per-axis deviations.
const RAYLEIGH_MEDIAN: f64 = 1.1774;
/// Floors of the noise scales: exact synthetic data must not give infinite weights.
const MIN_DEPTH_SCALE_M: f64 = 1e-4;
const MIN_PIXEL_SCALE: f64 = 0.05;

/// The matches' error in the joint refinement (module docs).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MatchTerm {
    /// The reprojection error of the source point (source depth) in the target image.
    #[default]
    Reprojection,
    /// The signed Sampson distance of the two pixels: colour alone.
    Epipolar,
}

/// A source pixel, its point and the target pixel it was matched to, for
/// [`refine_jointly`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelMatch {
    /// The pixel of the source image.
    pub source_pixel: Point2<f64>,
    /// Its point in the source camera (metres).
    pub source_point: Point3<f64>,
    /// The pixel of the target image it was matched to.
    pub target_pixel: Point2<f64>,
    /// Its weight (a confidence); a non-positive or non-finite weight leaves it out.
    pub weight: f64,
}

/// ICP's schedule and the matches' share.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointOptions {
    /// The depth term's levels and rejection rules.
    pub icp: IcpOptions,
    /// `l`: the matches' term against the depth term's, both averaged over their pairs
    /// and scaled by their noise; `0` is ICP alone.
    pub match_weight: f64,
    /// The matches' error.
    pub match_term: MatchTerm,
    /// With fewer usable matches than this the refinement is ICP alone.
    pub min_matches: usize,
}

/// What [`refine_jointly`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointResult {
    /// The refined pose and the depth term's last step.
    pub icp: IcpResult,
    /// Matches that entered the last step (`0` when the depth term ran alone).
    pub matches: usize,
    /// The matches' noise scale `s_px` at the last level (pixels; NaN when unused).
    pub pixel_scale: f64,
}

/// Refines `initial` (`T_ij`, source into target) on the two clouds and the matches (see
/// the module docs). Fails as [`super::refine_clouds`] does, and on a negative or
/// non-finite `match_weight`.
pub fn refine_jointly(
    source: &OrganizedCloud,
    target: &OrganizedCloud,
    matches: &[PixelMatch],
    initial: &Se3,
    options: &JointOptions,
) -> Result<JointResult, GeometryError> {
    check_options(&options.icp)?;
    if !(options.match_weight.is_finite() && options.match_weight >= 0.0) {
        return Err(GeometryError::InvalidValue {
            what: "joint refinement match_weight",
            value: options.match_weight,
            reason: "must be finite and not negative",
        });
    }
    if !initial.to_matrix4().iter().all(|v| v.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "initial pose",
        });
    }
    let usable: Vec<PixelMatch> = matches
        .iter()
        .filter(|m| {
            m.weight.is_finite()
                && m.weight > 0.0
                && m.source_point.iter().all(|v| v.is_finite())
                && m.source_pixel.iter().all(|v| v.is_finite())
                && m.target_pixel.iter().all(|v| v.is_finite())
        })
        .copied()
        .collect();
    let with_matches = options.match_weight > 0.0 && usable.len() >= options.min_matches.max(1);
    let icp = &options.icp;
    let cos_limit = icp.max_normal_angle_deg.to_radians().cos();
    let mut pose = *initial;
    let mut last = (0, f64::NAN);
    let mut steps = 0;
    let mut used = (0, f64::NAN);
    let mut residuals = Vec::new();
    let term = MatchErrors {
        term: options.match_term,
        matches: &usable,
        source: &source.camera,
        target: &target.camera,
    };
    for level in &icp.levels {
        let samples: Vec<(Point3<f64>, Vector3<f64>)> = source
            .sample(level.stride)
            .into_iter()
            .filter_map(|([u, v], p)| Some((p, source.normal(u, v, level.stride)?)))
            .collect();
        let mut scales = None;
        for _ in 0..level.iterations {
            let first = scales.is_none() && with_matches;
            residuals.clear();
            let depth = super::normal_equations(
                &samples,
                target,
                &pose,
                level,
                cos_limit,
                first.then_some(&mut residuals),
            );
            steps += 1;
            if depth.pairs < icp.min_pairs {
                return Err(GeometryError::TooFewPoints {
                    what: "ICP pairs",
                    found: depth.pairs,
                    needed: icp.min_pairs,
                });
            }
            last = (
                depth.pairs,
                (depth.squared / depth.weight.max(1e-300)).sqrt(),
            );
            if first {
                let depth_scale = (MAD_TO_SIGMA * median(&mut residuals)).max(MIN_DEPTH_SCALE_M);
                residuals.clear();
                residuals.extend(term.errors(&pose).into_iter().flatten());
                let pixel_scale = term.scale_of(&mut residuals).max(MIN_PIXEL_SCALE);
                scales = Some((depth_scale, pixel_scale));
            }
            let (hessian, gradient) = match scales {
                Some((depth_scale, pixel_scale)) => {
                    let pixels = term.normal_equations(&pose, TUKEY * pixel_scale);
                    used = (pixels.pairs, pixel_scale);
                    if pixels.weight > 0.0 {
                        let a = 1.0 / (depth_scale.powi(2) * depth.weight.max(1e-300));
                        let b = options.match_weight / (pixel_scale.powi(2) * pixels.weight);
                        (
                            depth.hessian * a + pixels.hessian * b,
                            depth.gradient * a + pixels.gradient * b,
                        )
                    } else {
                        (depth.hessian, depth.gradient)
                    }
                }
                None => (depth.hessian, depth.gradient),
            };
            // A tiny damping keeps a plane-only view (rank-deficient) solvable; the
            // unconstrained directions then do not move.
            let damped = hessian + Matrix6::identity() * (1e-9 * hessian.trace());
            let Some(xi) = damped.cholesky().map(|c| c.solve(&(-gradient))) else {
                break;
            };
            pose = Se3::exp(&xi) * pose;
            if xi.norm() < 1e-7 {
                break;
            }
        }
    }
    Ok(JointResult {
        icp: IcpResult {
            pose,
            pairs: last.0,
            rmse_m: last.1,
            steps,
        },
        matches: used.0,
        pixel_scale: used.1,
    })
}

/// The median of `values` (reordered); NaN when empty.
fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mid = values.len() / 2;
    *values.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// Below this translation (metres) the epipolar error is undefined.
const MIN_BASELINE_M: f64 = 1e-3;
/// Central-difference step of the epipolar Jacobian (radians and metres).
const EPIPOLAR_STEP: f64 = 1e-6;

/// The matches' error under a pose, with its cameras.
struct MatchErrors<'a> {
    term: MatchTerm,
    matches: &'a [PixelMatch],
    source: &'a PinholeCamera,
    target: &'a PinholeCamera,
}

impl MatchErrors<'_> {
    /// Each match's error `e_m` under `pose` (`None` where it is undefined: behind the
    /// target camera, at an epipole, or every match under a baseline below 1 mm).
    fn errors(&self, pose: &Se3) -> Vec<Option<f64>> {
        match self.term {
            MatchTerm::Reprojection => self
                .matches
                .iter()
                .map(|m| {
                    let x = pose.transform_point(&m.source_point);
                    Some((self.target.project(&x)? - m.target_pixel).norm())
                })
                .collect(),
            MatchTerm::Epipolar => match self.fundamental(pose) {
                Some(f) => self
                    .matches
                    .iter()
                    .map(|m| sampson_distance(&f, &m.source_pixel, &m.target_pixel))
                    .collect(),
                None => vec![None; self.matches.len()],
            },
        }
    }

    /// The noise scale of `errors` (reordered; NaN when empty).
    fn scale_of(&self, errors: &mut [f64]) -> f64 {
        for e in errors.iter_mut() {
            *e = e.abs();
        }
        match self.term {
            MatchTerm::Reprojection => median(errors) / RAYLEIGH_MEDIAN,
            MatchTerm::Epipolar => MAD_TO_SIGMA * median(errors),
        }
    }

    fn fundamental(&self, pose: &Se3) -> Option<Matrix3<f64>> {
        (pose.translation.norm() >= MIN_BASELINE_M)
            .then(|| fundamental_matrix(pose, self.source, self.target))
    }

    /// `J^T W J`, `J^T W e` under Tukey's biweight with scale `c` (pixels), and the
    /// matches' count and weight.
    fn normal_equations(&self, pose: &Se3, c: f64) -> super::NormalEquations {
        let mut out = super::NormalEquations::zero();
        match self.term {
            MatchTerm::Reprojection => {
                for m in self.matches {
                    let x = pose.transform_point(&m.source_point);
                    let Some((pixel, projection)) = self.target.project_with_jacobian(&x) else {
                        continue;
                    };
                    let r = pixel - m.target_pixel;
                    let rotation = -projection * crate::so3::hat(&x.coords);
                    let mut block = Matrix2x6::zeros();
                    block.fixed_view_mut::<2, 3>(0, 0).copy_from(&projection);
                    block.fixed_view_mut::<2, 3>(0, 3).copy_from(&rotation);
                    add_match(
                        &mut out,
                        m.weight,
                        r.norm(),
                        &MatchJacobian::Block(block, r),
                        c,
                    );
                }
            }
            MatchTerm::Epipolar => {
                let Some(f) = self.fundamental(pose) else {
                    return out;
                };
                // F at Exp(+-h e_k) T for the six directions of the left update.
                let mut shifted = [[Matrix3::zeros(); 2]; 6];
                for (k, pair) in shifted.iter_mut().enumerate() {
                    for (side, sign) in [1.0, -1.0].into_iter().enumerate() {
                        let mut xi = Vector6::zeros();
                        xi[k] = sign * EPIPOLAR_STEP;
                        pair[side] =
                            fundamental_matrix(&(Se3::exp(&xi) * *pose), self.source, self.target);
                    }
                }
                for m in self.matches {
                    let Some(e) = sampson_distance(&f, &m.source_pixel, &m.target_pixel) else {
                        continue;
                    };
                    let mut row = Vector6::zeros();
                    let mut defined = true;
                    for (k, [plus, minus]) in shifted.iter().enumerate() {
                        match (
                            sampson_distance(plus, &m.source_pixel, &m.target_pixel),
                            sampson_distance(minus, &m.source_pixel, &m.target_pixel),
                        ) {
                            (Some(a), Some(b)) => row[k] = (a - b) / (2.0 * EPIPOLAR_STEP),
                            _ => defined = false,
                        }
                    }
                    if defined {
                        add_match(&mut out, m.weight, e, &MatchJacobian::Row(row), c);
                    }
                }
            }
        }
        out
    }
}

/// One match's Jacobian: a row (a scalar error) or a 2x6 block with its residual.
enum MatchJacobian {
    Row(Vector6<f64>),
    Block(Matrix2x6<f64>, nalgebra::Vector2<f64>),
}

/// Adds one match of error `e` (its length for a block) and `weight` under Tukey's
/// biweight with scale `c`.
fn add_match(
    out: &mut super::NormalEquations,
    weight: f64,
    e: f64,
    jacobian: &MatchJacobian,
    c: f64,
) {
    let length = e.abs();
    if length >= c {
        return;
    }
    let w = weight * (1.0 - (length / c).powi(2)).powi(2);
    match jacobian {
        MatchJacobian::Row(row) => {
            out.hessian += row * row.transpose() * w;
            out.gradient += row * (w * e);
        }
        MatchJacobian::Block(block, r) => {
            out.hessian += block.transpose() * block * w;
            out.gradient += block.transpose() * r * w;
        }
    }
    out.squared += w * length * length;
    out.weight += w;
    out.pairs += 1;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Twist;
    use crate::icp::{refine_clouds, test_scene_depth};
    use crate::metrics::pose_error;

    fn camera() -> PinholeCamera {
        PinholeCamera::new(300.0, 300.0, 159.5, 119.5, 320, 240).unwrap()
    }

    fn clouds(truth: &Se3) -> (OrganizedCloud, OrganizedCloud) {
        let cam = camera();
        let source = test_scene_depth(&cam, &Se3::identity());
        let target = test_scene_depth(&cam, truth);
        (
            OrganizedCloud::from_depth(&cam, &source).unwrap(),
            OrganizedCloud::from_depth(&cam, &target).unwrap(),
        )
    }

    /// Matches on a grid of source pixels, projected under `pose` and moved by `noise(k)`.
    fn matches(
        source: &OrganizedCloud,
        pose: &Se3,
        noise: impl Fn(usize) -> [f64; 2],
    ) -> Vec<PixelMatch> {
        source
            .sample(16)
            .into_iter()
            .enumerate()
            .filter_map(|(k, ([u, v], p))| {
                let pixel = source.camera.project(&pose.transform_point(&p))?;
                let [du, dv] = noise(k);
                Some(PixelMatch {
                    source_pixel: Point2::new(u as f64, v as f64),
                    source_point: p,
                    target_pixel: Point2::new(pixel.x + du, pixel.y + dv),
                    weight: 1.0,
                })
            })
            .collect()
    }

    fn options(match_weight: f64, match_term: MatchTerm) -> JointOptions {
        JointOptions {
            icp: IcpOptions::default(),
            match_weight,
            match_term,
            min_matches: 10,
        }
    }

    const TERMS: [MatchTerm; 2] = [MatchTerm::Reprojection, MatchTerm::Epipolar];

    /// A deterministic spread in [-1, 1).
    fn jitter(k: usize, salt: usize) -> f64 {
        let h = (k * 2 + salt).wrapping_mul(2_654_435_761) % 10_007;
        h as f64 / 5_003.5 - 1.0
    }

    #[test]
    fn without_matches_it_is_the_icp() {
        let truth = Se3::exp(&Twist::new(0.06, 0.02, -0.04, 0.02, 0.04, -0.01));
        let (source, target) = clouds(&truth);
        let icp =
            refine_clouds(&source, &target, &Se3::identity(), &IcpOptions::default()).unwrap();
        let found = matches(&source, &truth, |_| [0.0; 2]);
        for term in TERMS {
            for (list, weight) in [(&found[..], 0.0), (&[][..], 1.0), (&found[..3], 1.0)] {
                let options = options(weight, term);
                let joint =
                    refine_jointly(&source, &target, list, &Se3::identity(), &options).unwrap();
                assert_eq!(joint.icp, icp);
                assert_eq!(joint.matches, 0);
            }
        }
    }

    #[test]
    fn exact_matches_keep_the_true_pose() {
        let truth = Se3::exp(&Twist::new(0.06, 0.02, -0.04, 0.02, 0.04, -0.01));
        let (source, target) = clouds(&truth);
        let found = matches(&source, &truth, |_| [0.0; 2]);
        let start = truth * Se3::exp(&Twist::new(0.02, -0.01, 0.01, -0.01, 0.01, 0.02));
        for term in TERMS {
            let joint =
                refine_jointly(&source, &target, &found, &start, &options(1.0, term)).unwrap();
            let e = pose_error(&joint.icp.pose, &truth).unwrap();
            assert!(
                e.rotation_deg < 0.02 && e.translation_cm < 0.1,
                "{term:?}: {e:?}"
            );
            assert!(joint.matches > 100, "{term:?}: {}", joint.matches);
        }
    }

    #[test]
    fn the_matches_correct_a_rotation_that_distorted_depth_gets_wrong() {
        // The target's depth grows with the column (a radial-like sensor distortion, 2 %
        // across the image): ICP alone tilts the pose to fit it; exact matches see the
        // true rotation and pull it back.
        let cam = camera();
        let truth = Se3::exp(&Twist::new(0.04, 0.01, -0.03, 0.01, 0.03, -0.01));
        let source_depth = test_scene_depth(&cam, &Se3::identity());
        let target_depth: Vec<f32> = test_scene_depth(&cam, &truth)
            .iter()
            .enumerate()
            .map(|(k, z)| z * (1.0 + 0.02 * ((k % 320) as f32 / 319.0 - 0.5)))
            .collect();
        let source = OrganizedCloud::from_depth(&cam, &source_depth).unwrap();
        let target = OrganizedCloud::from_depth(&cam, &target_depth).unwrap();
        let found = matches(&source, &truth, |k| {
            [0.3 * jitter(k, 0), 0.3 * jitter(k, 1)]
        });
        let icp = refine_clouds(&source, &target, &truth, &IcpOptions::default()).unwrap();
        let icp_error = pose_error(&icp.pose, &truth).unwrap().rotation_deg;
        for term in TERMS {
            let joint =
                refine_jointly(&source, &target, &found, &truth, &options(1.0, term)).unwrap();
            let joint_error = pose_error(&joint.icp.pose, &truth).unwrap().rotation_deg;
            assert!(
                joint_error < 0.5 * icp_error,
                "{term:?}: joint {joint_error} deg, ICP {icp_error} deg"
            );
            // The scale is about the matches' noise (uniform in +-0.3 px: 0.17 px a side;
            // the epipolar distance sees one direction of it).
            assert!(
                (0.05..0.3).contains(&joint.pixel_scale),
                "{term:?}: {}",
                joint.pixel_scale
            );
        }
    }

    #[test]
    fn wrong_matches_are_down_weighted() {
        let truth = Se3::exp(&Twist::new(0.06, 0.02, -0.04, 0.02, 0.04, -0.01));
        let (source, target) = clouds(&truth);
        // A fifth of the matches 40 pixels off.
        let found = matches(&source, &truth, |k| match k % 5 {
            0 => [40.0 * jitter(k, 0).signum(), -40.0],
            _ => [0.2 * jitter(k, 0), 0.2 * jitter(k, 1)],
        });
        for term in TERMS {
            let joint =
                refine_jointly(&source, &target, &found, &truth, &options(1.0, term)).unwrap();
            let e = pose_error(&joint.icp.pose, &truth).unwrap();
            assert!(
                e.rotation_deg < 0.02 && e.translation_cm < 0.1,
                "{term:?}: {e:?}"
            );
        }
    }

    #[test]
    fn bad_options_and_matches_are_errors_or_left_out() {
        let truth = Se3::exp(&Twist::new(0.03, 0.0, 0.0, 0.0, 0.02, 0.0));
        let (source, target) = clouds(&truth);
        for weight in [-1.0, f64::NAN, f64::INFINITY] {
            let options = options(weight, MatchTerm::Epipolar);
            let err = refine_jointly(&source, &target, &[], &truth, &options);
            assert!(
                matches!(err, Err(GeometryError::InvalidValue { .. })),
                "{err:?}"
            );
        }
        let mut found = matches(&source, &truth, |_| [0.0; 2]);
        for (k, m) in found.iter_mut().enumerate() {
            match k % 4 {
                0 => m.weight = f64::NAN,
                1 => m.source_point.x = f64::INFINITY,
                2 => m.target_pixel.y = f64::NAN,
                3 if k % 8 == 3 => m.source_pixel.x = f64::NAN,
                _ => {}
            }
        }
        let options = options(1.0, MatchTerm::Epipolar);
        let joint = refine_jointly(&source, &target, &found, &truth, &options).unwrap();
        assert!(joint.matches > 0 && joint.matches <= found.len() / 8 + 1);
        let e = pose_error(&joint.icp.pose, &truth).unwrap();
        assert!(e.rotation_deg < 0.02, "{e:?}");
    }
}
