//! Sparse spectral synchronization for long sparse sequences: rotations by shift-invert
//! subspace iteration with a sparse Cholesky factorization, translations by weighted
//! least squares given those rotations.
//!
//! The power iteration's convergence rate is the spectral gap of the block matrix, which
//! on a chain of `N` views shrinks like `1/N^2`. Shift-invert removes that dependence:
//! with the symmetric rotation block matrix `S` of [`super::reference`] (eigenvalues in
//! `[-1, 1]`) and a small shift `mu`, `B = (1 + mu) I - S` is symmetric positive definite
//! and its inverse maps the top-3 eigenvectors of `S` to its dominant ones with ratio
//! `(1 + mu - lambda_3) / (1 + mu - lambda_{p+1})` per iteration for a block of `p`
//! vectors. On long noisy chains `lambda_4` sits close to `lambda_3`, so the iteration
//! carries `p = 24` vectors and extracts the top three by Rayleigh-Ritz (the eigenvectors
//! of the small `U^T S U`). Each iteration is one sparse triangular solve pair with `p`
//! right-hand sides, a product with the sparse `S` and a Gram-Schmidt
//! orthonormalization; for a band-like sequence graph the factorization costs `O(N b^2)`
//! with `b` the bandwidth. The rotation blocks are read out as in the dense reference
//! (`V = D^{-1/2} U`, determinant-sign fix, projection onto SO(3), view-0 gauge).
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
const SHIFT: f64 = 1e-6;

/// Most vectors the subspace iteration carries (fewer when `3N` is smaller).
const BLOCK: usize = 24;

/// Below this per-iteration change, three iterations that fail to halve it end the
/// iteration (unconverged if still above the tolerance).
const STALL_FLOOR: f64 = 1e-7;

impl ViewGraph {
    /// Sparse spectral synchronization (module docs of `sync::spectral`): camera-to-world
    /// poses with view 0 at the identity. Runs at most `options.max_iterations`
    /// shift-invert iterations, stopping once no rotation block moves by more than
    /// `options.tolerance` (Frobenius), or once the change stalls below `1e-7` at the
    /// rounding floor (then `converged` is false and `last_change` says how close it got);
    /// `SyncSolution::iterations` counts them.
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

        // Start from the spanning-tree chaining, U_k = sqrt(d_k) R_k, plus fixed
        // pseudo-random columns for the rest of the block.
        let p = BLOCK.min(3 * n);
        let start = self.spanning_tree_poses();
        let mut u = Mat::<f64>::from_fn(3 * n, p, |row, col| {
            let k = row / 3;
            if col < 3 {
                // X_k rotation = R_wc_k^T (R_wc_0 = I).
                let r = start[k].rotation.matrix();
                self.degree[k].sqrt() * r[(col, row % 3)]
            } else {
                pseudo_random(row, col)
            }
        });
        orthonormalize(&mut u);
        let mut rotations = self.read_rotations(&self.ritz_top3(&u)?);
        let mut iterations = 0;
        let mut last_change = f64::INFINITY;
        let mut previous = f64::INFINITY;
        let mut stalled = 0;
        while iterations < options.max_iterations {
            llt.solve_in_place(u.as_mut());
            if u.col_iter().any(|c| c.iter().any(|v| !v.is_finite())) {
                return Err(GeometryError::DecompositionFailed {
                    what: "shift-invert iteration (non-finite iterate)",
                });
            }
            orthonormalize(&mut u);
            let next = self.read_rotations(&self.ritz_top3(&u)?);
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
            // At the rounding floor of the shifted solve (about 1e-9 for 1024-view
            // chains) the change stops contracting: stop there rather than spin.
            stalled = if last_change <= STALL_FLOOR && last_change > 0.5 * previous {
                stalled + 1
            } else {
                0
            };
            if stalled >= 3 {
                break;
            }
            previous = last_change;
        }
        Ok((rotations, iterations, last_change))
    }

    /// `S U` for the symmetric rotation block matrix `S`, without forming it.
    fn apply_s(&self, u: &Mat<f64>) -> Mat<f64> {
        let n = self.n_views;
        let scale = 1.0 + self.self_weight;
        let diag = self.diagonal_weight();
        let mut out = Mat::<f64>::zeros(3 * n, u.ncols());
        for c in 0..u.ncols() {
            for j in 0..n {
                let mut acc =
                    diag * Vector3::new(u[(3 * j, c)], u[(3 * j + 1, c)], u[(3 * j + 2, c)]);
                for blk in &self.rows[j] {
                    let i = blk.from;
                    let w = self.edges[blk.edge].confidence
                        / (scale * (self.degree[j] * self.degree[i]).sqrt());
                    let ui = Vector3::new(u[(3 * i, c)], u[(3 * i + 1, c)], u[(3 * i + 2, c)]);
                    acc += w * (blk.rotation * ui);
                }
                for a in 0..3 {
                    out[(3 * j + a, c)] = acc[a];
                }
            }
        }
        out
    }

    /// Rayleigh-Ritz: the three Ritz vectors of `S` with the largest Ritz values in the
    /// span of the orthonormal `u`.
    fn ritz_top3(&self, u: &Mat<f64>) -> Result<Mat<f64>, GeometryError> {
        let p = u.ncols();
        let su = self.apply_s(u);
        let t = u.transpose() * &su;
        // Symmetrize against rounding before the small eigendecomposition.
        let t = Mat::<f64>::from_fn(p, p, |a, b| 0.5 * (t[(a, b)] + t[(b, a)]));
        let eig =
            t.self_adjoint_eigen(Side::Lower)
                .map_err(|_| GeometryError::DecompositionFailed {
                    what: "Rayleigh-Ritz eigendecomposition",
                })?;
        // Nondecreasing eigenvalues: the top three are the last columns.
        let y = eig.U();
        let top = Mat::<f64>::from_fn(p, 3, |a, b| y[(a, p - 3 + b)]);
        Ok(u * &top)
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

/// A fixed, well-spread pseudo-random value in `[-1, 1)` for entry `(row, col)`
/// (SplitMix64 of the position), so the solver is deterministic.
fn pseudo_random(row: usize, col: usize) -> f64 {
    let mut z = (row as u64)
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add((col as u64).wrapping_mul(0xD1B5_4A32_D192_ED03))
        .wrapping_add(0x94D0_49BB_1331_11EB);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

/// Orthonormalizes the columns of `u` in place (modified Gram-Schmidt, twice).
fn orthonormalize(u: &mut Mat<f64>) {
    let rows = u.nrows();
    for _ in 0..2 {
        for c in 0..u.ncols() {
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
