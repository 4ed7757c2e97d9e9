//! Rotation and translation errors of an estimated pose against the ground truth.

use nalgebra::Vector3;
use serde::Serialize;

use crate::{GeometryError, Se3, So3};

/// The errors of one estimated pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PoseError {
    /// Rotation error in degrees, in `[0, 180]`.
    pub rotation_deg: f64,
    /// Translation error in centimetres.
    pub translation_cm: f64,
}

/// The angle of `R R_gt^T` in degrees: `acos(clamp((tr(R R_gt^T) - 1) / 2, -1, 1))`.
///
/// ```
/// # use anchorreg_geometry::{So3, metrics::rotation_error_deg};
/// # use nalgebra::Matrix3;
/// let rz90 = So3::from_matrix(Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)).unwrap();
/// let err = rotation_error_deg(&rz90, &So3::identity()).unwrap();
/// approx::assert_relative_eq!(err, 90.0, epsilon = 1e-12);
/// ```
pub fn rotation_error_deg(estimate: &So3, truth: &So3) -> Result<f64, GeometryError> {
    let (r, g) = (estimate.matrix(), truth.matrix());
    if r.iter().chain(g.iter()).any(|v| !v.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "rotation passed to rotation_error_deg",
        });
    }
    // tr(R G^T) = sum_ab R_ab G_ab: no product matrix needed.
    let trace = r.component_mul(g).sum();
    let cos = ((trace - 1.0) / 2.0).clamp(-1.0, 1.0);
    Ok(cos.acos().to_degrees())
}

/// `|t - t_gt|` in centimetres, for translations given in metres.
pub fn translation_error_cm(
    estimate: &Vector3<f64>,
    truth: &Vector3<f64>,
) -> Result<f64, GeometryError> {
    if estimate.iter().chain(truth.iter()).any(|v| !v.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "translation passed to translation_error_cm",
        });
    }
    Ok((estimate - truth).norm() * 100.0)
}

/// The rotation and translation errors of an estimated pose against the ground truth.
///
/// Both poses must follow the same convention; for pairwise registration they are
/// relative poses `T_ij = inv(T_wc_j) * T_wc_i` mapping camera-`i` points into camera `j`,
/// with translations in metres.
pub fn pose_error(estimate: &Se3, truth: &Se3) -> Result<PoseError, GeometryError> {
    Ok(PoseError {
        rotation_deg: rotation_error_deg(&estimate.rotation, &truth.rotation)?,
        translation_cm: translation_error_cm(&estimate.translation, &truth.translation)?,
    })
}
