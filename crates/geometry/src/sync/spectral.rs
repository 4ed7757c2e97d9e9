//! Sparse spectral synchronization for long sparse sequences: rotations by shift-invert
//! subspace iteration with a sparse Cholesky factorization, translations by weighted
//! least squares given those rotations.
//!
//! The power iteration's convergence rate is the spectral gap of the block matrix, which
//! on a chain of `N` views shrinks like `1/N^2`. Shift-invert removes that dependence:
//! with the symmetric rotation block matrix `S` of [`super::reference`] (eigenvalues in
//! `[-1, 1]`) and a small shift `mu`, `B = (1 + mu) I - S` is symmetric positive definite
//! and its inverse maps the top-3 eigenvectors of `S` to its dominant ones with ratio
//! `(1 + mu - lambda_3) / (1 + mu - lambda_4)` per iteration. Each iteration is one sparse
//! triangular solve pair with three right-hand sides and a Gram-Schmidt
//! orthonormalization; for a band-like sequence graph the factorization costs
//! `O(N b^2)` with `b` the bandwidth. The rotation blocks are read out as in the dense
//! reference (`V = D^{-1/2} U`, determinant-sign fix, projection onto SO(3), view-0 gauge).
//!
//! Translations then minimise `sum_e c_e |t_j - R_j R_i^T t_i - t_ij|^2` with `t_0 = 0`
//! (`X_k = (R_k, t_k)` maps view 0 into view `k`). With `s_k = R_k^T t_k` this is
//! `sum_e c_e |s_j - s_i - R_j^T t_ij|^2`: three scalar weighted graph-Laplacian systems
//! sharing one sparse matrix (the Laplacian with view 0's row and column removed, positive
//! definite because positive-confidence edges connect the graph).
//!
//! The result is the spectral estimator (equal to [`super::reference::spectral_rotations`]
//! in its rotations), not the projected power iteration's fixed point; the two agree to
//! about `1e-6` on the benchmark graphs where the power iteration converges.

use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Side};
use nalgebra::{Matrix3, Vector3};

use super::graph::ViewGraph;
use super::project::project_to_so3;
use super::{SyncOptions, SyncSolution};
use crate::{GeometryError, Se3, So3};

/// The shift `mu` of `B = (1 + mu) I - S`.
const SHIFT: f64 = 1e-8;

impl ViewGraph {
    /// Sparse spectral synchronization (module docs of `sync::spectral`): camera-to-world
    /// poses with view 0 at the identity. Runs at most `options.max_iterations`
    /// shift-invert iterations, stopping once no rotation block moves by more than
    /// `options.tolerance` (Frobenius); `SyncSolution::iterations` counts them.
    ///
    /// Prefer it to [`ViewGraph::solve`] on long sparse sequences; on dense graphs the
    /// factorization fills in (`O(N^3)`) and the power iteration converges in a few steps.
    pub fn solve_spectral(&self, options: &SyncOptions) -> Result<SyncSolution, GeometryError> {
        let n = self.n_views;
        if n <= 2 {
            return self.solve(None, options);
        }
        let (rotations, iterations, last_change) = self.spectral_rotations_sparse(options)?;
        let translations = self.translations_given_rotations(&rotations)?;
        let poses = rotations
            .iter()
            .zip(&translations)
            .map(|(r, t)| {
                // T_wc_k = inv(X_k).
                let rt = r.transpose();
                Se3::new(So3::from_matrix_unchecked(rt), -(rt * t))
            })
            .collect();
        Ok(SyncSolution {
            poses,
            iterations,
            converged: last_change <= options.tolerance,
            last_change,
        })
    }

    /// Rotations `R_k` mapping view 0 into view `k` (so `R_0 = I`), the number of
    /// iterations and the last change.
    fn spectral_rotations_sparse(
        &self,
        options: &SyncOptions,
    ) -> Result<(Vec<Matrix3<f64>>, usize, f64), GeometryError> {
        let n = self.n_views;
        let scale = 1.0 + self.self_weight;
        let diag = 1.0 + SHIFT - self.diagonal_weight();
        let mut triplets = Vec::with_capacity(3 * n + 9 * 2 * self.edges.len());
        for j in 0..n {
            for a in 0..3 {
                triplets.push(Triplet::new(3 * j + a, 3 * j + a, diag));
            }
            for blk in &self.rows[j] {
                let c = self.edges[blk.edge].confidence;
                let w = c / (scale * (self.degree[j] * self.degree[blk.from]).sqrt());
                for a in 0..3 {
                    for b in 0..3 {
                        triplets.push(Triplet::new(
                            3 * j + a,
                            3 * blk.from + b,
                            -w * blk.rotation[(a, b)],
                        ));
                    }
                }
            }
        }
        let b = SparseColMat::<usize, f64>::try_new_from_triplets(3 * n, 3 * n, &triplets)
            .map_err(|_| GeometryError::DecompositionFailed {
                what: "assembly of the sparse shifted rotation block matrix",
            })?;
        let llt = b
            .sp_cholesky(Side::Lower)
            .map_err(|_| GeometryError::DecompositionFailed {
                what: "sparse Cholesky factorization of the shifted rotation block matrix",
            })?;

        // Start from the spanning-tree chaining: U_k = sqrt(d_k) R_k.
        let start = self.spanning_tree_poses();
        let mut u = Mat::<f64>::from_fn(3 * n, 3, |row, col| {
            let k = row / 3;
            // X_k rotation = R_wc_k^T (R_wc_0 = I).
            let r = start[k].rotation.matrix();
            self.degree[k].sqrt() * r[(col, row % 3)]
        });
        orthonormalize(&mut u);
        let mut rotations = self.read_rotations(&u);
        let mut iterations = 0;
        let mut last_change = f64::INFINITY;
        while iterations < options.max_iterations {
            llt.solve_in_place(u.as_mut());
            if u.col_iter().any(|c| c.iter().any(|v| !v.is_finite())) {
                return Err(GeometryError::DecompositionFailed {
                    what: "shift-invert iteration (non-finite iterate)",
                });
            }
            orthonormalize(&mut u);
            let next = self.read_rotations(&u);
            last_change = rotations
                .iter()
                .zip(&next)
                .map(|(a, b)| (a - b).norm())
                .fold(0.0, f64::max);
            rotations = next;
            iterations += 1;
            if last_change <= options.tolerance {
                break;
            }
        }
        Ok((rotations, iterations, last_change))
    }

