//! Non-negative factorization `W ~ U U^T`, `U >= 0`, rows summing to at most one.
//!
//! Multiplicative updates for symmetric NMF (Ding, He & Simon 2005), damped with
//! `beta = 1/2`:
//!
//! ```text
//! U <- U o (1 - beta + beta * (W U) / (U (U^T U) + eps))
//! ```
//!
//! which does not increase `|W - U U^T|_F^2` for non-negative `W` and keeps `U >= 0`.
//! After each update, rows whose sum exceeds one are scaled back to one (a point belongs
//! to at most one universe point). `W U` is the sparse product; `U^T U` is `d x d`.

use super::dense::{gram, mul_small};
use rayon::prelude::*;

use super::sparse::SparseBlock;

/// Runs at most `iters` updates in place on the row-major `N x d` factor `u`; stops
/// when the largest entry change falls below `tol`. Returns the iterations run.
pub(crate) fn factorize(w: &SparseBlock, u: &mut [f64], d: usize, iters: usize, tol: f64) -> usize {
    let n = w.rows;
    let mut wu = vec![0.0; n * d];
    let mut ug = vec![0.0; n * d];
    const BETA: f64 = 0.5;
    const EPS: f64 = 1e-12;
    for it in 0..iters {
        w.mul_dense(u, d, &mut wu);
        let g = gram(u, u, n, d, d);
        mul_small(u, n, d, g.as_ref(), &mut ug);
        let change = u
            .par_chunks_mut(d)
            .zip(wu.par_chunks(d))
            .zip(ug.par_chunks(d))
            .with_min_len(256)
            .map(|((row, num), den)| {
                let mut change = 0.0f64;
                let mut sum = 0.0;
                for ((x, a), b) in row.iter_mut().zip(num).zip(den) {
                    let next = *x * (1.0 - BETA + BETA * a.max(0.0) / (b + EPS));
                    change = change.max((next - *x).abs());
                    *x = next;
                    sum += next;
                }
                if sum > 1.0 {
                    for x in row.iter_mut() {
                        *x /= sum;
                    }
                }
                change
            })
            .reduce(|| 0.0, f64::max);
        if change < tol {
            return it + 1;
        }
    }
    iters
}
