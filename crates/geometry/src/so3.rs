//! The rotation group SO(3), stored as an orthonormal 3x3 matrix: `hat`/`vee`,
//! `Exp`/`Log` accurate near the identity and near `pi`, the left and right Jacobians
//! and their inverses, and the vector-Jacobian product of `Exp`.
//!
//! With `W = hat(w)` and `theta = |w|`:
//!
//! - `Exp(w) = I + sin(theta)/theta W + (1 - cos(theta))/theta^2 W^2` (Rodrigues),
//! - `J_l(w) = I + (1 - cos(theta))/theta^2 W + (theta - sin(theta))/theta^3 W^2`,
//! - `J_r(w) = J_l(-w) = J_l(w)^T`, so that `Exp(w + d) ~ Exp(w) Exp(J_r(w) d)`
//!   and `Exp(w + d) ~ Exp(J_l(w) d) Exp(w)`.
//!
//! Every coefficient switches to its Taylor series below `theta = 0.1` (where the
//! closed forms cancel catastrophically), so results are accurate to a few ulps at
//! every angle. `Log` reads the angle with `atan2` and, for angles within `~0.32` rad of
//! `pi`, the axis from the symmetric part `(R + R^T)/2 = cos(theta) I + (1 - cos(theta)) a a^T`.

use nalgebra::{Matrix3, Vector3};

use crate::GeometryError;

/// Below this angle every coefficient uses its Taylor series.
const TAYLOR_THETA: f64 = 0.1;

/// Below this value of `cos(theta)` (about 0.32 rad from `pi`) `Log` reads the axis from
/// the symmetric part of `R`.
const NEAR_PI_COS: f64 = -0.95;

/// The skew-symmetric matrix `[w]_x` with `[w]_x v = w x v`.
pub fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// The inverse of [`hat`] on the skew-symmetric part: `vee(M) = (M_32, M_13, M_21)`
/// for skew `M`; for a general `M` it returns `vee((M - M^T)/2)`.
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    0.5 * Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    )
}

/// `<A, hat(u)>_F = u . skew_grad(A)`: maps a Euclidean gradient with respect to a skew
/// matrix `hat(u)` to the gradient with respect to `u`. Equals `2 vee(A)`.
pub(crate) fn skew_grad(a: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        a[(2, 1)] - a[(1, 2)],
        a[(0, 2)] - a[(2, 0)],
        a[(1, 0)] - a[(0, 1)],
    )
}

/// Coefficients of the Rodrigues-type series at angle `theta`:
/// `a = sin(t)/t`, `b = (1 - cos(t))/t^2`, `c = (t - sin(t))/t^3`, and the
/// derivatives `db = b'(t)/t`, `dc = c'(t)/t` used by the Jacobian of `J_l(w) v`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Coeffs {
    pub a: f64,
    pub b: f64,
    pub c: f64,
    pub db: f64,
    pub dc: f64,
}

impl Coeffs {
    pub(crate) fn new(theta: f64) -> Self {
        let t2 = theta * theta;
        if theta < TAYLOR_THETA {
            // Truncation error below 1e-16 relative for theta < 0.1.
            let t4 = t2 * t2;
            let t6 = t4 * t2;
            let t8 = t4 * t4;
            Self {
                a: 1.0 - t2 / 6.0 + t4 / 120.0 - t6 / 5040.0 + t8 / 362_880.0,
                b: 0.5 - t2 / 24.0 + t4 / 720.0 - t6 / 40_320.0 + t8 / 3_628_800.0,
                c: 1.0 / 6.0 - t2 / 120.0 + t4 / 5040.0 - t6 / 362_880.0 + t8 / 39_916_800.0,
                db: -1.0 / 12.0 + t2 / 180.0 - t4 / 6720.0 + t6 / 453_600.0,
                dc: -1.0 / 60.0 + t2 / 1260.0 - t4 / 60_480.0 + t6 / 4_989_600.0,
            }
        } else {
            let s = theta.sin();
            let half = (0.5 * theta).sin();
            let one_minus_cos = 2.0 * half * half;
            let t3 = t2 * theta;
            let t4 = t2 * t2;
            Self {
                a: s / theta,
                b: one_minus_cos / t2,
                c: (theta - s) / t3,
                db: (theta * s - 2.0 * one_minus_cos) / t4,
                dc: (one_minus_cos * theta - 3.0 * (theta - s)) / (t4 * theta),
            }
        }
    }
}

/// The left Jacobian `J_l(w)` of SO(3): `Exp(w + d) ~ Exp(J_l(w) d) Exp(w)`.
pub fn left_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let k = Coeffs::new(w.norm());
    let wh = hat(w);
    Matrix3::identity() + k.b * wh + k.c * wh * wh
}

/// The right Jacobian `J_r(w) = J_l(-w)`: `Exp(w + d) ~ Exp(w) Exp(J_r(w) d)`.
pub fn right_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    left_jacobian(&-w)
}

