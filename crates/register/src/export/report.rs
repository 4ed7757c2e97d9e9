//! The JSON record of one registration, as `anchorreg register` prints it.
//!
//! ```json
//! {
//!   "schema_version": 1,
//!   "convention": "T_ij maps source-camera points into the target camera: x_target = T_ij * x_source",
//!   "status": "ok",            // or "degenerate" / "failed", with a "reason"
//!   "t_ij": {
//!     "matrix": [[r00, r01, r02, tx], [..], [..], [0, 0, 0, 1]],
//!     "quaternion_xyzw": [qx, qy, qz, qw],
//!     "translation_m": [tx, ty, tz]
//!   },
//!   "confidence": 0.93, "inlier_fraction": 0.97, "correspondences": 312,
//!   "times_s": { "load": .., "model": .., "prepare": .., "features": .., "coarse": ..,
//!                "fine": .., "pose": .., "register": .., "total": .. },
//!   ...
//! }
//! ```
//!
//! The matrix is row-major and homogeneous; the quaternion is Hamilton, scalar last
//! (`x, y, z, w`, as in TUM files) with `w >= 0`; translation in metres.

use std::collections::BTreeMap;

use anchorreg_geometry::Se3;
use anchorreg_geometry::metrics::pose_error;
use serde::{Deserialize, Serialize};

use crate::RegisterError;
use crate::registrar::{Correspondence, Registration, RegistrationStatus, RegistrationTimes};

/// The version of the report's layout: raised whenever a field changes meaning or goes
/// away (a new field keeps it).
pub const REPORT_SCHEMA_VERSION: u32 = 1;

/// The sentence every report carries, so that a reader never guesses the direction.
pub const CONVENTION: &str =
    "T_ij maps source-camera points into the target camera: x_target = T_ij * x_source";

/// Seconds per stage: reading the inputs, loading the model, the registration call, and
/// the registrar's own stages ([`RegistrationTimes`], by field name: `prepare`,
/// `features`, `coarse`, `fine`, `pose`, ...).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ReportTimes {
    /// Reading and decoding the input files.
    pub load: f64,
    /// Loading the network.
    pub model: f64,
    /// The whole registration call (its stages sum to about this).
    pub register: f64,
    /// Everything, writing outputs included where the caller measures it.
    pub total: f64,
    /// The registrar's stages, by the field names of [`RegistrationTimes`].
    #[serde(flatten)]
    pub stages: BTreeMap<String, f64>,
}

impl ReportTimes {
    /// The registrar's stages, and their sum as `register`; the rest stays zero for the
    /// caller to fill.
    pub fn from_registration(times: &RegistrationTimes) -> Self {
        // Through serde so that stages the registrar adds later appear without a change here.
        let stages: BTreeMap<String, f64> = serde_json::to_value(times)
            .ok()
            .and_then(|v| serde_json::from_value(v).ok())
            .unwrap_or_default();
        Self {
            register: stages.values().sum(),
            stages,
            ..Self::default()
        }
    }
}

/// A frame as the report names it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameJson {
    /// The frame's name (file stem or dataset name).
    pub name: String,
    /// Its position in the dataset, where it came from one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub index: Option<usize>,
    /// Its timestamp in seconds (or frame id).
    pub timestamp: f64,
    /// Image width and height.
    pub size: [u32; 2],
}

/// The pose against a ground truth, where the dataset has poses for both frames.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthJson {
    /// The ground-truth `T_ij`.
    pub t_ij: Se3,
    /// Angle of `R_gt^T R_est`, degrees.
    pub rotation_error_deg: f64,
    /// `|t_est - t_gt|`, metres.
    pub translation_error_m: f64,
}

impl GroundTruthJson {
    /// Errors of `estimate` against `truth` (both `T_ij`); an error where either pose is
    /// not finite.
    pub fn new(estimate: &Se3, truth: &Se3) -> Result<Self, RegisterError> {
        let error = pose_error(estimate, truth).map_err(RegisterError::geometry("pose error"))?;
        Ok(Self {
            t_ij: *truth,
            rotation_error_deg: error.rotation_deg,
            translation_error_m: error.translation_cm / 100.0,
        })
    }
}

