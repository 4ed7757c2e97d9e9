//! Correspondence accuracy under the ground-truth relative pose.
//!
//! For a correspondence `(x_i, x_j)` of depth-backprojected points (metres, in cameras `i`
//! and `j`) and the ground truth `T_ij` (mapping camera-`i` points into camera `j`):
//!
//! - 3D error: `|T_ij x_i - x_j|`, reported in centimetres;
//! - 2D error: `|pi_j(T_ij x_i) - pi_j(x_j)|` in pixels, with `pi_j` the target camera's
//!   projection. When `T_ij x_i` (or `x_j`) lies on or behind the target camera's image
//!   plane the 2D error does not exist: such a correspondence counts as a 2D outlier at
//!   every threshold and is left out of the 2D mean and median (see
//!   [`CorrespondenceSummary::behind_camera`]).
//!
//! Only the `K` most confident correspondences are evaluated ([`DEFAULT_TOP_K`] = 500 in
//! the protocol); all of them when there are fewer.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use super::summary::{ErrorSummary, summarize_with_failures};
use crate::{GeometryError, PinholeCamera, Se3};

/// The number of most confident correspondences the protocol evaluates.
pub const DEFAULT_TOP_K: usize = 500;

/// 3D inlier thresholds in centimetres.
pub const CORRESPONDENCE_3D_THRESHOLDS_CM: [f64; 3] = [1.0, 5.0, 10.0];

/// 2D inlier thresholds in pixels.
pub const CORRESPONDENCE_2D_THRESHOLDS_PX: [f64; 3] = [1.0, 2.0, 5.0];

/// Errors of the evaluated correspondences of one frame pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CorrespondenceSummary {
    /// How many correspondences were evaluated (`min(K, n)`).
    pub evaluated: usize,
    /// 3D errors in centimetres; accuracies are the inlier percentages at 1/5/10 cm.
    pub error_3d_cm: ErrorSummary,
    /// 2D errors in pixels over the projectable correspondences; accuracies are inlier
    /// percentages at 1/2/5 px over all evaluated ones. `None` when none is projectable.
    pub error_2d_px: Option<ErrorSummary>,
    /// Evaluated correspondences with no 2D error (a point on or behind the target
    /// camera's image plane).
    pub behind_camera: usize,
}

/// Evaluates the `top_k` most confident correspondences `source[k] <-> target[k]`.
///
/// `source` holds points in camera `i`, `target` points in camera `j` (metres),
/// `t_ij_gt` is the ground-truth relative pose `T_ij = inv(T_wc_j) * T_wc_i` (camera `i`
/// into camera `j`), and `target_camera` the intrinsics of camera `j`. Ties in confidence
/// keep the input order. Rejects empty input, mismatched lengths, `top_k == 0` and
/// non-finite points or confidences.
pub fn correspondence_errors(
    source: &[Point3<f64>],
    target: &[Point3<f64>],
    confidence: &[f64],
    t_ij_gt: &Se3,
    target_camera: &PinholeCamera,
    top_k: usize,
) -> Result<CorrespondenceSummary, GeometryError> {
    if source.is_empty() {
        return Err(GeometryError::EmptyInput {
            what: "correspondences",
        });
    }
    for (what, len) in [
        ("target points", target.len()),
        ("confidences", confidence.len()),
    ] {
        if len != source.len() {
            return Err(GeometryError::LengthMismatch {
                what,
                expected: source.len(),
                found: len,
            });
        }
    }
    if top_k == 0 {
        return Err(GeometryError::InvalidValue {
            what: "top_k",
            value: 0.0,
            reason: "at least one correspondence must be evaluated",
        });
    }
    check_points("source points", source)?;
    check_points("target points", target)?;
    if let Some(index) = confidence.iter().position(|c| !c.is_finite()) {
        return Err(GeometryError::NonFiniteAt {
            what: "confidences",
            index,
        });
    }
    let pose = t_ij_gt.to_matrix4();
    if pose.iter().any(|v| !v.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "ground-truth relative pose",
        });
    }

    let mut order: Vec<usize> = (0..source.len()).collect();
    // Stable sort: equal confidences keep their input order.
    order.sort_by(|&a, &b| confidence[b].total_cmp(&confidence[a]));
    order.truncate(top_k);

    let mut err3d = Vec::with_capacity(order.len());
    let mut err2d = Vec::with_capacity(order.len());
    let mut behind = 0;
    for &k in &order {
        let moved = t_ij_gt.transform_point(&source[k]);
        err3d.push((moved - target[k]).norm() * 100.0);
        match (
            target_camera.project(&moved),
            target_camera.project(&target[k]),
        ) {
            (Some(a), Some(b)) => err2d.push((a - b).norm()),
            _ => behind += 1,
        }
    }
    let error_3d_cm = summarize_with_failures(&err3d, 0, &CORRESPONDENCE_3D_THRESHOLDS_CM)?;
    let error_2d_px = if err2d.is_empty() {
        None
    } else {
        Some(summarize_with_failures(
            &err2d,
            behind,
            &CORRESPONDENCE_2D_THRESHOLDS_PX,
        )?)
    };
    Ok(CorrespondenceSummary {
        evaluated: order.len(),
        error_3d_cm,
        error_2d_px,
        behind_camera: behind,
    })
}

fn check_points(what: &'static str, points: &[Point3<f64>]) -> Result<(), GeometryError> {
    match points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        Some(index) => Err(GeometryError::NonFiniteAt { what, index }),
        None => Ok(()),
    }
}
