//! Projection of a 3x3 block onto SO(3) and its vector-Jacobian product.
//!
//! With the SVD `A = U diag(s) V^T` and `S = diag(1, 1, det(U V^T))` (the sign placed on
//! the smallest singular value), the nearest rotation in the Frobenius norm is
//! `R = U S V^T`. Then `R^T A = V diag(h) V^T` is symmetric with `h = S s`.
//!
//! Differentiating `R^T A = (R^T A)^T` with `dR = R Omega` (`Omega` skew) gives
//! `Omega H + H Omega = R^T dA - dA^T R`; in the basis `V` this is diagonal:
//! `Omega'_kl = C'_kl / (h_k + h_l)`. Pulling a gradient `G = dL/dR` back through it:
//!
//! `dL/dA = R V [ (K - K^T) / (h_k + h_l) ] V^T` with `K = V^T R^T G V`
//!
//! (element-wise division, zero diagonal). It exists while every `h_k + h_l > 0`, i.e.
//! away from blocks whose two smallest signed singular values cancel (where the nearest
//! rotation is not unique). As in the Kabsch VJP, the denominators are clamped from below
//! at `1e-6 sigma_1` so that such blocks give a large but finite gradient instead of
//! stopping training; only a zero or non-finite block is refused.

use nalgebra::{Matrix3, Vector3};

/// Floor of the denominators `h_k + h_l`, relative to the largest singular value.
const GAP_RTOL: f64 = 1e-6;

/// A block projected onto SO(3), with what its VJP needs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Projection {
    /// The nearest rotation `R = U S V^T`.
    pub rotation: Matrix3<f64>,
    /// The right singular vectors `V`.
    v: Matrix3<f64>,
    /// The signed singular values `h = S s`.
    h: Vector3<f64>,
}

/// Projects `a` onto SO(3) (module docs). A zero or rank-deficient block still yields a
/// rotation, though not a unique one.
pub(crate) fn project_to_so3(a: &Matrix3<f64>) -> Projection {
    let svd = a.svd_unordered(true, true);
    // Both are requested above, so both are present.
    let u = svd.u.unwrap_or_else(Matrix3::identity);
    let v_t = svd.v_t.unwrap_or_else(Matrix3::identity);
    let s = svd.singular_values;
    let d = (u * v_t).determinant().signum();
    let k_min = s.imin();
    let mut sign = Vector3::new(1.0, 1.0, 1.0);
    if d < 0.0 {
        sign[k_min] = -1.0;
    }
    let rotation = u * Matrix3::from_diagonal(&sign) * v_t;
    Projection {
        rotation,
        v: v_t.transpose(),
        h: s.component_mul(&sign),
    }
}

impl Projection {
    /// `dL/dA` from `g = dL/dR` (module docs), with the denominators clamped at
    /// `1e-6 sigma_1`; `Err(sigma_1)` for a zero or non-finite block.
    pub(crate) fn vjp(&self, g: &Matrix3<f64>) -> Result<Matrix3<f64>, f64> {
        let sigma_1 = self.h.abs().max();
        if !sigma_1.is_finite() || sigma_1 <= 0.0 {
            return Err(sigma_1);
        }
        let floor = GAP_RTOL * sigma_1;
        let k = self.v.transpose() * self.rotation.transpose() * g * self.v;
        let mut q = Matrix3::zeros();
        for a in 0..3 {
            for b in 0..3 {
                if a != b {
                    let den = (self.h[a] + self.h[b]).max(floor);
                    q[(a, b)] = (k[(a, b)] - k[(b, a)]) / den;
                }
            }
        }
        Ok(self.rotation * self.v * q * self.v.transpose())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_matrix(rng: &mut ChaCha8Rng) -> Matrix3<f64> {
        Matrix3::from_fn(|_, _| rng.random_range(-1.0..1.0))
    }

    #[test]
    fn projection_is_a_rotation_and_fixes_rotations() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..50 {
            let a = random_matrix(&mut rng);
            let r = project_to_so3(&a).rotation;
            approx::assert_relative_eq!(r.transpose() * r, Matrix3::identity(), epsilon = 1e-12);
            approx::assert_relative_eq!(r.determinant(), 1.0, epsilon = 1e-12);
            // Projecting a rotation returns it (scaled by a positive factor too).
            let r2 = project_to_so3(&(2.5 * r)).rotation;
            approx::assert_relative_eq!(r2, r, epsilon = 1e-12);
        }
    }

    #[test]
    fn projection_is_the_nearest_rotation() {
        // Against random rotations near the answer: none is closer in Frobenius norm.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for _ in 0..20 {
            let a = random_matrix(&mut rng);
            let r = project_to_so3(&a).rotation;
            let best = (a - r).norm();
            for _ in 0..50 {
                let w = Vector3::from_fn(|_, _| rng.random_range(-0.1..0.1));
                let other = project_to_so3(&(r * (Matrix3::identity() + crate_hat(&w)))).rotation;
                assert!((a - other).norm() >= best - 1e-12);
            }
        }
    }

    fn crate_hat(w: &Vector3<f64>) -> Matrix3<f64> {
        Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
    }

    #[test]
    fn vjp_matches_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for trial in 0..30 {
            // Include reflections (det < 0) and near-rotations.
            let mut a = random_matrix(&mut rng);
            if trial % 3 == 0 {
                a = project_to_so3(&a).rotation + 0.05 * random_matrix(&mut rng);
            }
            let g = random_matrix(&mut rng);
            let p = project_to_so3(&a);
            let Ok(analytic) = p.vjp(&g) else {
                continue;
            };
            let h = 1e-6;
            for r in 0..3 {
                for c in 0..3 {
                    let mut ap = a;
                    ap[(r, c)] += h;
                    let mut am = a;
                    am[(r, c)] -= h;
                    let fp = project_to_so3(&ap).rotation.component_mul(&g).sum();
                    let fm = project_to_so3(&am).rotation.component_mul(&g).sum();
                    let numeric = (fp - fm) / (2.0 * h);
                    approx::assert_relative_eq!(analytic[(r, c)], numeric, epsilon = 1e-6);
                }
            }
        }
    }

    #[test]
    fn vjp_is_finite_on_degenerate_blocks_and_refuses_zero_ones() {
        // Two vanishing singular values: h_2 + h_3 = 0, clamped.
        let rank_one = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let g = Matrix3::new(0.3, -1.0, 0.2, 0.5, 0.1, -0.7, 0.9, 0.4, 0.0);
        let d = project_to_so3(&rank_one).vjp(&g).unwrap();
        assert!(d.iter().all(|v| v.is_finite()));
        assert!(project_to_so3(&Matrix3::zeros()).vjp(&g).is_err());
    }
}
