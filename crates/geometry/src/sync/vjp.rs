//! The vector-Jacobian product of one synchronization step.
//!
//! The step (module docs of [`crate::sync`]) maps the pairwise poses `(R_e, t_e)`, the
//! confidences `c_e` and the warm start `T_wc_k` to the output poses
//! `R_wc_j = R'_0 R'_j^T`, `t_wc_j = t'_0 - R'_0 R'_j^T t'_j`. Given `G_j = dL/dR_wc_j`
//! and `g_j = dL/dt_wc_j`, reverse mode runs the stages backwards:
//!
//! 1. output: with `Q_j = R'_0 R'_j^T` and `Qbar_j = G_j - g_j t'_j^T`:
//!    `tbar'_j -= Q_j^T g_j`, `tbar'_0 += g_j`, `Rbar'_0 += Qbar_j R'_j`,
//!    `Rbar'_j += Qbar_j^T R'_0`;
//! 2. projection: `Abar_j` from `Rbar'_j` (see the SVD projection's VJP), `bbar_j = tbar'_j`;
//! 3. rows `A_j = sigma' R_j + sum w M R_i`, `b_j = sigma' t_j + sum w (M t_i + m)`, for
//!    each block `(M, m)` carrying `i` into `j` with weight `w`:
//!    `Mbar = w (Abar_j R_i^T + bbar_j t_i^T)`, `mbar = w bbar_j`,
//!    `wbar = <Abar_j, M R_i> + bbar_j . (M t_i + m)`, `Rbar_i += w M^T Abar_j`,
//!    `tbar_i += w M^T bbar_j` (and `sigma'` times `Abar_j`, `bbar_j` for `i = j`);
//! 4. blocks to edges: a forward block is `(R_e, t_e)` itself; a reverse one is
//!    `(R_e^T, -R_e^T t_e)`, giving `Rbar_e += Mbar^T - t_e mbar^T`, `tbar_e -= R_e mbar`;
//! 5. weights `w_je = c_e / ((1 + sigma) d_j)` with `d_j = sum_{e ~ j} c_e`:
//!    `cbar_e += wbar_je / ((1 + sigma) d_j) - S_j / ((1 + sigma) d_j^2)` at both ends `j`
//!    of `e`, with `S_j = sum_{e ~ j} wbar_je c_e`;
//! 6. warm start `R_k = R_wc_k^T R_wc_0`, `t_k = R_wc_k^T (t_wc_0 - t_wc_k)`:
//!    `Rbar_wc_k += R_wc_0 Rbar_k^T + (t_wc_0 - t_wc_k) tbar_k^T`,
//!    `Rbar_wc_0 += R_wc_k Rbar_k`, `tbar_wc_0 += R_wc_k tbar_k`, `tbar_wc_k -= R_wc_k tbar_k`.
//!
//! Rotation gradients are Euclidean (`R` as an unconstrained 3x3 matrix, the pose's
//! inverse taken as the transpose), the convention of [`PoseGrad`];
//! [`PoseGrad::right_tangent`] maps them to twist gradients.

use nalgebra::{Matrix3, Vector3};

use super::graph::ViewGraph;
use super::power::{raw_step, to_gauge_of_view0};
use crate::se3::PoseGrad;
use crate::{GeometryError, Se3};

/// Gradients of a loss through one synchronization step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepGradients {
    /// Per edge, in input order: `dL/dR_ij` (Euclidean) and `dL/dt_ij` of the pairwise
    /// pose `T_ij` (camera `i` into camera `j`).
    pub d_pairwise: Vec<PoseGrad>,
    /// Per edge: `dL/dc_ij`.
    pub d_confidence: Vec<f64>,
    /// Per view: gradients with respect to the camera-to-world warm-start poses.
    pub d_warm_start: Vec<PoseGrad>,
}