/// The report of one registration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairReport {
    /// [`REPORT_SCHEMA_VERSION`].
    pub schema_version: u32,
    /// [`CONVENTION`].
    pub convention: String,
    /// How the pose was reached (`ok`, `degenerate` or `failed`, with the reason); a
    /// failed registration's `t_ij` is the identity and no estimate.
    #[serde(flatten)]
    pub status: RegistrationStatus,
    /// The source frame `i`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<FrameJson>,
    /// The target frame `j`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<FrameJson>,
    /// `T_ij`, mapping source-camera points into the target camera.
    pub t_ij: Se3,
    /// Pose confidence in `[0, 1]` (see [`crate::registrar`]).
    pub confidence: f64,
    /// Fraction of the correspondence mass within the registrar's inlier threshold.
    pub inlier_fraction: f64,
    /// Number of correspondences the pose rests on.
    pub correspondences: usize,
    /// Which model registered the pair (`default` or a checkpoint path).
    #[serde(default)]
    pub model: String,
    /// Seconds per stage.
    pub times_s: ReportTimes,
    /// Errors against the dataset's poses, where it has them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_truth: Option<GroundTruthJson>,
    /// The correspondences themselves, where asked for.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matches: Option<Vec<CorrespondenceJson>>,
    /// What the optional dense refinement did (whether it replaced the pose, the overlap
    /// before and after), where it was asked for.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refinement: Option<crate::refine::RefinementReport>,
}

/// One correspondence in a report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorrespondenceJson {
    /// Pixel in the source image.
    pub source_pixel: [f64; 2],
    /// Pixel in the target image.
    pub target_pixel: [f64; 2],
    /// Point in the source camera, metres.
    pub source_point: [f64; 3],
    /// Point in the target camera, metres.
    pub target_point: [f64; 3],
    /// Confidence in `[0, 1]`.
    pub confidence: f64,
}

impl From<&Correspondence> for CorrespondenceJson {
    fn from(c: &Correspondence) -> Self {
        Self {
            source_pixel: c.source_pixel,
            target_pixel: c.target_pixel,
            source_point: c.source_point,
            target_point: c.target_point,
            confidence: c.confidence,
        }
    }
}

impl PairReport {
    /// The report of `registration`; frames, model, ground truth and the non-registrar
    /// times are left for the caller to fill.
    pub fn new(registration: &Registration) -> Self {
        Self {
            schema_version: REPORT_SCHEMA_VERSION,
            convention: CONVENTION.to_string(),
            status: registration.status.clone(),
            source: None,
            target: None,
            t_ij: registration.t_ij,
            confidence: registration.confidence,
            inlier_fraction: registration.inlier_fraction,
            correspondences: registration.correspondences.len(),
            model: String::new(),
            times_s: ReportTimes::from_registration(&registration.times),
            ground_truth: None,
            matches: None,
            refinement: registration.refinement.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use anchorreg_geometry::So3;
    use approx::assert_relative_eq;
    use nalgebra::Vector3;

    /// The three forms of a pose as a report writes them.
    #[derive(Deserialize)]
    struct PoseForms {
        matrix: [[f64; 4]; 4],
        quaternion_xyzw: [f64; 4],
        translation_m: [f64; 3],
    }

    #[test]
    fn the_three_forms_describe_one_pose() {
        let pose = Se3::new(
            So3::exp(&Vector3::new(0.3, -0.2, 0.9)),
            Vector3::new(0.5, -1.0, 2.0),
        );
        let json: PoseForms = serde_json::from_value(serde_json::to_value(pose).unwrap()).unwrap();
        let [x, y, z, w] = json.quaternion_xyzw;
        assert!(w >= 0.0);
        let r = So3::from_quaternion(w, x, y, z).unwrap();
        assert_relative_eq!(r.matrix(), pose.rotation.matrix(), epsilon = 1e-12);
        for row in 0..3 {
            assert_relative_eq!(json.matrix[row][3], json.translation_m[row]);
            for col in 0..3 {
                assert_relative_eq!(
                    json.matrix[row][col],
                    r.matrix()[(row, col)],
                    epsilon = 1e-12
                );
            }
        }
        assert_eq!(json.matrix[3], [0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn ground_truth_errors() {
        let truth = Se3::new(
            So3::exp(&Vector3::new(0.0, 0.1, 0.0)),
            Vector3::new(0.1, 0.0, 0.0),
        );
        let estimate = Se3::new(
            truth.rotation * So3::exp(&Vector3::new(0.0, 0.0, 2f64.to_radians())),
            Vector3::new(0.1, 0.03, 0.04),
        );
        let g = GroundTruthJson::new(&estimate, &truth).unwrap();
        assert_relative_eq!(g.rotation_error_deg, 2.0, epsilon = 1e-9);
        assert_relative_eq!(g.translation_error_m, 0.05, epsilon = 1e-12);
    }
}
