//! Sinkhorn with slack on a *sparse* score matrix: the entries outside a given pattern
//! are `-inf` (plan mass 0), the dustbin row and column stay dense.
//!
//! The pattern is a compressed sparse row matrix ([`SparseScores`]); the iterations are
//! the log-domain ones of [`super::sinkhorn_log`] (same updates, same stopping test, slack
//! marginals `a = [1, ..., 1, n]`, `b = [1, ..., 1, m]`) restricted to the stored entries:
//!
//! ```text
//! f_i = log a_i - logsumexp( {S_ij + g_j : j in row i}  u  {alpha + g_n} ),   i < m
//! f_m = log n   - (alpha + logsumexp_j g_j)
//! g_j = log b_j - logsumexp( {S_ij + f_i : i with j in row i}  u  {alpha + f_m} ),  j < n
//! g_n = log m   - (alpha + logsumexp_i f_i)
//! ```
//!
//! With every entry stored it is the dense problem. The registrar's coarse matching
//! restricts the pattern to candidate pairs ([`crate::candidates`]), so an iteration costs
//! a few exponentials per candidate instead of a pass over the `m x n` plan.

use rayon::prelude::*;

use super::fast::{MutualMatches, max_of_partials, sum_of_partials};
use super::scalar::{max_of, simd_kernel, sum_of};
use super::{SinkhornOptions, SinkhornScalar, marginal_violation};
use crate::error::MatchingError;

/// A compressed sparse row score matrix: row `i` holds `values[row_offsets[i]..
/// row_offsets[i + 1]]` at the columns `cols[..]` of the same range, strictly increasing.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseScores<T> {
    /// Rows `m` (without the dustbin).
    pub rows: usize,
    /// Columns `n` (without the dustbin).
    pub cols: usize,
    /// `m + 1` offsets into `col_indices` and `values`, from 0 to their length.
    pub row_offsets: Vec<usize>,
    /// Column of each stored entry.
    pub col_indices: Vec<u32>,
    /// Score of each stored entry.
    pub values: Vec<T>,
}

impl<T: SinkhornScalar> SparseScores<T> {
    /// The stored entries of row `i` as `(columns, scores)`.
    ///
    /// # Panics
    /// If `i` is not below `rows` or the offsets do not fit the entries (see
    /// [`Self::check`]).
    pub fn row(&self, i: usize) -> (&[u32], &[T]) {
        let range = self.row_offsets[i]..self.row_offsets[i + 1];
        (&self.col_indices[range.clone()], &self.values[range])
    }

    /// Checks the pattern (offsets, increasing columns in range) and that every score is
    /// finite.
    ///
    /// # Errors
    /// [`MatchingError::Empty`], [`MatchingError::ShapeMismatch`] for offsets or lengths
    /// that do not fit, [`MatchingError::IndexOutOfRange`] for a column out of range or out
    /// of order, [`MatchingError::NonFinite`] for a NaN or infinite score.
    pub fn check(&self) -> Result<(), MatchingError> {
        let (m, n) = (self.rows, self.cols);
        if m == 0 || n == 0 {
            return Err(MatchingError::Empty {
                what: "sparse sinkhorn scores",
            });
        }
        let nnz = self.values.len();
        let offsets_fit = self.row_offsets.len() == m + 1
            && self.row_offsets.first() == Some(&0)
            && self.row_offsets.last() == Some(&nnz)
            && self.row_offsets.windows(2).all(|w| w[0] <= w[1])
            && self.col_indices.len() == nnz;
        if !offsets_fit {
            return Err(MatchingError::ShapeMismatch {
                what: "sparse sinkhorn row offsets",
                expected: format!("{} increasing offsets from 0 to {nnz}", m + 1),
                got: format!(
                    "{} offsets, {} columns",
                    self.row_offsets.len(),
                    self.col_indices.len()
                ),
            });
        }
        for i in 0..m {
            let (cols, _) = self.row(i);
            for (k, &j) in cols.iter().enumerate() {
                if j as usize >= n || (k > 0 && j <= cols[k - 1]) {
                    return Err(MatchingError::IndexOutOfRange {
                        what: "sparse sinkhorn column (in range, increasing within a row)",
                        index: j as usize,
                        len: n,
                    });
                }
            }
        }
        match self.values.iter().position(|v| !v.is_finite()) {
            Some(index) => Err(MatchingError::NonFinite {
                what: "sparse sinkhorn scores",
                index,
            }),
            None => Ok(()),
        }
    }
}

