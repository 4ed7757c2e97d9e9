//! Top eigenpairs of the symmetric sparse block matrix `W` by block subspace iteration
//! with Rayleigh-Ritz.
//!
//! With an orthonormal basis `X` (`N x p`, `p = d + oversample`):
//!
//! ```text
//! Z = W X,   H = X^T Z = S Theta S^T,   X <- orth(Z)
//! ```
//!
//! until the top `d` Ritz values `Theta` change by less than `tol * max(1, |theta|)`.
//! The sparse product runs in parallel over rows; the `p x p` eigenproblem and the
//! orthonormalization (Cholesky QR) are dense (faer). Small problems go straight to a dense eigendecomposition.

use faer::{Mat, MatRef, Par, Side};

use super::dense::{gram, mul_small};

use super::sparse::SparseBlock;
use crate::MatchingError;

/// The `d` algebraically largest eigenpairs found.
#[derive(Debug, Clone)]
pub(crate) struct Eigenpairs {
    /// Eigenvalues, non-increasing.
    pub values: Vec<f64>,
    /// Row-major `N x d` eigenvectors (orthonormal columns).
    pub vectors: Vec<f64>,
    /// Subspace iterations run (0 for the dense path).
    pub iterations: usize,
}

/// Below this size the dense eigendecomposition is cheaper and exact.
const DENSE_LIMIT: usize = 400;

pub(crate) fn top_eigenpairs(
    w: &SparseBlock,
    d: usize,
    oversample: usize,
    max_iters: usize,
    tol: f64,
    seed: u64,
) -> Result<Eigenpairs, MatchingError> {
    let n = w.rows;
    let p = (d + oversample).min(n);
    if n <= DENSE_LIMIT || 2 * p >= n {
        return dense_top(w, d);
    }
    let mut x = random_orthonormal(n, p, seed)?;
    let mut z = vec![0.0; n * p];
    let mut prev: Option<Vec<f64>> = None;
    for it in 0..max_iters.max(1) {
        w.mul_dense(&x, p, &mut z);
        let h = gram(&x, &z, n, p, p);
        let hs = Mat::<f64>::from_fn(p, p, |a, b| 0.5 * (h[(a, b)] + h[(b, a)]));
        let evd = hs
            .self_adjoint_eigen(Side::Lower)
            .map_err(|_| MatchingError::Diverged {
                what: "Rayleigh-Ritz eigendecomposition",
                iteration: it,
            })?;
        // Ascending order from faer: the top d are the last d columns.
        let theta: Vec<f64> = (0..d).map(|t| evd.S()[p - 1 - t]).collect();
        if let Some(t) = theta.iter().position(|v| !v.is_finite()) {
            return Err(MatchingError::Diverged {
                what: "subspace-iteration Ritz value",
                iteration: t,
            });
        }
        let converged = prev.as_ref().is_some_and(|old| {
            old.iter()
                .zip(&theta)
                .all(|(a, b)| (a - b).abs() <= tol * b.abs().max(1.0))
        });
        if converged || it + 1 == max_iters.max(1) {
            let s_top = Mat::<f64>::from_fn(p, d, |a, t| evd.U()[(a, p - 1 - t)]);
            let mut v = vec![0.0; n * d];
            mul_small(&x, n, p, s_top.as_ref(), &mut v);
            return Ok(Eigenpairs {
                values: theta,
                vectors: v,
                iterations: it + 1,
            });
        }
        prev = Some(theta);
        x = orthonormalize(&z, n, p)?;
    }
    // The loop returns on its last iteration; this only satisfies the type checker.
    Err(MatchingError::Empty {
        what: "subspace iterations",
    })
}

