//! The rigid-motion group SE(3), its twists, `Exp`/`Log`, the adjoint, the left and
//! right Jacobians, the right retraction `T * Exp(xi)` and the vector-Jacobian products
//! (VJPs) of `Exp`, the retraction, composition, inversion and the action on points.
//!
//! Twists are stored translation first, `xi = [v; omega]`. With `R = Exp_SO3(omega)`:
//! `Exp(xi) = (R, J_l(omega) v)` and `Log(R, t) = [J_l(omega)^-1 t; omega]`.
//!
//! Gradients with respect to a pose are carried as a [`PoseGrad`]: the Euclidean
//! gradients `dL/dR` (3x3, treating `R` as an unconstrained matrix) and `dL/dt`. Every VJP
//! in the crate (Kabsch, Sampson, this module) uses that form;
//! [`PoseGrad::right_tangent`] turns it into the gradient with respect to a right twist
//! perturbation `T * Exp(xi)` at `xi = 0`.

use nalgebra::{Matrix3, Matrix4, Matrix6, Point3, Vector3, Vector6};

use crate::GeometryError;
use crate::so3::{self, So3};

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

    /// The pose a `fraction` of the way from `self` to `other`, rotation and translation
    /// interpolated apart (as trajectory tools sample a motion-capture track):
    /// `R = R_0 Exp(a Log(R_0^T R_1))` (the slerp of the rotations) and
    /// `t = (1 - a) t_0 + a t_1`. `fraction` 0 gives `self`, 1 gives `other`.
    ///
    /// ```
    /// # use anchorreg_geometry::{Se3, So3};
    /// # use approx::assert_relative_eq;
    /// # use nalgebra::Vector3;
    /// let a = Se3::new(So3::identity(), Vector3::new(0.0, 0.0, 1.0));
    /// let b = Se3::new(So3::exp(&Vector3::new(0.0, 0.0, 0.4)), Vector3::new(2.0, 0.0, 1.0));
    /// let mid = a.interpolate(&b, 0.25);
    /// assert_relative_eq!(mid.rotation.log(), Vector3::new(0.0, 0.0, 0.1), epsilon = 1e-12);
    /// assert_relative_eq!(mid.translation, Vector3::new(0.5, 0.0, 1.0), epsilon = 1e-12);
    /// ```
    pub fn interpolate(&self, other: &Se3, fraction: f64) -> Se3 {
        let step = (self.rotation.inverse() * other.rotation).log() * fraction;
        Se3 {
            rotation: self.rotation * So3::exp(&step),
            translation: self.translation.lerp(&other.translation, fraction),
        }
    }
}

/// Euclidean gradient of a scalar loss with respect to a pose `(R, t)`: `dL/dR` with `R`
/// treated as an unconstrained 3x3 matrix, and `dL/dt`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseGrad {
    /// `dL/dR`, entry `(a, b)` is `dL/dR_ab`.
    pub d_rotation: Matrix3<f64>,
    /// `dL/dt`.
    pub d_translation: Vector3<f64>,
}

impl PoseGrad {
    /// The zero gradient.
    pub fn zeros() -> Self {
        Self {
            d_rotation: Matrix3::zeros(),
            d_translation: Vector3::zeros(),
        }
    }

    /// The gradient with respect to a right perturbation: `d/dxi L(T * Exp(xi))` at
    /// `xi = 0`, translation first. Since `T Exp(xi) ~ (R (I + [omega]_x), t + R v)`:
    /// `[R^T dL/dt; skew_grad(R^T dL/dR)]`.
    pub fn right_tangent(&self, pose: &Se3) -> Twist {
        let r = pose.rotation.matrix();
        let gv = r.transpose() * self.d_translation;
        let gw = pose.rotation.right_tangent_gradient(&self.d_rotation);
        Vector6::new(gv.x, gv.y, gv.z, gw.x, gw.y, gw.z)
    }
}

impl std::ops::Add for PoseGrad {
    type Output = PoseGrad;
    fn add(self, rhs: PoseGrad) -> PoseGrad {
        PoseGrad {
            d_rotation: self.d_rotation + rhs.d_rotation,
            d_translation: self.d_translation + rhs.d_translation,
        }
    }
}

impl std::ops::AddAssign for PoseGrad {
    fn add_assign(&mut self, rhs: PoseGrad) {
        self.d_rotation += rhs.d_rotation;
        self.d_translation += rhs.d_translation;
    }
}