/// The plan of a sparse problem: its stored entries, the dustbin column and row, the log
/// duals and the stopping state.
#[derive(Debug, Clone, PartialEq)]
pub struct SparsePlan<T> {
    /// Plan entry of each stored score, in the scores' order.
    pub values: Vec<T>,
    /// `P_{i, n}` for `i < m`: each row's mass in the dustbin column.
    pub dustbin_col: Vec<T>,
    /// `P_{m, j}` for `j < n`: each column's mass in the dustbin row.
    pub dustbin_row: Vec<T>,
    /// Log row duals `f` (length `m + 1`).
    pub log_row_duals: Vec<T>,
    /// Log column duals `g` (length `n + 1`).
    pub log_col_duals: Vec<T>,
    /// Iterations run.
    pub iterations: usize,
    /// Largest relative violation of a row or column marginal.
    pub marginal_error: f64,
}

/// `logsumexp` of `xs` (`-inf` for none).
fn lse<T: SinkhornScalar>(xs: impl Iterator<Item = T> + Clone) -> T {
    let mx = xs.clone().fold(T::NEG_INFINITY, |m, x| m.max(x));
    if mx == T::NEG_INFINITY {
        return mx;
    }
    mx + xs.map(|x| (x - mx).exp()).fold(T::ZERO, |s, x| s + x).ln()
}

simd_kernel! {
    /// Row `logsumexp`s of rows `first..first + out.len()` of the stored entries shifted by
    /// the column duals, with the dustbin column's `tail = alpha + g_n`, into `out`; returns
    /// the largest relative violation `|exp(f_i + lse_i) - 1|` of the current iterate.
    fn row_lse<T: SinkhornScalar>(
        scores: &SparseScores<T>,
        first: usize,
        g: &[T],
        tail: T,
        f: &[T],
        out: &mut [T],
        scratch: &mut Vec<T>,
    ) -> f64 {
        let mut err = 0.0_f64;
        for (k, (l, fi)) in out.iter_mut().zip(f).enumerate() {
            let (cols, vals) = scores.row(first + k);
            scratch.clear();
            scratch.extend(cols.iter().zip(vals).map(|(&j, &s)| s + g[j as usize]));
            scratch.push(tail);
            let mx = max_of(scratch);
            for x in scratch.iter_mut() {
                *x = *x - mx;
            }
            T::exp_in_place(scratch);
            *l = mx + sum_of(scratch).ln();
            err = err.max(((*fi + *l).exp().to_f64() - 1.0).abs());
        }
        err
    }
}

simd_kernel! {
    /// Adds `exp(S_ij + f_i - c_j)` of every stored entry of `rows` to `col_sum[j]` (`c`
    /// the column maxima).
    fn column_sums<T: SinkhornScalar>(
        scores: &SparseScores<T>,
        rows: std::ops::Range<usize>,
        f: &[T],
        col_max: &[T],
        col_sum: &mut [T],
        scratch: &mut Vec<T>,
    ) -> () {
        for i in rows {
            let (cols, vals) = scores.row(i);
            let fi = &f[i];
            scratch.clear();
            scratch.extend(
                cols.iter()
                    .zip(vals)
                    .map(|(&j, &s)| s + *fi - col_max[j as usize]),
            );
            T::exp_in_place(scratch);
            for (&j, x) in cols.iter().zip(scratch.iter()) {
                col_sum[j as usize] += *x;
            }
        }
    }
}

simd_kernel! {
    /// The plan entries `exp(S_ij + f_i + g_j)` of rows `first..` into `values` (the rows'
    /// stored entries, in order).
    fn plan_rows<T: SinkhornScalar>(
        scores: &SparseScores<T>,
        first: usize,
        f: &[T],
        g: &[T],
        values: &mut [T],
    ) -> () {
        let base = scores.row_offsets[first];
        let mut i = first;
        let mut done = 0;
        while done < values.len() {
            let (cols, vals) = scores.row(i);
            let out = &mut values[done..done + vals.len()];
            for ((o, &j), &s) in out.iter_mut().zip(cols).zip(vals) {
                *o = s + f[i] + g[j as usize];
            }
            T::exp_in_place(out);
            done += vals.len();
            i += 1;
        }
        debug_assert_eq!(scores.row_offsets[i] - base, done);
    }
}

