//! Dense spectral rotation synchronization with faer's self-adjoint eigendecomposition:
//! the check and benchmark baseline of the sparse power iteration.
//!
//! The power iteration's rotation matrix `P = D^{-1} (G + sigma diag(d))` (with
//! `G_ji = c_e R_ij`, `D = (1 + sigma) diag(d)`, everything Kronecker'd with `I_3`) is
//! similar to the symmetric `S = D^{1/2} P D^{-1/2}`, whose blocks are
//!
//! `S_jj = sigma / (1 + sigma) I`, `S_ji = c_e R_ij / ((1 + sigma) sqrt(d_i d_j))`.
//!
//! The top-3 eigenvectors `U` of `S` give those of `P` as `V = D^{-1/2} U`; each `3 x 3`
//! block `V_k` is, for consistent input, `R_k Q` for one invertible `Q`, so projecting
//! the blocks onto SO(3) (after flipping `V` if most blocks have negative determinant) and
//! fixing view 0's gauge recovers the rotations. `O(N^3)` time and `O(N^2)` memory.

use faer::{Mat, Side};
use nalgebra::Matrix3;

use super::graph::ViewGraph;
use super::project::project_to_so3;
use crate::{GeometryError, So3};

/// The dense symmetric `3N x 3N` rotation block matrix `S` (module docs).
pub fn rotation_block_matrix(graph: &ViewGraph) -> Mat<f64> {
    let n = graph.n_views;
    let scale = 1.0 + graph.self_weight;
    let diag = graph.diagonal_weight();
    let mut s = Mat::<f64>::zeros(3 * n, 3 * n);
    for j in 0..n {
        for a in 0..3 {
            s[(3 * j + a, 3 * j + a)] = diag;
        }
        for blk in &graph.rows[j] {
            let c = graph.edges[blk.edge].confidence;
            let w = c / (scale * (graph.degree[j] * graph.degree[blk.from]).sqrt());
            let i = blk.from;
            for a in 0..3 {
                for b in 0..3 {
                    s[(3 * j + a, 3 * i + b)] = w * blk.rotation[(a, b)];
                }
            }
        }
    }
    s
}

/// Camera-to-world rotations (view 0 at the identity) from the top-3 eigenvectors of
/// the dense [`rotation_block_matrix`].
pub fn spectral_rotations(graph: &ViewGraph) -> Result<Vec<So3>, GeometryError> {
    let n = graph.n_views;
    if n == 1 {
        return Ok(vec![So3::identity()]);
    }
    let s = rotation_block_matrix(graph);
    let eig =
        s.self_adjoint_eigen(Side::Lower)
            .map_err(|_| GeometryError::DecompositionFailed {
                what: "self-adjoint eigendecomposition of the rotation block matrix",
            })?;
    // Eigenvalues come in nondecreasing order: the top three are the last columns.
    let u = eig.U();
    let cols = [3 * n - 3, 3 * n - 2, 3 * n - 1];
    let mut blocks: Vec<Matrix3<f64>> = (0..n)
        .map(|k| {
            let inv_sqrt_d = 1.0 / graph.degree[k].sqrt();
            Matrix3::from_fn(|a, b| u[(3 * k + a, cols[b])] * inv_sqrt_d)
        })
        .collect();
    let det_sum: f64 = blocks.iter().map(|v| v.determinant()).sum();
    if det_sum < 0.0 {
        for v in &mut blocks {
            *v = -*v;
        }
    }
    let r: Vec<Matrix3<f64>> = blocks.iter().map(|v| project_to_so3(v).rotation).collect();
    // R_wc_k = R_0 R_k^T, the same gauge as the power iteration.
    Ok(r.iter()
        .map(|rk| So3::from_matrix_unchecked(r[0] * rk.transpose()))
        .collect())
}
