//! The backward pass of weighted Kabsch through the polar decomposition.
//!
//! The loss gradient comes in as a [`PoseGrad`] (`G_R = dL/dR`, `g_t = dL/dt`, the same
//! form as every VJP of the crate) and goes out as `dL/dx_k`, `dL/dy_k`, `dL/dw_k`.
//!
//! Derivation. `t = mu_y - R mu_x` contributes `G_R <- G_R - g_t mu_x^T`,
//! `dL/dmu_x = -R^T g_t`, `dL/dmu_y = g_t`. The rotation maximizes `tr(R^T M)`, so
//! `P = R^T M = V Lambda V^T` is symmetric with `Lambda = D S` (signed singular values).
//! Perturbing `M` by `dM` and `R` by `R Omega` (`Omega` skew) and keeping `P` symmetric
//! gives `Omega P + P Omega = R^T dM - dM^T R`, i.e. in the basis of `V`:
//! `Omega'_ab = A'_ab / (lambda_a + lambda_b)`. Pulling `G_R` back through this linear map:
//!
//! `B' = V^T R^T G_R V`, `Z' _ab = (B'_ab - B'_ba) / (2 (lambda_a + lambda_b))`,
//! `dL/dM = 2 R V Z' V^T`.
//!
//! Regularization: `lambda_a + lambda_b` vanishes only when the reflection fix is active
//! and `sigma_2 = sigma_3` (the optimum is then not unique). Each denominator is clamped
//! from below to `gap_epsilon * sigma_1` ([`KabschOptions`](super::KabschOptions)), which
//! bounds the gradient instead of returning infinities; away from such configurations the
//! clamp is inactive and the gradient is exact.
//!
//! Finally `M = sum w (y - mu_y)(x - mu_x)^T` has zero derivative with respect to the means
//! (the centred points sum to zero), so with `a_k = x_k - mu_x`, `b_k = y_k - mu_y`:
//! `dL/dy_k = w_k G_M a_k + (w_k / W) dL/dmu_y`, `dL/dx_k = w_k G_M^T b_k + (w_k / W) dL/dmu_x`,
//! `dL/dw_k = b_k^T G_M a_k + (a_k . dL/dmu_x + b_k . dL/dmu_y) / W`.

use nalgebra::{Matrix3, Point3, Vector3};

use super::KabschSolution;
use crate::{GeometryError, PoseGrad};

/// Gradients of a loss with respect to the inputs of [`kabsch`](super::kabsch).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct KabschGrad {
    /// `dL/dx_k` for the source (frame-`i`) points.
    pub d_src: Vec<Vector3<f64>>,
    /// `dL/dy_k` for the destination (frame-`j`) points.
    pub d_dst: Vec<Vector3<f64>>,
    /// `dL/dw_k`.
    pub d_weights: Vec<f64>,
}

impl KabschSolution {
    /// `dL/dM`, the gradient with respect to the weighted cross-covariance, and
    /// the gradients with respect to the two means.
    fn cross_covariance_grad(&self, g: &PoseGrad) -> (Matrix3<f64>, Vector3<f64>, Vector3<f64>) {
        let r = self.pose.rotation.matrix();
        let g_r = g.d_rotation - g.d_translation * self.mean_src.transpose();
        let b = self.v.transpose() * (r.transpose() * g_r) * self.v;
        let lambda = self.signed_singular_values();
        let floor = self.options.gap_epsilon * self.singular_values[0];
        let mut z = Matrix3::zeros();
        for a in 0..3 {
            for c in 0..3 {
                if a != c {
                    let denom = (lambda[a] + lambda[c]).max(floor);
                    z[(a, c)] = (b[(a, c)] - b[(c, a)]) / (2.0 * denom);
                }
            }
        }
        let g_m = 2.0 * r * self.v * z * self.v.transpose();
        let g_mu_src = -(r.transpose() * g.d_translation);
        let g_mu_dst = g.d_translation;
        (g_m, g_mu_src, g_mu_dst)
    }

    /// The vector-Jacobian product of Kabsch: given `g = (dL/dR, dL/dt)` for the returned
    /// pose, returns `dL/dx_k`, `dL/dy_k` and `dL/dw_k` for the inputs it was computed from.
    pub fn vjp(
        &self,
        src: &[Point3<f64>],
        dst: &[Point3<f64>],
        weights: &[f64],
        g: &PoseGrad,
    ) -> Result<KabschGrad, GeometryError> {
        let mut out = KabschGrad::default();
        self.vjp_into(src, dst, weights, g, &mut out)?;
        Ok(out)
    }

    /// [`vjp`](Self::vjp) writing into reusable buffers (resized to the input length).
    pub fn vjp_into(
        &self,
        src: &[Point3<f64>],
        dst: &[Point3<f64>],
        weights: &[f64],
        g: &PoseGrad,
        out: &mut KabschGrad,
    ) -> Result<(), GeometryError> {
        if dst.len() != src.len() {
            return Err(GeometryError::LengthMismatch {
                what: "destination points",
                expected: src.len(),
                found: dst.len(),
            });
        }
        if weights.len() != src.len() {
            return Err(GeometryError::LengthMismatch {
                what: "weights",
                expected: src.len(),
                found: weights.len(),
            });
        }
        if !g
            .d_rotation
            .iter()
            .chain(g.d_translation.iter())
            .all(|v| v.is_finite())
        {
            return Err(GeometryError::NonFinite {
                what: "Kabsch output gradient",
            });
        }
        let (g_m, g_mu_src, g_mu_dst) = self.cross_covariance_grad(g);
        let g_m_t = g_m.transpose();
        let inv_w = 1.0 / self.total_weight;
        let n = src.len();
        out.d_src.resize(n, Vector3::zeros());
        out.d_dst.resize(n, Vector3::zeros());
        out.d_weights.resize(n, 0.0);
        for k in 0..n {
            let w = weights[k];
            let a = src[k].coords - self.mean_src;
            let b = dst[k].coords - self.mean_dst;
            let gm_a = g_m * a;
            out.d_dst[k] = w * gm_a + (w * inv_w) * g_mu_dst;
            out.d_src[k] = w * (g_m_t * b) + (w * inv_w) * g_mu_src;
            out.d_weights[k] = b.dot(&gm_a) + (a.dot(&g_mu_src) + b.dot(&g_mu_dst)) * inv_w;
        }
        Ok(())
    }
}