/// Rows per parallel job of the row update and the plan.
const ROWS_PER_JOB: usize = 256;
/// Parts of the rows whose column maxima and sums are gathered in parallel.
const COLUMN_PARTS: usize = 4;

/// Sinkhorn with slack on the sparse `scores` with dustbin score `dustbin` (see the
/// [module docs](self)).
///
/// ```
/// use anchorreg_matching::sinkhorn::{SinkhornOptions, SinkhornProblem, sinkhorn_log};
/// use anchorreg_matching::sinkhorn::sparse::{SparseScores, sparse_sinkhorn};
/// # use approx::assert_relative_eq;
/// // Every entry stored: the dense problem.
/// let dense = [4.0_f64, -1.0, 0.0, -2.0, 3.0, 0.5];
/// let scores = SparseScores {
///     rows: 2,
///     cols: 3,
///     row_offsets: vec![0, 3, 6],
///     col_indices: vec![0, 1, 2, 0, 1, 2],
///     values: dense.to_vec(),
/// };
/// let opts = SinkhornOptions::fixed(5);
/// let sparse = sparse_sinkhorn(&scores, 0.0, &opts)?;
/// let reference = sinkhorn_log(&SinkhornProblem::new(&dense, 2, 3, 0.0), &opts)?;
/// assert_relative_eq!(sparse.values[4], reference.at(1, 1), epsilon = 1e-12);
/// # Ok::<(), anchorreg_matching::MatchingError>(())
/// ```
///
/// # Errors
/// Those of [`SparseScores::check`]; [`MatchingError::InvalidParameter`] for a zero
/// iteration cap, a negative tolerance or a non-finite dustbin score;
/// [`MatchingError::Diverged`] if the plan is not finite.
pub fn sparse_sinkhorn<T: SinkhornScalar>(
    scores: &SparseScores<T>,
    dustbin: T,
    options: &SinkhornOptions,
) -> Result<SparsePlan<T>, MatchingError> {
    scores.check()?;
    if options.max_iterations == 0 || !(options.tolerance >= 0.0 && options.tolerance.is_finite()) {
        return Err(MatchingError::InvalidParameter {
            what: "sparse sinkhorn iterations or tolerance",
            value: options.max_iterations as f64,
        });
    }
    if !dustbin.is_finite() {
        return Err(MatchingError::InvalidParameter {
            what: "sparse sinkhorn dustbin score",
            value: dustbin.to_f64(),
        });
    }
    let (m, n) = (scores.rows, scores.cols);
    let alpha = dustbin;
    let (log_m, log_n) = (T::from_f64(m as f64).ln(), T::from_f64(n as f64).ln());
    let mut f = vec![T::ZERO; m + 1];
    let mut g = vec![T::ZERO; n + 1];
    let mut lse_rows = vec![T::ZERO; m + 1];
    let mut col_sum = vec![T::ZERO; n];
    let mut iterations = options.max_iterations;
    for it in 0..options.max_iterations {
        // Row update; the row sums of the current iterate come for free.
        let (g_ref, tail) = (&g, alpha + g[n]);
        let row_errors: Vec<f64> = lse_rows[..m]
            .par_chunks_mut(ROWS_PER_JOB)
            .zip(f[..m].par_chunks(ROWS_PER_JOB))
            .enumerate()
            .map_init(Vec::new, |scratch, (job, (ls, fs))| {
                row_lse(scores, job * ROWS_PER_JOB, g_ref, tail, fs, ls, scratch)
            })
            .collect();
        lse_rows[m] = alpha + lse(g[..=n].iter().copied());
        let dustbin_err = ((f[m] + lse_rows[m]).exp().to_f64() - n as f64).abs() / n as f64;
        let err = row_errors.iter().fold(dustbin_err, |e, x| e.max(*x));
        if it > 0 && options.tolerance > 0.0 && err <= options.tolerance {
            iterations = it;
            break;
        }
        for (fi, l) in f[..m].iter_mut().zip(&lse_rows) {
            *fi = -*l;
        }
        f[m] = log_n - lse_rows[m];
        // Column update: the maxima, then the shifted sums, scattered over the stored
        // entries; a fixed split of the rows, so the sums do not depend on the threads.
        let dust = alpha + f[m];
        let f_ref = &f;
        let mut partials = vec![dust; COLUMN_PARTS * n];
        partials
            .par_chunks_mut(n)
            .enumerate()
            .for_each(|(part, cm)| {
                for i in part * m / COLUMN_PARTS..(part + 1) * m / COLUMN_PARTS {
                    let (cols, vals) = scores.row(i);
                    for (&j, &s) in cols.iter().zip(vals) {
                        let x = s + f_ref[i];
                        let c = &mut cm[j as usize];
                        *c = if x > *c { x } else { *c };
                    }
                }
            });
        let col_max = max_of_partials(&partials, n);
        let col_max_ref = &col_max;
        partials
            .par_chunks_mut(n)
            .enumerate()
            .for_each_init(Vec::new, |scratch, (part, cs)| {
                let rows = part * m / COLUMN_PARTS..(part + 1) * m / COLUMN_PARTS;
                cs.fill(T::ZERO);
                column_sums(scores, rows, f_ref, col_max_ref, cs, scratch);
            });
        sum_of_partials(&partials, &mut col_sum);
        for (cs, cm) in col_sum.iter_mut().zip(&col_max) {
            *cs += (dust - *cm).exp();
        }
        for j in 0..n {
            g[j] = -(col_max[j] + col_sum[j].ln());
        }
        g[n] = log_m - (alpha + lse(f.iter().copied()));
    }
    plan_of(scores, alpha, f, g, iterations)
}

