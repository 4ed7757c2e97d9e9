//! The error type of the geometry crate.

/// Everything that can go wrong in the geometry crate, with the offending value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// A value that must be finite was NaN or infinite.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which input held the value.
        what: &'static str,
    },
    /// A matrix that must be a rotation is not orthonormal with determinant +1.
    #[error(
        "not a rotation matrix (orthogonality error {orthogonality_error:.3e}, det {determinant:.6})"
    )]
    NotARotation {
        /// `|R^T R - I|_F`.
        orthogonality_error: f64,
        /// `det(R)`.
        determinant: f64,
    },
    /// Camera intrinsics that cannot describe a pinhole camera.
    #[error("invalid intrinsics: {reason}")]
    InvalidIntrinsics {
        /// What is wrong with them.
        reason: String,
    },
}
