//! The rigid-motion group SE(3) and its twists.

use nalgebra::{Matrix4, Point3, Vector3, Vector6};

use crate::{GeometryError, So3};

/// A twist in se(3), translation first: `xi = [v; omega]`.
pub type Twist = Vector6<f64>;

/// A rigid motion `x -> R x + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Se3 {
    /// The rotation part `R`.
    pub rotation: So3,
    /// The translation part `t`.
    pub translation: Vector3<f64>,
}

impl Se3 {
    /// The identity motion.
    pub fn identity() -> Self {
        Self {
            rotation: So3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// Builds a motion from its parts.
    pub fn new(rotation: So3, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// Reads a homogeneous 4x4 matrix, checking the rotation block and the last row.
    pub fn from_matrix4(m: &Matrix4<f64>) -> Result<Self, GeometryError> {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(GeometryError::NonFinite {
                what: "4x4 pose matrix",
            });
        }
        let rotation = So3::from_matrix(m.fixed_view::<3, 3>(0, 0).into_owned())?;
        let translation = m.fixed_view::<3, 1>(0, 3).into_owned();
        Ok(Self {
            rotation,
            translation,
        })
    }

    /// The homogeneous 4x4 matrix.
    pub fn to_matrix4(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(self.rotation.matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// The inverse motion.
    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        Self {
            rotation: r_inv,
            translation: -(r_inv.act(&self.translation)),
        }
    }

    /// Applies the motion to a point.
    pub fn transform_point(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation.act(&p.coords) + self.translation)
    }

    /// The relative pose `T_ij = inv(T_wc_j) * T_wc_i` from two camera-to-world poses;
    /// it maps points of camera `i` into camera `j`.
    pub fn relative(t_wc_i: &Se3, t_wc_j: &Se3) -> Se3 {
        t_wc_j.inverse() * *t_wc_i
    }
}

impl std::ops::Mul for Se3 {
    type Output = Se3;
    fn mul(self, rhs: Se3) -> Se3 {
        Se3 {
            rotation: self.rotation * rhs.rotation,
            translation: self.rotation.act(&rhs.translation) + self.translation,
        }
    }
}
