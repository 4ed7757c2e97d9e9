//! Sinkhorn normalization with slack (a dustbin row and column) and its implicit backward
//! pass.
//!
//! # Formulation
//!
//! The input is a row-major `m x n` matrix of *similarity scores* `S` (larger means a
//! better match) and a scalar dustbin score `alpha`. The problem is posed on the augmented
//! `(m+1) x (n+1)` matrix
//!
//! ```text
//!         [ S        alpha 1_m ]
//! S_aug = [                    ]
//!         [ alpha 1_n^T  alpha ]
//! ```
//!
//! and the transport plan is
//!
//! ```text
//! P_ij = exp(S_aug_ij + f_i + g_j),     P 1 = a,   P^T 1 = b,
//! ```
//!
//! with log duals `f` (length `m+1`) and `g` (length `n+1`). With slack marginals
//! ([`Marginals::Slack`], the default) `a = [1, ..., 1, n]` and `b = [1, ..., 1, m]`: every
//! real row and column carries unit mass and the dustbins absorb whatever is unmatched.
//! This is SuperGlue's `log_optimal_transport` *multiplied back* by `m + n`: SuperGlue
//! normalizes the marginals to sum to one, iterates, and returns `log P + log(m + n)`, which
//! is exactly `log` of the plan returned here (same iterates, same number of iterations).
//! Arbitrary positive marginals with equal sums may be passed instead
//! ([`Marginals::Custom`]).
//!
//! # Sign and temperature
//!
//! `P` maximizes `<P, S_aug> + H(P)` under the marginal constraints, `H` the entropy. The
//! paper (like most optimal-transport texts) writes a *cost* `C` and a temperature
//! `epsilon`, `P = exp((-C + f + g) / epsilon)`: callers pass `S = -C / epsilon` and
//! `alpha = -c_dustbin / epsilon`. No temperature is applied inside this module.
//!
//! # Iteration
//!
//! One iteration is the pair of block-coordinate updates, starting from `g = 0`,
//!
//! ```text
//! f_i = log a_i - logsumexp_j (S_aug_ij + g_j)
//! g_j = log b_j - logsumexp_i (S_aug_ij + f_i)
//! ```
//!
//! After an iteration the column marginals hold exactly; the row violation
//! `max_i |(P 1)_i - a_i| / a_i` of the current iterate is known for free at the start of
//! the next one and serves as the stopping test (`<= tolerance`). The returned
//! [`SinkhornOutput::marginal_error`] is the maximum relative violation over *all* rows and
//! columns of the returned plan.
//!
//! # Entry points
//!
//! - [`sinkhorn_log`]: log-domain reference ([`reference`]).
//! - [`sinkhorn`]: the fast path, exp-domain scaling with absorption into the log duals,
//!   stable for any score magnitude ([`fast`]); [`sinkhorn_batch`] runs many problems in
//!   parallel ([`batch`]), [`sinkhorn_backward_batch`] their backward passes.
//! - [`sparse::sparse_sinkhorn`]: the log-domain iterations on a sparse pattern of scores
//!   (the dustbin row and column dense), for candidate pairs ([`sparse`]).
//! - [`sinkhorn_backward`]: the vector-Jacobian product by implicit differentiation at the
//!   fixed point ([`backward`]).

pub mod backward;
pub mod batch;
pub mod fast;
pub mod reference;
pub(crate) mod scalar;
pub mod sparse;

pub use backward::{
    BackwardOptions, BackwardSolver, PlanGradient, SinkhornGradient, sinkhorn_backward,
};
pub use batch::{sinkhorn_backward_batch, sinkhorn_batch};
pub use fast::{MutualMatches, sinkhorn, sinkhorn_into, sinkhorn_into_with_mutual_best};
pub use reference::sinkhorn_log;
pub use scalar::SinkhornScalar;

use crate::error::MatchingError;

/// The marginals of the augmented problem.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Marginals<'a, T> {
    /// SuperGlue's slack marginals: rows `[1, ..., 1, n]`, columns `[1, ..., 1, m]`.
    Slack,
    /// Arbitrary positive marginals over the augmented matrix, `rows` of length `m + 1`
    /// and `cols` of length `n + 1`, with equal sums.
    Custom {
        /// Row marginal `a`, the dustbin row's entry last.
        rows: &'a [T],
        /// Column marginal `b`, the dustbin column's entry last.
        cols: &'a [T],
    },
}

/// One Sinkhorn problem: a borrowed row-major score matrix with its dustbin score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinkhornProblem<'a, T> {
    /// Similarity scores `S`, row-major, `rows * cols` entries.
    pub scores: &'a [T],
    /// Number of rows `m` of `S` (without the dustbin).
    pub rows: usize,
    /// Number of columns `n` of `S` (without the dustbin).
    pub cols: usize,
    /// Dustbin score `alpha`, shared by the whole dustbin row and column.
    pub dustbin: T,
    /// Marginals of the augmented problem.
    pub marginals: Marginals<'a, T>,
}