/// The plan from the duals, its marginal violation, and its finiteness check.
fn plan_of<T: SinkhornScalar>(
    scores: &SparseScores<T>,
    alpha: T,
    f: Vec<T>,
    g: Vec<T>,
    iterations: usize,
) -> Result<SparsePlan<T>, MatchingError> {
    let (m, n) = (scores.rows, scores.cols);
    let mut values = vec![T::ZERO; scores.values.len()];
    // Jobs of whole rows: split `values` at the row offsets of every ROWS_PER_JOB-th row.
    let mut jobs = Vec::new();
    let mut rest = values.as_mut_slice();
    for first in (0..m).step_by(ROWS_PER_JOB) {
        let last = (first + ROWS_PER_JOB).min(m);
        let len = scores.row_offsets[last] - scores.row_offsets[first];
        let (job, tail) = rest.split_at_mut(len);
        jobs.push((first, job));
        rest = tail;
    }
    jobs.into_par_iter()
        .for_each(|(first, job)| plan_rows(scores, first, &f, &g, job));
    let mut row_sums = vec![T::ZERO; m + 1];
    let mut col_sums = vec![T::ZERO; n + 1];
    let dustbin_col: Vec<T> = (0..m).map(|i| (alpha + f[i] + g[n]).exp()).collect();
    let dustbin_row: Vec<T> = (0..n).map(|j| (alpha + f[m] + g[j]).exp()).collect();
    let corner = (alpha + f[m] + g[n]).exp();
    for i in 0..m {
        let range = scores.row_offsets[i]..scores.row_offsets[i + 1];
        let mut sum = dustbin_col[i];
        for k in range {
            let (j, p) = (scores.col_indices[k] as usize, values[k]);
            sum += p;
            col_sums[j] += p;
        }
        row_sums[i] = sum;
        col_sums[n] += dustbin_col[i];
    }
    for (cs, p) in col_sums.iter_mut().zip(&dustbin_row) {
        *cs += *p;
    }
    col_sums[n] += corner;
    row_sums[m] = dustbin_row.iter().fold(corner, |s, p| s + *p);
    let mut a = vec![T::ONE; m + 1];
    a[m] = T::from_f64(n as f64);
    let mut b = vec![T::ONE; n + 1];
    b[n] = T::from_f64(m as f64);
    let marginal_error = marginal_violation(&row_sums, &col_sums, &a, &b);
    if !marginal_error.is_finite() {
        return Err(MatchingError::Diverged {
            what: "sparse sinkhorn plan",
            iteration: iterations,
        });
    }
    Ok(SparsePlan {
        values,
        dustbin_col,
        dustbin_row,
        log_row_duals: f,
        log_col_duals: g,
        iterations,
        marginal_error,
    })
}

