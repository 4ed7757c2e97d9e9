//! Log-domain Sinkhorn: the reference the fast path and the backward pass are checked
//! against.
//!
//! Every update is a `logsumexp` over a row or a column of `S_aug + f 1^T + 1 g^T`
//! (see the [module docs](super) for the formulation), so it never overflows or underflows
//! whatever the magnitude of the scores; it costs two exponentials per entry and iteration.

use super::scalar::{SinkhornScalar, dispatch, max_of, sum_of};
use super::{SinkhornOptions, SinkhornOutput, SinkhornProblem, check, check_output};
use crate::error::MatchingError;

/// Builds the row-major `(m+1) x (n+1)` augmented score matrix `S_aug`.
pub(crate) fn augmented<T: SinkhornScalar>(scores: &[T], m: usize, n: usize, alpha: T) -> Vec<T> {
    let c = n + 1;
    let mut z = vec![alpha; (m + 1) * c];
    for i in 0..m {
        z[i * c..i * c + n].copy_from_slice(&scores[i * n..(i + 1) * n]);
    }
    z
}

/// `logsumexp_k (x_k + y_k)` using `scratch` (same length) for the shifted values.
#[inline(always)]
fn lse_shifted<T: SinkhornScalar>(x: &[T], y: &[T], scratch: &mut [T]) -> T {
    for ((s, a), b) in scratch.iter_mut().zip(x).zip(y) {
        *s = *a + *b;
    }
    let mx = max_of(scratch);
    if mx == T::NEG_INFINITY {
        return mx;
    }
    for s in scratch.iter_mut() {
        *s = *s - mx;
    }
    T::exp_in_place(scratch);
    mx + sum_of(scratch).ln()
}

/// Log-domain Sinkhorn with slack on `problem` (see the [module docs](super)).
///
/// Returns the augmented plan, the log duals, the iterations used and the final marginal
/// error; bad input (non-finite scores, empty or mismatched shapes, non-positive marginals
/// or marginals of unequal mass, a zero iteration cap) is a [`MatchingError`].
///
/// ```
/// use anchorreg_matching::sinkhorn::{SinkhornOptions, SinkhornProblem, sinkhorn_log};
/// # use approx::assert_relative_eq;
/// let scores = [4.0, -1.0, 0.0, -2.0, 3.0, 0.5];
/// let opts = SinkhornOptions::to_tolerance(1e-9, 1000);
/// let out = sinkhorn_log(&SinkhornProblem::new(&scores, 2, 3, 0.0), &opts).unwrap();
/// assert!(out.converged);
/// // Real rows carry unit mass; the dustbin row carries n = 3.
/// let row0: f64 = (0..4).map(|j| out.at(0, j)).sum();
/// assert_relative_eq!(row0, 1.0, epsilon = 1e-9);
/// assert!(out.at(0, 0) > out.at(0, 1) && out.at(1, 1) > out.at(1, 0));
/// ```
pub fn sinkhorn_log<T: SinkhornScalar>(
    problem: &SinkhornProblem<'_, T>,
    options: &SinkhornOptions,
) -> Result<SinkhornOutput<T>, MatchingError> {
    let ck = check(problem, options)?;
    let (m, n) = (ck.m, ck.n);
    let (r, c) = (m + 1, n + 1);
    let z = augmented(problem.scores, m, n, problem.dustbin);
    let out = dispatch(|| iterate(&z, r, c, &ck.a, &ck.b, &ck.log_a, &ck.log_b, options));
    let (plan, f, g, iterations, marginal_error) = out;
    let out = SinkhornOutput {
        plan,
        rows: m,
        cols: n,
        log_row_duals: f,
        log_col_duals: g,
        iterations,
        marginal_error,
        converged: marginal_error <= options.tolerance,
    };
    check_output(&out)?;
    Ok(out)
}

type Iterated<T> = (Vec<T>, Vec<T>, Vec<T>, usize, f64);

#[inline(always)]
fn iterate<T: SinkhornScalar>(
    z: &[T],
    r: usize,
    c: usize,
    a: &[T],
    b: &[T],
    log_a: &[T],
    log_b: &[T],
    options: &SinkhornOptions,
) -> Iterated<T> {
    let mut f = vec![T::ZERO; r];
    let mut g = vec![T::ZERO; c];
    let mut row_scratch = vec![T::ZERO; c];
    let mut col = vec![T::ZERO; r];
    let mut lse_rows = vec![T::ZERO; r];
    let mut col_scratch = vec![T::ZERO; r];
    let mut iterations = options.max_iterations;
    for it in 0..options.max_iterations {
        // Row update; the row sums of the current iterate come for free.
        let mut err = 0.0_f64;
        for i in 0..r {
            let l = lse_shifted(&z[i * c..(i + 1) * c], &g, &mut row_scratch);
            let row_sum = (f[i] + l).exp().to_f64();
            let ai = a[i].to_f64();
            err = err.max(((row_sum - ai) / ai).abs());
            lse_rows[i] = l;
        }
        if it > 0 && options.tolerance > 0.0 && err <= options.tolerance {
            // The previous iterate already meets the tolerance.
            iterations = it;
            break;
        }
        for i in 0..r {
            f[i] = log_a[i] - lse_rows[i];
        }
        // Column update, reading column j through a strided gather.
        for j in 0..c {
            for i in 0..r {
                col[i] = z[i * c + j];
            }
            let l = lse_shifted(&col, &f, &mut col_scratch);
            g[j] = log_b[j] - l;
        }
    }
    let (plan, marginal_error) = plan_from_duals(z, r, c, &f, &g, a, b);
    (plan, f, g, iterations, marginal_error)
}

/// `P = exp(S_aug + f 1^T + 1 g^T)` and its marginal violation.
fn plan_from_duals<T: SinkhornScalar>(
    z: &[T],
    r: usize,
    c: usize,
    f: &[T],
    g: &[T],
    a: &[T],
    b: &[T],
) -> (Vec<T>, f64) {
    let mut plan = vec![T::ZERO; r * c];
    let mut rows = vec![T::ZERO; r];
    let mut cols = vec![T::ZERO; c];
    for i in 0..r {
        let p = &mut plan[i * c..(i + 1) * c];
        for ((pj, zj), gj) in p.iter_mut().zip(&z[i * c..(i + 1) * c]).zip(g) {
            *pj = *zj + f[i] + *gj;
        }
        T::exp_in_place(p);
        rows[i] = sum_of(p);
        for (cj, pj) in cols.iter_mut().zip(p.iter()) {
            *cj += *pj;
        }
    }
    let err = super::marginal_violation(&rows, &cols, a, b);
    (plan, err)
}
