//! The rotation group SO(3), stored as an orthonormal 3x3 matrix.

use nalgebra::Matrix3;
use nalgebra::Vector3;

use crate::GeometryError;

/// A rotation, stored as an orthonormal matrix with determinant +1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct So3 {
    matrix: Matrix3<f64>,
}

impl So3 {
    /// The identity rotation.
    pub fn identity() -> Self {
        Self {
            matrix: Matrix3::identity(),
        }
    }

    /// Wraps a matrix, checking that it is a rotation to within `1e-6`.
    pub fn from_matrix(matrix: Matrix3<f64>) -> Result<Self, GeometryError> {
        if matrix.iter().any(|v| !v.is_finite()) {
            return Err(GeometryError::NonFinite {
                what: "rotation matrix",
            });
        }
        let orthogonality_error = (matrix.transpose() * matrix - Matrix3::identity()).norm();
        let determinant = matrix.determinant();
        if orthogonality_error > 1e-6 || (determinant - 1.0).abs() > 1e-6 {
            return Err(GeometryError::NotARotation {
                orthogonality_error,
                determinant,
            });
        }
        Ok(Self { matrix })
    }

    /// Wraps a matrix the caller knows to be a rotation (no check).
    pub fn from_matrix_unchecked(matrix: Matrix3<f64>) -> Self {
        Self { matrix }
    }

    /// The rotation matrix.
    pub fn matrix(&self) -> &Matrix3<f64> {
        &self.matrix
    }

    /// The inverse rotation (the transpose).
    pub fn inverse(&self) -> Self {
        Self {
            matrix: self.matrix.transpose(),
        }
    }

    /// Rotates a vector.
    pub fn act(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.matrix * v
    }
}

impl std::ops::Mul for So3 {
    type Output = So3;
    fn mul(self, rhs: So3) -> So3 {
        So3 {
            matrix: self.matrix * rhs.matrix,
        }
    }
}
