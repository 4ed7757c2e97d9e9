//! Registration metrics of the UR&R / SyncMatch evaluation protocol.
//!
//! This module owns the numbers the evaluation reports:
//!
//! - [`pose`]: rotation error in degrees, `acos(clamp((tr(R R_gt^T) - 1) / 2, -1, 1))`,
//!   and translation error `|t - t_gt|` in centimetres (poses are in metres);
//! - [`summary`]: mean, median and accuracy (percentage of errors `<=` a threshold) of a
//!   list of errors, with the protocol's thresholds (5/10/45 degrees, 5/10/25 cm);
//! - [`correspondence`]: 3D error (cm) and 2D reprojection error (px) of the `K` most
//!   confident correspondences under the ground-truth relative pose, with inlier
//!   percentages at 1/5/10 cm and 1/2/5 px;
//! - [`chamfer`]: the chamfer distance between two point clouds, with the nearest
//!   neighbours found by the kd-tree of [`kdtree`].
//!
//! Every function rejects empty or non-finite input with a typed [`GeometryError`].
//!
//! [`GeometryError`]: crate::GeometryError

pub mod chamfer;
pub mod correspondence;
pub mod kdtree;
pub mod pose;
pub mod summary;

pub use chamfer::{ChamferDistance, aligned_chamfer_distance, chamfer_distance};
pub use correspondence::{
    CORRESPONDENCE_2D_THRESHOLDS_PX, CORRESPONDENCE_3D_THRESHOLDS_CM, CorrespondenceSummary,
    DEFAULT_TOP_K, correspondence_errors,
};
pub use kdtree::KdTree3;
pub use pose::{PoseError, pose_error, rotation_error_deg, translation_error_cm};
pub use summary::{
    Accuracy, ErrorSummary, PoseSummary, ROTATION_THRESHOLDS_DEG, TRANSLATION_THRESHOLDS_CM,
    median, summarize, summarize_pose_errors,
};
