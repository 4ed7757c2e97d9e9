//! Pose and camera math for anchorreg, written by hand and testable without any
//! neural-network runtime.
//!
//! Conventions shared by the whole workspace:
//! - `T_wc_i` is frame `i`'s camera-to-world pose.
//! - The relative pose `T_ij = inv(T_wc_j) * T_wc_i` maps points of camera `i` into
//!   camera `j`: `x_j = T_ij * x_i`.
//! - A twist `xi` in se(3) is stored translation first, `xi = [v; omega]`, and pose
//!   updates are applied by the right retraction `T * Exp(xi)`.
//! - Gradients with respect to a pose are [`PoseGrad`]s: `dL/dR` (3x3, `R` as an
//!   unconstrained matrix) and `dL/dt`; [`PoseGrad::right_tangent`] converts to a twist.
//!
//! Modules: [`so3`] and [`se3`] (Lie groups, Jacobians, VJPs), [`rot6d`] (6D rotations),
//! [`quaternion`] (quaternions, TUM lines), [`kabsch`] (weighted Kabsch and its VJP),
//! [`camera`] (pinhole camera), [`sampson`] (the geometric cost and its VJP), [`lm`]
//! (anchor refinement), [`sync`] (transformation synchronization), [`icp`] (dense
//! point-to-plane refinement on depth maps), [`metrics`]
//! (registration metrics), [`numdiff`] (finite-difference checks).

pub mod camera;
pub mod error;
pub mod icp;
pub mod kabsch;
pub mod lm;
pub mod metrics;
pub mod numdiff;
pub mod quaternion;
pub mod rot6d;
pub mod sampson;
pub mod se3;
#[cfg(feature = "serde")]
mod serde_se3;
pub mod so3;
pub mod sync;

pub use camera::{DepthPoints, PinholeCamera};
pub use error::GeometryError;
pub use quaternion::TumPose;
pub use se3::{PoseGrad, Se3, Twist};
pub use so3::So3;