impl<'a, T> SinkhornProblem<'a, T> {
    /// A problem with slack marginals ([`Marginals::Slack`]).
    pub fn new(scores: &'a [T], rows: usize, cols: usize, dustbin: T) -> Self {
        Self {
            scores,
            rows,
            cols,
            dustbin,
            marginals: Marginals::Slack,
        }
    }

    /// The same problem with custom marginals over the augmented matrix.
    pub fn with_marginals(self, rows: &'a [T], cols: &'a [T]) -> Self {
        Self {
            marginals: Marginals::Custom { rows, cols },
            ..self
        }
    }
}

/// Stopping rule of the forward iterations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinkhornOptions {
    /// Iteration cap (at least 1). One iteration updates `f` then `g`.
    pub max_iterations: usize,
    /// Stop once the relative row-marginal violation is `<= tolerance`; `0` runs exactly
    /// `max_iterations` iterations (SuperGlue's fixed count). For `f32` use `>= 1e-5`.
    pub tolerance: f64,
}

impl SinkhornOptions {
    /// Exactly `iterations` iterations, no early stop (SuperGlue's behaviour).
    pub fn fixed(iterations: usize) -> Self {
        Self {
            max_iterations: iterations,
            tolerance: 0.0,
        }
    }

    /// Iterate until the relative marginal violation is `<= tolerance`, at most
    /// `max_iterations` times.
    pub fn to_tolerance(tolerance: f64, max_iterations: usize) -> Self {
        Self {
            max_iterations,
            tolerance,
        }
    }
}

impl Default for SinkhornOptions {
    /// 100 iterations at most, stopping at a relative violation of `1e-6`.
    fn default() -> Self {
        Self {
            max_iterations: 100,
            tolerance: 1e-6,
        }
    }
}

/// The result of a forward pass.
#[derive(Debug, Clone, PartialEq)]
pub struct SinkhornOutput<T> {
    /// The transport plan over the augmented matrix, row-major `(m+1) x (n+1)`; the last
    /// row and column are the dustbins.
    pub plan: Vec<T>,
    /// `m`, rows of the score matrix (the plan has `m + 1`).
    pub rows: usize,
    /// `n`, columns of the score matrix (the plan has `n + 1`).
    pub cols: usize,
    /// Log row duals `f` (length `m + 1`): `P_ij = exp(S_aug_ij + f_i + g_j)`.
    pub log_row_duals: Vec<T>,
    /// Log column duals `g` (length `n + 1`).
    pub log_col_duals: Vec<T>,
    /// Iterations performed.
    pub iterations: usize,
    /// Maximum relative marginal violation of [`Self::plan`] over all rows and columns.
    pub marginal_error: f64,
    /// Whether `marginal_error <= tolerance` (always `false` for `tolerance == 0` unless the
    /// plan is exact).
    pub converged: bool,
}

impl<T: SinkhornScalar> SinkhornOutput<T> {
    /// Number of columns of the augmented plan, `n + 1` (its row stride).
    pub fn plan_cols(&self) -> usize {
        self.cols + 1
    }

    /// Entry `(i, j)` of the augmented plan (`i <= m`, `j <= n`).
    pub fn at(&self, i: usize, j: usize) -> T {
        self.plan[i * (self.cols + 1) + j]
    }

    /// The `m x n` block of the plan without the dustbins, row-major.
    pub fn inner_plan(&self) -> Vec<T> {
        let c = self.cols + 1;
        (0..self.rows)
            .flat_map(|i| self.plan[i * c..i * c + self.cols].iter().copied())
            .collect()
    }
}

/// A validated problem: dimensions and marginals in both domains.
pub(crate) struct Checked<T> {
    pub m: usize,
    pub n: usize,
    pub a: Vec<T>,
    pub b: Vec<T>,
    pub log_a: Vec<T>,
    pub log_b: Vec<T>,
}

fn check_finite<T: SinkhornScalar>(what: &'static str, xs: &[T]) -> Result<(), MatchingError> {
    match xs.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(MatchingError::NonFinite { what, index }),
        None => Ok(()),
    }
}

fn check_marginal<T: SinkhornScalar>(
    what: &'static str,
    xs: &[T],
    len: usize,
) -> Result<f64, MatchingError> {
    if xs.len() != len {
        return Err(MatchingError::ShapeMismatch {
            what,
            expected: len.to_string(),
            got: xs.len().to_string(),
        });
    }
    check_finite(what, xs)?;
    if let Some(index) = xs.iter().position(|x| *x <= T::ZERO) {
        return Err(MatchingError::NonPositive {
            what,
            index,
            value: xs[index].to_f64(),
        });
    }
    Ok(xs.iter().map(|x| x.to_f64()).sum())
}