/// The inverse left Jacobian
/// `J_l(w)^-1 = I - W/2 + (1/theta^2 - (1 + cos(theta)) / (2 theta sin(theta))) W^2`.
/// Finite for `theta < 2 pi`; at `theta = pi` the last coefficient is `1/pi^2`.
pub fn left_jacobian_inverse(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta = w.norm();
    let wh = hat(w);
    let e = if theta < TAYLOR_THETA {
        let t2 = theta * theta;
        1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30_240.0 + t2 * t2 * t2 / 1_209_600.0
    } else {
        // (1 + cos)/(2 sin) = cot(theta/2) / 2, well defined at theta = pi.
        let half = 0.5 * theta;
        1.0 / (theta * theta) - half.cos() / (2.0 * theta * half.sin())
    };
    Matrix3::identity() - 0.5 * wh + e * wh * wh
}

/// The inverse right Jacobian `J_r(w)^-1 = J_l(-w)^-1`.
pub fn right_jacobian_inverse(w: &Vector3<f64>) -> Matrix3<f64> {
    left_jacobian_inverse(&-w)
}

/// `d (J_l(w) v) / d w`, the 3x3 Jacobian of the SE(3) translation `t = J_l(w) v`
/// with respect to the rotation vector.
///
/// With `J_l(w) v = v + b(theta) w x v + c(theta) w x (w x v)`:
/// `D = (w x v) (b'/theta) w^T - b [v]_x + (w x (w x v)) (c'/theta) w^T
///      + c ((w . v) I + w v^T - 2 v w^T)`.
pub(crate) fn left_jacobian_times_vector_derivative(
    w: &Vector3<f64>,
    v: &Vector3<f64>,
) -> Matrix3<f64> {
    let k = Coeffs::new(w.norm());
    let wxv = w.cross(v);
    let wxwxv = w.cross(&wxv);
    wxv * (k.db * w.transpose()) - k.b * hat(v)
        + wxwxv * (k.dc * w.transpose())
        + k.c * (Matrix3::identity() * w.dot(v) + w * v.transpose() - 2.0 * v * w.transpose())
}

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

    /// The nearest rotation to `m` in the Frobenius norm (`U diag(1, 1, det(U V^T)) V^T`
    /// from the SVD of `m`); for re-orthonormalizing after many compositions.
    pub fn from_matrix_nearest(m: &Matrix3<f64>) -> Result<Self, GeometryError> {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(GeometryError::NonFinite {
                what: "matrix to orthonormalize",
            });
        }
        let svd = m.svd(true, true);
        let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
            return Err(GeometryError::NonFinite {
                what: "SVD of the matrix to orthonormalize",
            });
        };
        let mut d = Matrix3::identity();
        if (u * v_t).determinant() < 0.0 {
            d[(2, 2)] = -1.0;
        }
        Ok(Self {
            matrix: u * d * v_t,
        })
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

    /// The adjoint `Ad_R = R`: `R Exp(w) R^T = Exp(R w)`.
    pub fn adjoint(&self) -> Matrix3<f64> {
        self.matrix
    }

    /// The exponential map (Rodrigues' formula) of a rotation vector `w` (axis times angle).
    ///
    /// ```
    /// # use anchorreg_geometry::So3;
    /// # use approx::assert_relative_eq;
    /// # use nalgebra::Vector3;
    /// let w = Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2);
    /// let r = So3::exp(&w);
    /// assert_relative_eq!(r.act(&Vector3::x()), Vector3::y(), epsilon = 1e-12);
    /// assert_relative_eq!(r.log(), w, epsilon = 1e-12);
    /// ```
    pub fn exp(w: &Vector3<f64>) -> Self {
        let k = Coeffs::new(w.norm());
        let wh = hat(w);
        Self {
            matrix: Matrix3::identity() + k.a * wh + k.b * wh * wh,
        }
    }

    /// The logarithm: the rotation vector `w` with `|w| <= pi` and `Exp(w) = R`.
    /// At exactly `pi` either of the two antipodal vectors may be returned.
    pub fn log(&self) -> Vector3<f64> {
        let r = &self.matrix;
        // 2 sin(theta) a = vee-part of (R - R^T); 2 cos(theta) + 1 = tr(R).
        let s2 = Vector3::new(
            r[(2, 1)] - r[(1, 2)],
            r[(0, 2)] - r[(2, 0)],
            r[(1, 0)] - r[(0, 1)],
        );
        let sin_theta = 0.5 * s2.norm();
        let cos_theta = (0.5 * (r.trace() - 1.0)).clamp(-1.0, 1.0);
        let theta = sin_theta.atan2(cos_theta);
        if cos_theta > NEAR_PI_COS {
            // theta / sin(theta), Taylor below 0.1 rad.
            let k = Coeffs::new(theta);
            return 0.5 / k.a * s2;
        }
        // Near pi: a a^T = ((R + R^T)/2 - cos I) / (1 - cos); take the largest column.
        let sym = 0.5 * (r + r.transpose());
        let denom = 1.0 - cos_theta;
        let aat = (sym - Matrix3::identity() * cos_theta) / denom;
        let k = (0..3)
            .max_by(|&i, &j| aat[(i, i)].total_cmp(&aat[(j, j)]))
            .unwrap_or(0);
        let col: Vector3<f64> = aat.column(k).into_owned();
        let mut axis = col / col.norm().max(f64::MIN_POSITIVE);
        if axis.dot(&s2) < 0.0 {
            axis = -axis;
        }
        theta * axis
    }

    /// The rotation angle in `[0, pi]`.
    pub fn angle(&self) -> f64 {
        self.log().norm()
    }

    /// The vector-Jacobian product of `Exp` at `w`: given `G = dL/dR` (the Euclidean
    /// gradient of a loss with respect to the matrix `R = Exp(w)`), returns `dL/dw`.
    ///
    /// `dR = R hat(J_r(w) dw)`, so `dL/dw = J_r(w)^T skew_grad(R^T G)` with
    /// `skew_grad(A) = 2 vee(A)`.
    pub fn exp_vjp(w: &Vector3<f64>, d_rotation: &Matrix3<f64>) -> Vector3<f64> {
        let r = Self::exp(w);
        right_jacobian(w).transpose() * skew_grad(&(r.matrix.transpose() * d_rotation))
    }

    /// Projects a Euclidean gradient `G = dL/dR` onto the right-perturbation tangent at
    /// `R`: the gradient of `w -> L(R Exp(w))` at `w = 0`, i.e. `skew_grad(R^T G)`.
    pub fn right_tangent_gradient(&self, d_rotation: &Matrix3<f64>) -> Vector3<f64> {
        skew_grad(&(self.matrix.transpose() * d_rotation))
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

impl std::ops::Mul<Vector3<f64>> for So3 {
    type Output = Vector3<f64>;
    fn mul(self, rhs: Vector3<f64>) -> Vector3<f64> {
        self.matrix * rhs
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::PI;

    fn random_unit(rng: &mut ChaCha8Rng) -> Vector3<f64> {
        loop {
            let v = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let n = v.norm();
            if n > 0.1 && n < 1.0 {
                return v / n;
            }
        }
    }

    #[test]
    fn coefficients_are_continuous_at_the_taylor_switch() {
        let lo = Coeffs::new(TAYLOR_THETA * (1.0 - 1e-12));
        let hi = Coeffs::new(TAYLOR_THETA * (1.0 + 1e-12));
        for (x, y) in [
            (lo.a, hi.a),
            (lo.b, hi.b),
            (lo.c, hi.c),
            (lo.db, hi.db),
            (lo.dc, hi.dc),
        ] {
            assert_relative_eq!(x, y, max_relative = 1e-10);
        }
    }

    #[test]
    fn exp_log_round_trip_over_all_angles() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let angles = [
            0.0,
            1e-12,
            1e-8,
            1e-4,
            0.05,
            0.0999,
            0.1001,
            0.5,
            1.0,
            2.0,
            2.8,
            3.0,
            PI - 1e-3,
            PI - 1e-6,
            PI - 1e-9,
        ];
        for &theta in &angles {
            for _ in 0..8 {
                let w = theta * random_unit(&mut rng);
                let r = So3::exp(&w);
                let err = (r.matrix.transpose() * r.matrix - Matrix3::identity()).norm();
                assert!(err < 1e-14, "orthogonality {err} at theta {theta}");
                let back = r.log();
                assert_relative_eq!(back, w, epsilon = 1e-10);
            }
        }
    }

    #[test]
    fn log_at_exactly_pi_returns_an_antipodal_axis() {
        let w = Vector3::new(0.0, PI, 0.0);
        let r = So3::exp(&w);
        let back = r.log();
        assert_relative_eq!(back.norm(), PI, epsilon = 1e-12);
        assert_relative_eq!(So3::exp(&back).matrix, r.matrix, epsilon = 1e-12);
    }

    #[test]
    fn jacobian_inverse_is_the_inverse() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for &theta in &[0.0, 1e-6, 0.05, 0.5, 2.0, PI - 1e-4] {
            let w = theta * random_unit(&mut rng);
            let prod = left_jacobian(&w) * left_jacobian_inverse(&w);
            assert_relative_eq!(prod, Matrix3::identity(), epsilon = 1e-12);
            let prod = right_jacobian(&w) * right_jacobian_inverse(&w);
            assert_relative_eq!(prod, Matrix3::identity(), epsilon = 1e-12);
        }
    }

    #[test]
    fn nearest_rotation_fixes_a_perturbed_matrix() {
        let r = So3::exp(&Vector3::new(0.3, -0.2, 1.0));
        let noisy = r.matrix + Matrix3::from_element(1e-3);
        let fixed = So3::from_matrix_nearest(&noisy).unwrap();
        assert!(So3::from_matrix(*fixed.matrix()).is_ok());
        assert_relative_eq!(fixed.matrix, r.matrix, epsilon = 5e-3);
    }
}