/// Mutual best matches `(row, column, plan entry)` among the stored entries with plan
/// entry at least `threshold`, in row order: each row's first largest entry (in column
/// order) whose column's first largest entry (in row order) is that row. The dustbin
/// entries take no part, as in [`crate::hard_match::mutual_best_augmented`].
///
/// # Errors
/// Those of [`SparseScores::check`], and [`MatchingError::ShapeMismatch`] for a plan with
/// another number of stored entries.
pub fn sparse_mutual_best<T: SinkhornScalar>(
    scores: &SparseScores<T>,
    plan: &SparsePlan<T>,
    threshold: f64,
) -> Result<MutualMatches, MatchingError> {
    scores.check()?;
    if plan.values.len() != scores.values.len() {
        return Err(MatchingError::ShapeMismatch {
            what: "sparse plan for mutual best matches",
            expected: format!("{} stored entries", scores.values.len()),
            got: format!("{}", plan.values.len()),
        });
    }
    let mut col_best = vec![(T::NEG_INFINITY, usize::MAX); scores.cols];
    let mut row_best = vec![(T::NEG_INFINITY, usize::MAX); scores.rows];
    for (i, rb) in row_best.iter_mut().enumerate() {
        let range = scores.row_offsets[i]..scores.row_offsets[i + 1];
        for k in range {
            let (j, p) = (scores.col_indices[k] as usize, plan.values[k]);
            if p > rb.0 {
                *rb = (p, j);
            }
            if p > col_best[j].0 {
                col_best[j] = (p, i);
            }
        }
    }
    Ok(row_best
        .iter()
        .enumerate()
        .filter(|&(i, &(p, j))| j != usize::MAX && p.to_f64() >= threshold && col_best[j].1 == i)
        .map(|(i, &(p, j))| (i, j, p.to_f64()))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sinkhorn::{SinkhornProblem, sinkhorn_log};
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random pattern (each entry kept with probability `keep`, at least one per row)
    /// and the dense scores with `-1e4` (plan mass exactly 0 in `f64`) outside it.
    fn random_problem(
        rng: &mut ChaCha8Rng,
        m: usize,
        n: usize,
        keep: f64,
    ) -> (SparseScores<f64>, Vec<f64>) {
        let mut dense = vec![-1e4; m * n];
        let mut sparse = SparseScores {
            rows: m,
            cols: n,
            row_offsets: vec![0],
            col_indices: Vec::new(),
            values: Vec::new(),
        };
        for i in 0..m {
            let forced = rng.random_range(0..n);
            for j in 0..n {
                if j == forced || rng.random_bool(keep) {
                    let s = rng.random_range(-3.0..3.0);
                    dense[i * n + j] = s;
                    sparse.col_indices.push(j as u32);
                    sparse.values.push(s);
                }
            }
            sparse.row_offsets.push(sparse.values.len());
        }
        (sparse, dense)
    }

    #[test]
    fn iterates_equal_the_dense_reference_on_the_pattern() {
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        for (m, n, keep, iterations) in [(5, 7, 1.0, 3), (40, 30, 0.2, 3), (300, 280, 0.05, 10)] {
            let (sparse, dense) = random_problem(&mut rng, m, n, keep);
            let opts = SinkhornOptions::fixed(iterations);
            let got = sparse_sinkhorn(&sparse, 0.5, &opts).unwrap();
            let want = sinkhorn_log(&SinkhornProblem::new(&dense, m, n, 0.5), &opts).unwrap();
            for i in 0..m {
                let range = sparse.row_offsets[i]..sparse.row_offsets[i + 1];
                for k in range {
                    let j = sparse.col_indices[k] as usize;
                    assert_relative_eq!(got.values[k], want.at(i, j), max_relative = 1e-9);
                }
                assert_relative_eq!(got.dustbin_col[i], want.at(i, n), max_relative = 1e-9);
            }
            for j in 0..n {
                assert_relative_eq!(got.dustbin_row[j], want.at(m, j), max_relative = 1e-9);
            }
            assert_relative_eq!(got.marginal_error, want.marginal_error, max_relative = 1e-6);
            assert_eq!(got.iterations, want.iterations);
        }
    }

    #[test]
    fn the_stopping_test_is_the_references() {
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let (sparse, dense) = random_problem(&mut rng, 20, 25, 0.3);
        let opts = SinkhornOptions::to_tolerance(1e-8, 500);
        let got = sparse_sinkhorn(&sparse, 0.0, &opts).unwrap();
        let want = sinkhorn_log(&SinkhornProblem::new(&dense, 20, 25, 0.0), &opts).unwrap();
        assert_eq!(got.iterations, want.iterations);
        assert!(got.iterations < 500 && got.marginal_error <= 1e-7);
    }

    #[test]
    fn mutual_best_equals_the_dense_plans() {
        let mut rng = ChaCha8Rng::seed_from_u64(43);
        let (m, n) = (60, 50);
        let (sparse, dense) = random_problem(&mut rng, m, n, 0.15);
        let opts = SinkhornOptions::fixed(3);
        let plan = sparse_sinkhorn(&sparse, 0.2, &opts).unwrap();
        let full = sinkhorn_log(&SinkhornProblem::new(&dense, m, n, 0.2), &opts).unwrap();
        let inner: Vec<f64> = (0..m)
            .flat_map(|i| (0..n).map(move |j| (i, j)))
            .map(|(i, j)| full.at(i, j))
            .collect();
        for threshold in [0.0, 0.2] {
            let got = sparse_mutual_best(&sparse, &plan, threshold).unwrap();
            let want = crate::hard_match::from_plan(
                &inner,
                m,
                n,
                &crate::hard_match::HardMatchOptions {
                    threshold,
                    ..Default::default()
                },
            )
            .unwrap();
            let got: Vec<(usize, usize)> = got.iter().map(|&(i, j, _)| (i, j)).collect();
            let want: Vec<(usize, usize)> = want.iter().map(|h| (h.row, h.col)).collect();
            assert_eq!(got, want, "threshold {threshold}");
            assert!(!got.is_empty());
        }
        // A plan of another pattern is refused, not read out of bounds.
        let mut other = plan.clone();
        other.values.pop();
        assert!(matches!(
            sparse_mutual_best(&sparse, &other, 0.0),
            Err(MatchingError::ShapeMismatch { .. })
        ));
    }

    #[test]
    fn bad_patterns_and_scores_are_typed_errors() {
        let good = SparseScores {
            rows: 2,
            cols: 3,
            row_offsets: vec![0, 2, 3],
            col_indices: vec![0, 2, 1],
            values: vec![1.0_f32, 0.5, 2.0],
        };
        let opts = SinkhornOptions::fixed(3);
        assert!(sparse_sinkhorn(&good, 0.0, &opts).is_ok());
        let mut unordered = good.clone();
        unordered.col_indices = vec![2, 0, 1];
        let mut out_of_range = good.clone();
        out_of_range.col_indices[2] = 3;
        let mut offsets = good.clone();
        offsets.row_offsets = vec![0, 2, 2];
        let mut nan = good.clone();
        nan.values[1] = f32::NAN;
        let empty = SparseScores::<f32> {
            rows: 0,
            cols: 3,
            row_offsets: vec![0],
            col_indices: vec![],
            values: vec![],
        };
        for (bad, what) in [
            (unordered, "increasing"),
            (out_of_range, "in range"),
            (offsets, "row offsets"),
            (nan, "non-finite"),
            (empty, "empty"),
        ] {
            let err = sparse_sinkhorn(&bad, 0.0, &opts).unwrap_err().to_string();
            assert!(err.contains(what), "{err}");
        }
        assert!(sparse_sinkhorn(&good, f32::NAN, &opts).is_err());
        assert!(sparse_sinkhorn(&good, 0.0, &SinkhornOptions::fixed(0)).is_err());
    }
}