    /// `R_k = Proj(V_k) Proj(V_0)^T` from the orthonormal basis `u` (`V = D^{-1/2} U`).
    fn read_rotations(&self, u: &Mat<f64>) -> Vec<Matrix3<f64>> {
        let n = self.n_views;
        let mut blocks: Vec<Matrix3<f64>> = (0..n)
            .map(|k| {
                let s = 1.0 / self.degree[k].sqrt();
                Matrix3::from_fn(|a, b| u[(3 * k + a, b)] * s)
            })
            .collect();
        if blocks.iter().map(|v| v.determinant()).sum::<f64>() < 0.0 {
            for v in &mut blocks {
                *v = -*v;
            }
        }
        let r: Vec<Matrix3<f64>> = blocks.iter().map(|v| project_to_so3(v).rotation).collect();
        let r0_t = r[0].transpose();
        r.iter().map(|rk| rk * r0_t).collect()
    }

    /// Translations `t_k` of `X_k` (with `t_0 = 0`) given the rotations (module docs).
    fn translations_given_rotations(
        &self,
        rotations: &[Matrix3<f64>],
    ) -> Result<Vec<Vector3<f64>>, GeometryError> {
        let n = self.n_views;
        // Unknowns s_1..s_{n-1} at rows 0..n-2.
        let mut diag = vec![0.0; n];
        let mut rhs = Mat::<f64>::zeros(n - 1, 3);
        let mut triplets = Vec::with_capacity(n + 2 * self.edges.len());
        for p in &self.edges {
            let c = p.confidence;
            diag[p.i] += c;
            diag[p.j] += c;
            // a_e = R_j^T t_ij; residual s_j - s_i - a_e.
            let a = rotations[p.j].transpose() * p.t_ij.translation;
            for d in 0..3 {
                if p.j > 0 {
                    rhs[(p.j - 1, d)] += c * a[d];
                }
                if p.i > 0 {
                    rhs[(p.i - 1, d)] -= c * a[d];
                }
            }
            if p.i > 0 && p.j > 0 {
                triplets.push(Triplet::new(p.i - 1, p.j - 1, -c));
                triplets.push(Triplet::new(p.j - 1, p.i - 1, -c));
            }
        }
        for k in 1..n {
            triplets.push(Triplet::new(k - 1, k - 1, diag[k]));
        }
        let lap = SparseColMat::<usize, f64>::try_new_from_triplets(n - 1, n - 1, &triplets)
            .map_err(|_| GeometryError::DecompositionFailed {
                what: "assembly of the translation Laplacian",
            })?;
        let llt = lap
            .sp_cholesky(Side::Lower)
            .map_err(|_| GeometryError::DecompositionFailed {
                what: "sparse Cholesky factorization of the translation Laplacian",
            })?;
        llt.solve_in_place(rhs.as_mut());
        let mut t = vec![Vector3::zeros(); n];
        for k in 1..n {
            let s = Vector3::new(rhs[(k - 1, 0)], rhs[(k - 1, 1)], rhs[(k - 1, 2)]);
            t[k] = rotations[k] * s;
        }
        Ok(t)
    }
}

/// Orthonormalizes the three columns of `u` in place (modified Gram-Schmidt, twice).
fn orthonormalize(u: &mut Mat<f64>) {
    let rows = u.nrows();
    for _ in 0..2 {
        for c in 0..3 {
            for p in 0..c {
                let dot: f64 = (0..rows).map(|r| u[(r, c)] * u[(r, p)]).sum();
                for r in 0..rows {
                    u[(r, c)] -= dot * u[(r, p)];
                }
            }
            let norm: f64 = (0..rows).map(|r| u[(r, c)] * u[(r, c)]).sum::<f64>().sqrt();
            if norm > 0.0 {
                for r in 0..rows {
                    u[(r, c)] /= norm;
                }
            }
        }
    }
}