/// Validates a problem and its options; every failure names the offending input.
pub(crate) fn check<T: SinkhornScalar>(
    problem: &SinkhornProblem<'_, T>,
    options: &SinkhornOptions,
) -> Result<Checked<T>, MatchingError> {
    let checked = check_all_but_scores(problem, options)?;
    check_scores(problem)?;
    Ok(checked)
}

/// The finiteness check of the scores, the one part of [`check`] that reads all `m x n` of
/// them; the fast path folds it into its first pass and calls this only to name the entry.
pub(crate) fn check_scores<T: SinkhornScalar>(
    problem: &SinkhornProblem<'_, T>,
) -> Result<(), MatchingError> {
    check_finite("sinkhorn scores", problem.scores)
}

/// [`check`] without reading the scores: shapes, options, dustbin score and marginals.
pub(crate) fn check_all_but_scores<T: SinkhornScalar>(
    problem: &SinkhornProblem<'_, T>,
    options: &SinkhornOptions,
) -> Result<Checked<T>, MatchingError> {
    let (m, n) = (problem.rows, problem.cols);
    if m == 0 || n == 0 {
        return Err(MatchingError::Empty {
            what: "sinkhorn scores",
        });
    }
    if m.checked_mul(n) != Some(problem.scores.len()) {
        return Err(MatchingError::ShapeMismatch {
            what: "sinkhorn scores",
            expected: format!("{m} x {n} = {}", m.saturating_mul(n)),
            got: problem.scores.len().to_string(),
        });
    }
    if options.max_iterations == 0 {
        return Err(MatchingError::InvalidParameter {
            what: "sinkhorn max_iterations",
            value: 0.0,
        });
    }
    if !(options.tolerance >= 0.0 && options.tolerance.is_finite()) {
        return Err(MatchingError::InvalidParameter {
            what: "sinkhorn tolerance",
            value: options.tolerance,
        });
    }
    check_finite("sinkhorn dustbin score", &[problem.dustbin])?;
    let (a, b) = match problem.marginals {
        Marginals::Slack => {
            let mut a = vec![T::ONE; m + 1];
            a[m] = T::from_f64(n as f64);
            let mut b = vec![T::ONE; n + 1];
            b[n] = T::from_f64(m as f64);
            (a, b)
        }
        Marginals::Custom { rows, cols } => {
            let sa = check_marginal("sinkhorn row marginal", rows, m + 1)?;
            let sb = check_marginal("sinkhorn column marginal", cols, n + 1)?;
            if (sa - sb).abs() > T::MASS_TOLERANCE * sa.max(sb) {
                return Err(MatchingError::MarginalMassMismatch { rows: sa, cols: sb });
            }
            (rows.to_vec(), cols.to_vec())
        }
    };
    let log_a = a.iter().map(|x| x.ln()).collect();
    let log_b = b.iter().map(|x| x.ln()).collect();
    Ok(Checked {
        m,
        n,
        a,
        b,
        log_a,
        log_b,
    })
}

/// Maximum relative violation of the marginals by a row-major `a.len() x b.len()` plan,
/// from its row sums `r` and column sums `c`.
pub(crate) fn marginal_violation<T: SinkhornScalar>(r: &[T], c: &[T], a: &[T], b: &[T]) -> f64 {
    let rel = |x: &T, t: &T| ((x.to_f64() - t.to_f64()) / t.to_f64()).abs();
    let er = r.iter().zip(a).map(|(x, t)| rel(x, t));
    let ec = c.iter().zip(b).map(|(x, t)| rel(x, t));
    // NaN propagates as "not converged" through `f64::max`'s NaN-ignoring rule, so use a
    // fold that keeps NaN.
    er.chain(ec).fold(0.0, |acc: f64, e| {
        if e.is_nan() || acc.is_nan() {
            f64::NAN
        } else {
            acc.max(e)
        }
    })
}

/// Checks that an output plan is finite; a non-finite plan is reported, never returned.
pub(crate) fn check_output<T: SinkhornScalar>(
    out: &SinkhornOutput<T>,
) -> Result<(), MatchingError> {
    if !out.marginal_error.is_finite() {
        return Err(MatchingError::Diverged {
            what: "sinkhorn plan",
            iteration: out.iterations,
        });
    }
    check_finite("sinkhorn plan", &out.plan).map_err(|_| MatchingError::Diverged {
        what: "sinkhorn plan",
        iteration: out.iterations,
    })
}