/// Dense eigendecomposition of `W` for small problems.
fn dense_top(w: &SparseBlock, d: usize) -> Result<Eigenpairs, MatchingError> {
    let n = w.rows;
    let mut dense = Mat::<f64>::zeros(n, n);
    for r in 0..n {
        for (c, v) in w.row(r) {
            dense[(r, c)] = v;
        }
    }
    let evd = dense
        .self_adjoint_eigen(Side::Lower)
        .map_err(|_| MatchingError::Diverged {
            what: "dense eigendecomposition of W",
            iteration: 0,
        })?;
    let d = d.min(n);
    let values = (0..d).map(|t| evd.S()[n - 1 - t]).collect();
    let mut vectors = vec![0.0; n * d];
    for r in 0..n {
        for t in 0..d {
            vectors[r * d + t] = evd.U()[(r, n - 1 - t)];
        }
    }
    Ok(Eigenpairs {
        values,
        vectors,
        iterations: 0,
    })
}

/// Orthonormal basis of the row-major `n x p` block `z`, returned row-major: Cholesky
/// QR (`G = Z^T Z = L L^T`, `X = Z L^-T`), which is all matrix products; one pass
/// suffices because `Z = W X` with orthonormal `X` is well conditioned on the dominant
/// subspace (orthogonality error ~ cond(Z)^2 eps). Falls back to Householder QR when
/// `G` is numerically singular (e.g. the random start of a tiny problem).
fn orthonormalize(z: &[f64], n: usize, p: usize) -> Result<Vec<f64>, MatchingError> {
    let mut x = z.to_vec();
    if !cholesky_qr_step(&mut x, n, p) {
        return householder(z, n, p);
    }
    if let Some(index) = x.iter().position(|v| !v.is_finite()) {
        return Err(MatchingError::NonFinite {
            what: "subspace-iteration basis",
            index,
        });
    }
    Ok(x)
}

/// One CholQR pass in place; false when the Gram matrix is numerically singular.
/// `X <- X L^-T` is applied as a product with the explicit `p x p` inverse, which is
/// much faster than a triangular solve with `n` right-hand sides.
fn cholesky_qr_step(x: &mut [f64], n: usize, p: usize) -> bool {
    let g = gram(x, x, n, p, p);
    let max_diag = (0..p).map(|i| g[(i, i)]).fold(0.0f64, f64::max);
    if !(max_diag.is_finite() && max_diag > 0.0) {
        return false;
    }
    let Ok(llt) = g.llt(Side::Lower) else {
        return false;
    };
    let l = llt.L();
    // Reject near-singular factors: the basis would lose orthogonality.
    let min_pivot = (0..p).map(|i| l[(i, i)]).fold(f64::INFINITY, f64::min);
    if min_pivot * min_pivot < 1e-10 * max_diag {
        return false;
    }
    let mut l_inv = Mat::<f64>::identity(p, p);
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(l, l_inv.as_mut(), Par::Seq);
    let src = x.to_vec();
    mul_small(&src, n, p, l_inv.transpose(), x);
    true
}

/// Householder thin QR, the robust fallback.
fn householder(z: &[f64], n: usize, p: usize) -> Result<Vec<f64>, MatchingError> {
    let zm = MatRef::from_row_major_slice(z, n, p).to_owned();
    let q = zm.qr().compute_thin_Q();
    let mut out = vec![0.0; n * p];
    for c in 0..p {
        let col = q.col(c);
        for r in 0..n {
            out[r * p + c] = col[r];
        }
    }
    if let Some(index) = out.iter().position(|v| !v.is_finite()) {
        return Err(MatchingError::NonFinite {
            what: "subspace-iteration basis",
            index,
        });
    }
    Ok(out)
}

/// A deterministic orthonormal start (splitmix64 uniforms, then orthonormalized).
fn random_orthonormal(n: usize, p: usize, seed: u64) -> Result<Vec<f64>, MatchingError> {
    let mut state = seed ^ 0x9E37_79B9_7F4A_7C15;
    let x: Vec<f64> = (0..n * p)
        .map(|_| {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        })
        .collect();
    orthonormalize(&x, n, p)
}