/// The 4x4 matrix `hat(xi) = [[hat(omega), v], [0, 0]]` of a twist `xi = [v; omega]`.
pub fn hat(xi: &Twist) -> Matrix4<f64> {
    let mut m = Matrix4::zeros();
    m.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&so3::hat(&omega(xi)));
    m.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&translation_part(xi));
    m
}

/// The inverse of [`hat`]: reads `[v; omega]` from the top 3x4 block (skew part of the
/// rotation block).
pub fn vee(m: &Matrix4<f64>) -> Twist {
    let w = so3::vee(&m.fixed_view::<3, 3>(0, 0).into_owned());
    Vector6::new(m[(0, 3)], m[(1, 3)], m[(2, 3)], w.x, w.y, w.z)
}

/// The translation part `v` of a twist `[v; omega]`.
pub fn translation_part(xi: &Twist) -> Vector3<f64> {
    xi.fixed_rows::<3>(0).into_owned()
}

/// The rotation part `omega` of a twist `[v; omega]`.
pub fn omega(xi: &Twist) -> Vector3<f64> {
    xi.fixed_rows::<3>(3).into_owned()
}

/// Stacks `[v; omega]`.
pub fn twist(v: &Vector3<f64>, w: &Vector3<f64>) -> Twist {
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

fn blocks(a: &Matrix3<f64>, b: &Matrix3<f64>, d: &Matrix3<f64>) -> Matrix6<f64> {
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(a);
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(b);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(d);
    m
}

/// The SE(3) left Jacobian `[[J_l(omega), Q], [0, J_l(omega)]]`:
/// `Exp(xi + d) ~ Exp(J_l(xi) d) Exp(xi)`. `Q = d(J_l(omega) v)/d omega + [t]_x J_l(omega)`
/// with `t = J_l(omega) v` (equal to Barfoot's closed form).
pub fn left_jacobian(xi: &Twist) -> Matrix6<f64> {
    let v = translation_part(xi);
    let w = omega(xi);
    let jl = so3::left_jacobian(&w);
    let t = jl * v;
    let q = so3::left_jacobian_times_vector_derivative(&w, &v) + so3::hat(&t) * jl;
    blocks(&jl, &q, &jl)
}

/// The SE(3) right Jacobian `J_r(xi) = J_l(-xi)`: `Exp(xi + d) ~ Exp(xi) Exp(J_r(xi) d)`.
pub fn right_jacobian(xi: &Twist) -> Matrix6<f64> {
    left_jacobian(&-xi)
}

/// The inverse SE(3) left Jacobian `[[J^-1, -J^-1 Q J^-1], [0, J^-1]]`.
pub fn left_jacobian_inverse(xi: &Twist) -> Matrix6<f64> {
    let v = translation_part(xi);
    let w = omega(xi);
    let jl = so3::left_jacobian(&w);
    let jl_inv = so3::left_jacobian_inverse(&w);
    let t = jl * v;
    let q = so3::left_jacobian_times_vector_derivative(&w, &v) + so3::hat(&t) * jl;
    blocks(&jl_inv, &(-jl_inv * q * jl_inv), &jl_inv)
}

/// The inverse SE(3) right Jacobian `J_r(xi)^-1 = J_l(-xi)^-1`.
pub fn right_jacobian_inverse(xi: &Twist) -> Matrix6<f64> {
    left_jacobian_inverse(&-xi)
}

impl Se3 {
    /// The exponential map of a twist `xi = [v; omega]`: `(Exp(omega), J_l(omega) v)`.
    ///
    /// ```
    /// # use anchorreg_geometry::{Se3, Twist};
    /// # use approx::assert_relative_eq;
    /// # use nalgebra::{Point3, Vector3};
    /// // A quarter turn about z combined with a translation along the twist.
    /// let xi = Twist::new(0.3, -0.1, 0.5, 0.0, 0.0, std::f64::consts::FRAC_PI_2);
    /// let t = Se3::exp(&xi);
    /// assert_relative_eq!(t.log(), xi, epsilon = 1e-12);
    /// // The z axis is the rotation axis, so z-translation passes through unchanged.
    /// assert_relative_eq!(t.translation.z, 0.5, epsilon = 1e-12);
    /// let p = t.transform_point(&Point3::origin());
    /// assert_relative_eq!(p.coords, t.translation, epsilon = 1e-15);
    /// ```
    pub fn exp(xi: &Twist) -> Self {
        let v = translation_part(xi);
        let w = omega(xi);
        Self {
            rotation: So3::exp(&w),
            translation: so3::left_jacobian(&w) * v,
        }
    }

    /// The logarithm `[J_l(omega)^-1 t; omega]` with `|omega| <= pi`.
    pub fn log(&self) -> Twist {
        let w = self.rotation.log();
        let v = so3::left_jacobian_inverse(&w) * self.translation;
        twist(&v, &w)
    }

    /// The right retraction `T * Exp(xi)`, the workspace's pose update.
    pub fn retract(&self, xi: &Twist) -> Self {
        *self * Se3::exp(xi)
    }

    /// The twist `Log(inv(self) * other)`, so that `self.retract(&self.local(other)) = other`.
    pub fn local(&self, other: &Se3) -> Twist {
        (self.inverse() * *other).log()
    }

    /// The adjoint `Ad_T = [[R, [t]_x R], [0, R]]` (translation-first twists):
    /// `T Exp(xi) T^-1 = Exp(Ad_T xi)`.
    pub fn adjoint(&self) -> Matrix6<f64> {
        let r = self.rotation.matrix();
        blocks(r, &(so3::hat(&self.translation) * r), r)
    }

    /// Rotates a direction (no translation).
    pub fn transform_vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.rotation.act(v)
    }

    /// The VJP of `Exp` at `xi`: given the gradient `g` of the loss with respect to
    /// `Exp(xi) = (R, t)`, returns `dL/dxi = [J_l(omega)^T g_t;
    /// J_r(omega)^T skew_grad(R^T g_R) + (d(J_l(omega) v)/d omega)^T g_t]`.
    pub fn exp_vjp(xi: &Twist, g: &PoseGrad) -> Twist {
        let v = translation_part(xi);
        let w = omega(xi);
        let gv = so3::left_jacobian(&w).transpose() * g.d_translation;
        let gw = So3::exp_vjp(&w, &g.d_rotation)
            + so3::left_jacobian_times_vector_derivative(&w, &v).transpose() * g.d_translation;
        twist(&gv, &gw)
    }

    /// The VJP of the retraction `T' = T * Exp(xi)`: given `g = dL/dT'`, returns
    /// `(dL/dT, dL/dxi)`. With `Exp(xi) = (R_x, t_x)`: `dL/dR = g_R R_x^T + g_t t_x^T`,
    /// `dL/dt = g_t`, and `dL/dxi = exp_vjp(xi, (R^T g_R, R^T g_t))`.
    pub fn retract_vjp(&self, xi: &Twist, g: &PoseGrad) -> (PoseGrad, Twist) {
        let e = Se3::exp(xi);
        let (g_self, g_e) = Se3::compose_vjp(self, &e, g);
        (g_self, Se3::exp_vjp(xi, &g_e))
    }

    /// The VJP of `C = A * B`: given `g = dL/dC`, returns `(dL/dA, dL/dB)`.
    pub fn compose_vjp(a: &Se3, b: &Se3, g: &PoseGrad) -> (PoseGrad, PoseGrad) {
        let ra = a.rotation.matrix();
        let rb = b.rotation.matrix();
        let ga = PoseGrad {
            d_rotation: g.d_rotation * rb.transpose() + g.d_translation * b.translation.transpose(),
            d_translation: g.d_translation,
        };
        let gb = PoseGrad {
            d_rotation: ra.transpose() * g.d_rotation,
            d_translation: ra.transpose() * g.d_translation,
        };
        (ga, gb)
    }

    /// The VJP of `T^-1 = (R^T, -R^T t)`: given `g = dL/dT^-1`, returns `dL/dT`.
    pub fn inverse_vjp(&self, g: &PoseGrad) -> PoseGrad {
        let r = self.rotation.matrix();
        let t = &self.translation;
        PoseGrad {
            d_rotation: g.d_rotation.transpose() - t * (g.d_translation.transpose()),
            d_translation: -(r * g.d_translation),
        }
    }

    /// The VJP of `y = R x + t`: given `dL/dy`, returns `(dL/dT, dL/dx)`.
    pub fn transform_point_vjp(
        &self,
        x: &Point3<f64>,
        d_y: &Vector3<f64>,
    ) -> (PoseGrad, Vector3<f64>) {
        (
            PoseGrad {
                d_rotation: d_y * x.coords.transpose(),
                d_translation: *d_y,
            },
            self.rotation.matrix().transpose() * d_y,
        )
    }
}

impl std::ops::Mul<Point3<f64>> for Se3 {
    type Output = Point3<f64>;
    fn mul(self, rhs: Point3<f64>) -> Point3<f64> {
        self.transform_point(&rhs)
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