impl ViewGraph {
    /// The VJP of [`ViewGraph::step`] at `warm`: given `d_poses[j]`, the gradient of a loss
    /// with respect to output pose `j` (camera-to-world), returns its gradients with
    /// respect to the pairwise poses, the confidences and the warm start (module docs).
    ///
    /// Errors on mismatched lengths and non-finite input, and with
    /// [`GeometryError::DegenerateProjection`] where a row block `A_j` is zero. Blocks
    /// whose nearest rotation is not unique get a clamped, finite gradient (see the SVD
    /// projection). With two views the step is the pairwise pose itself: only that edge's
    /// pose gets a gradient.
    pub fn step_vjp(
        &self,
        warm: &[Se3],
        d_poses: &[PoseGrad],
    ) -> Result<StepGradients, GeometryError> {
        self.check_warm_start(warm)?;
        let n = self.n_views;
        if d_poses.len() != n {
            return Err(GeometryError::LengthMismatch {
                what: "output pose gradients",
                expected: n,
                found: d_poses.len(),
            });
        }
        if let Some(index) = d_poses.iter().position(|g| {
            !(g.d_rotation.iter().all(|v| v.is_finite())
                && g.d_translation.iter().all(|v| v.is_finite()))
        }) {
            return Err(GeometryError::NonFiniteAt {
                what: "output pose gradients",
                index,
            });
        }
        let n_edges = self.edges.len();
        let mut out = StepGradients {
            d_pairwise: vec![PoseGrad::zeros(); n_edges],
            d_confidence: vec![0.0; n_edges],
            d_warm_start: vec![PoseGrad::zeros(); n],
        };
        match n {
            1 => return Ok(out),
            2 => {
                self.two_view_vjp(&d_poses[1], &mut out);
                return Ok(out);
            }
            _ => {}
        }

        // Forward pass, keeping what the backward pass reads.
        let x = to_gauge_of_view0(warm);
        let (proj, b) = raw_step(self, &x);
        let r0 = proj[0].rotation;

        // 1. Output stage.
        let mut rbar_p = vec![Matrix3::zeros(); n];
        let mut tbar_p = vec![Vector3::zeros(); n];
        for j in 0..n {
            let (gr, gt) = (&d_poses[j].d_rotation, &d_poses[j].d_translation);
            let rj = proj[j].rotation;
            let q = r0 * rj.transpose();
            let qbar = gr - gt * b[j].transpose();
            tbar_p[j] -= q.transpose() * gt;
            tbar_p[0] += gt;
            rbar_p[0] += qbar * rj;
            rbar_p[j] += qbar.transpose() * r0;
        }

        // 2. Projection stage.
        let mut abar = Vec::with_capacity(n);
        for j in 0..n {
            let a = proj[j]
                .vjp(&rbar_p[j])
                .map_err(|gap| GeometryError::DegenerateProjection { view: j, gap })?;
            abar.push(a);
        }

        // 3.-5. Rows, blocks, weights.
        let s = self.diagonal_weight();
        let scale = 1.0 + self.self_weight;
        let mut rbar_x = vec![Matrix3::zeros(); n];
        let mut tbar_x = vec![Vector3::zeros(); n];
        for j in 0..n {
            let (aj, bj) = (&abar[j], &tbar_p[j]);
            rbar_x[j] += s * aj;
            tbar_x[j] += s * bj;
            let mut weighted_sum = 0.0;
            let mut wbars = Vec::with_capacity(self.rows[j].len());
            for blk in &self.rows[j] {
                let xi = &x[blk.from];
                let (m, mv, w) = (&blk.rotation, &blk.translation, blk.weight);
                let mbar = w * (aj * xi.r.transpose() + bj * xi.t.transpose());
                let mvbar = w * bj;
                let wbar = aj.component_mul(&(m * xi.r)).sum() + bj.dot(&(m * xi.t + mv));
                rbar_x[blk.from] += w * (m.transpose() * aj);
                tbar_x[blk.from] += w * (m.transpose() * bj);
                let edge = &self.edges[blk.edge];
                let g = &mut out.d_pairwise[blk.edge];
                if blk.forward {
                    g.d_rotation += mbar;
                    g.d_translation += mvbar;
                } else {
                    let (re, te) = (edge.t_ij.rotation.matrix(), &edge.t_ij.translation);
                    g.d_rotation += mbar.transpose() - te * mvbar.transpose();
                    g.d_translation -= re * mvbar;
                }
                weighted_sum += wbar * edge.confidence;
                wbars.push(wbar);
            }
            let dj = self.degree[j];
            for (blk, wbar) in self.rows[j].iter().zip(wbars) {
                out.d_confidence[blk.edge] +=
                    wbar / (scale * dj) - weighted_sum / (scale * dj * dj);
            }
        }

        // 6. Warm start.
        let rw0 = *warm[0].rotation.matrix();
        let tw0 = warm[0].translation;
        for k in 0..n {
            let rwk = *warm[k].rotation.matrix();
            let twk = warm[k].translation;
            out.d_warm_start[k].d_rotation +=
                rw0 * rbar_x[k].transpose() + (tw0 - twk) * tbar_x[k].transpose();
            out.d_warm_start[k].d_translation -= rwk * tbar_x[k];
            out.d_warm_start[0].d_rotation += rwk * rbar_x[k];
            out.d_warm_start[0].d_translation += rwk * tbar_x[k];
        }
        Ok(out)
    }

    /// Two views: `T_wc_1 = inv(T_01)` (edge stored as `(0, 1)`) or `T_10` (as `(1, 0)`).
    fn two_view_vjp(&self, g1: &PoseGrad, out: &mut StepGradients) {
        let p = &self.edges[0];
        if p.i == 0 {
            // R_wc = R^T, t_wc = -R^T t.
            let (r, t) = (p.t_ij.rotation.matrix(), &p.t_ij.translation);
            out.d_pairwise[0].d_rotation =
                g1.d_rotation.transpose() - t * g1.d_translation.transpose();
            out.d_pairwise[0].d_translation = -(r * g1.d_translation);
        } else {
            out.d_pairwise[0] = *g1;
        }
    }
}
