//! The backward pass of Sinkhorn: vector-Jacobian product from a gradient on the plan to
//! gradients on the scores and the dustbin score, by implicit differentiation at the fixed
//! point (Eisenberger et al., "A unified framework for implicit Sinkhorn differentiation",
//! CVPR 2022).
//!
//! # Derivation
//!
//! At the fixed point `P = exp(S_aug + f 1^T + 1 g^T)` with `P 1 = r`, `P^T 1 = c`.
//! Differentiating the constraints, `dP_ij = P_ij (dS_ij + df_i + dg_j)` and
//!
//! ```text
//! [ diag(r)  P       ] [df]     [ rowsum(P o dS) ]
//! [ P^T      diag(c) ] [dg] = - [ colsum(P o dS) ].
//! ```
//!
//! The matrix `H` is singular along `(1, -1)` (the gauge `f + t, g - t`); fixing `dg_d = 0`
//! for the column `d` of largest mass removes it. For `L(P)` let `Q = dL/dP o P` (or
//! `Q = dL/dlog P`), `q_r = Q 1`, `q_c = Q^T 1`. Solving `H [x; y] = [q_r; q_c]` (with
//! `y_d = 0`) gives
//!
//! ```text
//! dL/dS_aug_ij = Q_ij - P_ij (x_i + y_j),       dL/dalpha = sum of dL/dS_aug over the dustbins.
//! ```
//!
//! Eliminating `x = (q_r - P y) / r` leaves the Schur complement on the columns,
//!
//! ```text
//! (diag(c) - P^T diag(1/r) P) y = q_c - P^T (q_r / r),     restricted to j != d,
//! ```
//!
//! symmetric positive definite. It is solved by Jacobi-preconditioned conjugate gradients,
//! one streaming pass over `P` per iteration (`t_i = P_i . y / r_i`, then `sum_i t_i P_i`),
//! or, for a small side, densely by a Cholesky factorization with faer. Memory is
//! `O(m + n)` besides the plan and the output, independent of the forward iteration count.
//!
//! `r` and `c` are the plan's actual marginals, so `H` is the exact Jacobian of the
//! constraints at the returned plan; the gradient is exact at convergence and approximate
//! (like the forward) otherwise. Gradients with respect to the marginals are not computed.

use faer::prelude::*;
use faer::{Mat, Side};
use rayon::prelude::*;

use super::SinkhornOutput;
use super::scalar::{SinkhornScalar, dispatch, simd_kernel};
use crate::error::MatchingError;

/// The incoming gradient, on the plan or on its logarithm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlanGradient<'a, T> {
    /// `dL/dP` over the augmented `(m+1) x (n+1)` plan, row-major.
    Augmented(&'a [T]),
    /// `dL/dP` over the `m x n` block only (the dustbin entries get zero gradient).
    Inner(&'a [T]),
    /// `dL/d(log P)` over the augmented plan (for callers that consume `log P`, as
    /// SuperGlue's log-assignment does).
    LogAugmented(&'a [T]),
}

/// How the `n x n` Schur-complement system is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BackwardSolver {
    /// Dense Cholesky for `n <= 256`, conjugate gradients above (and as the fallback).
    #[default]
    Auto,
    /// Jacobi-preconditioned conjugate gradients, `O(mn)` per iteration.
    ConjugateGradient,
    /// Dense Schur complement (`O(m n^2)`) and a Cholesky solve with faer.
    Dense,
}

/// Options of the backward solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackwardOptions {
    /// Which solver.
    pub solver: BackwardSolver,
    /// Relative residual `||rhs - A y|| / ||rhs||` at which conjugate gradients stop.
    pub tolerance: f64,
    /// Conjugate-gradient iteration cap.
    pub max_iterations: usize,
}

impl Default for BackwardOptions {
    /// Automatic solver, relative residual `1e-10`, at most 1000 iterations.
    fn default() -> Self {
        Self {
            solver: BackwardSolver::Auto,
            tolerance: 1e-10,
            max_iterations: 1000,
        }
    }
}

/// Gradients of the loss with respect to the inputs of the forward pass.
#[derive(Debug, Clone, PartialEq)]
pub struct SinkhornGradient<T> {
    /// `dL/dS`, row-major `m x n`.
    pub scores: Vec<T>,
    /// `dL/dalpha`.
    pub dustbin: T,
    /// Conjugate-gradient iterations (0 for the dense solve).
    pub solver_iterations: usize,
    /// Final relative residual of the linear solve.
    pub residual: f64,
}

/// A chunk of row sums, `Q` row sums and column accumulators.
type Chunk3<'x> = (usize, ((&'x mut [f64], &'x mut [f64]), &'x mut [f64]));

const DENSE_MAX: usize = 256;
const CHUNK_ENTRIES: usize = 16 * 1024;
const MAX_CHUNKS: usize = 64;
const LANES: usize = 8;

/// `sum_k x_k y_k` with `x` converted to `f64`.
#[inline(always)]
fn dot_mixed<T: SinkhornScalar>(x: &[T], y: &[f64]) -> f64 {
    let n = x.len().min(y.len());
    let (xc, xr) = x[..n].as_chunks::<LANES>();
    let (yc, yr) = y[..n].as_chunks::<LANES>();
    let mut acc = [0.0; LANES];
    for (a, b) in xc.iter().zip(yc) {
        for l in 0..LANES {
            acc[l] += a[l].to_f64() * b[l];
        }
    }
    let mut s: f64 = acc.iter().sum();
    for (a, b) in xr.iter().zip(yr) {
        s += a.to_f64() * b;
    }
    s
}

/// `y += alpha x` with `x` converted to `f64`.
#[inline(always)]
fn axpy_mixed<T: SinkhornScalar>(alpha: f64, x: &[T], y: &mut [f64]) {
    let n = x.len().min(y.len());
    let (xc, xr) = x[..n].as_chunks::<LANES>();
    let (yc, yr) = y[..n].as_chunks_mut::<LANES>();
    for (a, b) in xc.iter().zip(yc) {
        for l in 0..LANES {
            b[l] += alpha * a[l].to_f64();
        }
    }
    for (a, b) in xr.iter().zip(yr) {
        *b += alpha * a.to_f64();
    }
}

/// Row-chunk layout shared by the passes: fixed by the shape, not the thread count.
struct Layout {
    r: usize,
    c: usize,
    rows_per_chunk: usize,
    chunks: usize,
}

impl Layout {
    fn new(r: usize, c: usize) -> Self {
        let chunks = (r * c / CHUNK_ENTRIES).clamp(1, MAX_CHUNKS).min(r);
        let rows_per_chunk = r.div_ceil(chunks);
        Self {
            r,
            c,
            rows_per_chunk,
            chunks: r.div_ceil(rows_per_chunk),
        }
    }
}

/// Applies the gradient convention: `Q_ij` for row `i` into `q`.
#[inline(always)]
fn q_row<T: SinkhornScalar>(
    grad: &PlanGradient<'_, T>,
    prow: &[T],
    i: usize,
    m: usize,
    q: &mut [f64],
) {
    let c = prow.len();
    let n = c - 1;
    match grad {
        PlanGradient::Augmented(gr) => {
            for ((qj, gj), pj) in q.iter_mut().zip(&gr[i * c..(i + 1) * c]).zip(prow) {
                *qj = gj.to_f64() * pj.to_f64();
            }
        }
        PlanGradient::LogAugmented(gr) => {
            for (qj, gj) in q.iter_mut().zip(&gr[i * c..(i + 1) * c]) {
                *qj = gj.to_f64();
            }
        }
        PlanGradient::Inner(gr) => {
            q.fill(0.0);
            if i < m {
                for ((qj, gj), pj) in q.iter_mut().zip(&gr[i * n..(i + 1) * n]).zip(prow) {
                    *qj = gj.to_f64() * pj.to_f64();
                }
            }
        }
    }
}

/// The vector-Jacobian product of the Sinkhorn forward pass at `forward` (from either
/// [`super::sinkhorn`] or [`super::sinkhorn_log`]): `grad` on the plan to gradients on the
/// scores and the dustbin score (see the [module docs](self)). All solver arithmetic is in
/// `f64`, for `f32` plans too.
///
/// ```
/// use anchorreg_matching::sinkhorn::{
///     BackwardOptions, PlanGradient, SinkhornOptions, SinkhornProblem, sinkhorn,
///     sinkhorn_backward,
/// };
/// let scores = [2.0, -1.0, 0.0, 1.0];
/// let fwd = sinkhorn(
///     &SinkhornProblem::new(&scores, 2, 2, 0.5),
///     &SinkhornOptions::to_tolerance(1e-12, 1000),
/// )
/// .unwrap();
/// // L = P_00: raising S_00 raises P_00.
/// let mut dl_dp = vec![0.0; 9];
/// dl_dp[0] = 1.0;
/// let grad = sinkhorn_backward(&fwd, PlanGradient::Augmented(&dl_dp), &BackwardOptions::default())
///     .unwrap();
/// assert!(grad.scores[0] > 0.0);
/// ```
pub fn sinkhorn_backward<T: SinkhornScalar>(
    forward: &SinkhornOutput<T>,
    grad: PlanGradient<'_, T>,
    options: &BackwardOptions,
) -> Result<SinkhornGradient<T>, MatchingError> {
    let (m, n) = (forward.rows, forward.cols);
    let (r, c) = (m + 1, n + 1);
    if m == 0 || n == 0 {
        return Err(MatchingError::Empty {
            what: "sinkhorn plan",
        });
    }
    if forward.plan.len() != r * c {
        return Err(MatchingError::ShapeMismatch {
            what: "sinkhorn plan",
            expected: format!("{r} x {c}"),
            got: forward.plan.len().to_string(),
        });
    }
    let (gslice, expected, what) = match &grad {
        PlanGradient::Augmented(g) => (*g, r * c, "plan gradient (augmented)"),
        PlanGradient::LogAugmented(g) => (*g, r * c, "log-plan gradient (augmented)"),
        PlanGradient::Inner(g) => (*g, m * n, "plan gradient (inner)"),
    };
    if gslice.len() != expected {
        return Err(MatchingError::ShapeMismatch {
            what,
            expected: expected.to_string(),
            got: gslice.len().to_string(),
        });
    }
    if let Some(index) = gslice.iter().position(|x| !x.is_finite()) {
        return Err(MatchingError::NonFinite { what, index });
    }
    if let Some(index) = forward.plan.iter().position(|x| !x.is_finite()) {
        return Err(MatchingError::NonFinite {
            what: "sinkhorn plan",
            index,
        });
    }
    if let Some(index) = forward.plan.iter().position(|x| *x < T::ZERO) {
        return Err(MatchingError::NonPositive {
            what: "sinkhorn plan",
            index,
            value: forward.plan[index].to_f64(),
        });
    }
    let (tol, maxit) = (options.tolerance, options.max_iterations);
    if !(tol > 0.0 && tol.is_finite()) {
        return Err(MatchingError::InvalidParameter {
            what: "backward tolerance",
            value: tol,
        });
    }
    let lay = Layout::new(r, c);
    let plan = &forward.plan;
    let par = lay.chunks > 1;

    // Pass 1: row sums r, row sums of Q, and per-chunk column accumulators of
    // P (col sums), Q (col sums), P^2 / r (Jacobi diagonal) and (q_r / r) P (rhs).
    let mut rows = vec![0.0; r];
    let mut qr = vec![0.0; r];
    let mut acc = vec![0.0; lay.chunks * 4 * c];
    let rpc = lay.rows_per_chunk;
    let pass1 = |(ch, ((rc, qc), ac)): Chunk3<'_>| {
        dispatch(|| {
            let (pc, rest) = ac.split_at_mut(c);
            let (qcol, rest) = rest.split_at_mut(c);
            let (dc, tc) = rest.split_at_mut(c);
            let mut q = vec![0.0; c];
            for (di, (ri, qri)) in rc.iter_mut().zip(qc.iter_mut()).enumerate() {
                let i = ch * rpc + di;
                let prow = &plan[i * c..(i + 1) * c];
                q_row(&grad, prow, i, m, &mut q);
                let mut s = 0.0;
                for (pj, pcj) in prow.iter().zip(pc.iter_mut()) {
                    let p = pj.to_f64();
                    s += p;
                    *pcj += p;
                }
                let sq: f64 = q.iter().sum();
                for (qj, qcj) in q.iter().zip(qcol.iter_mut()) {
                    *qcj += *qj;
                }
                *ri = s;
                *qri = sq;
                if s > 0.0 {
                    for ((pj, dj), tj) in prow.iter().zip(dc.iter_mut()).zip(tc.iter_mut()) {
                        let p = pj.to_f64();
                        *dj += p * p / s;
                        *tj += p * (sq / s);
                    }
                }
            }
        })
    };
    if par {
        rows.par_chunks_mut(rpc)
            .zip(qr.par_chunks_mut(rpc))
            .zip(acc.par_chunks_mut(4 * c))
            .enumerate()
            .for_each(pass1);
    } else {
        rows.chunks_mut(rpc)
            .zip(qr.chunks_mut(rpc))
            .zip(acc.chunks_mut(4 * c))
            .enumerate()
            .for_each(pass1);
    }
    let mut sums = vec![0.0; 4 * c];
    for a in acc.chunks(4 * c) {
        for (s, x) in sums.iter_mut().zip(a) {
            *s += *x;
        }
    }
    drop(acc);
    let (cols, rest) = sums.split_at(c);
    let (qc, rest) = rest.split_at(c);
    let (dsum, tsum) = rest.split_at(c);
    if let Some(index) = rows.iter().position(|x| *x <= 0.0) {
        return Err(MatchingError::NonPositive {
            what: "sinkhorn plan row sum",
            index,
            value: rows[index],
        });
    }
    if let Some(index) = cols.iter().position(|x| *x <= 0.0) {
        return Err(MatchingError::NonPositive {
            what: "sinkhorn plan column sum",
            index,
            value: cols[index],
        });
    }
    // Drop the constraint of the heaviest column (the dustbin for slack marginals).
    let drop = (0..c).fold(0, |best, j| if cols[j] > cols[best] { j } else { best });
    let mut rhs: Vec<f64> = (0..c).map(|j| qc[j] - tsum[j]).collect();
    rhs[drop] = 0.0;
    let diag: Vec<f64> = (0..c)
        .map(|j| {
            if j == drop {
                1.0
            } else {
                (cols[j] - dsum[j]).max(1e-12 * cols[j])
            }
        })
        .collect();

    let use_dense = match options.solver {
        BackwardSolver::Dense => true,
        BackwardSolver::ConjugateGradient => false,
        BackwardSolver::Auto => c - 1 <= DENSE_MAX,
    };
    let mut solved = None;
    if use_dense {
        match dense_solve(plan, &lay, &rows, cols, &rhs, drop) {
            Some(y) => solved = Some((y, 0)),
            None if options.solver == BackwardSolver::Dense => {
                return Err(MatchingError::SolveFailed {
                    what: "sinkhorn backward dense Cholesky",
                    iterations: 0,
                    residual: f64::NAN,
                });
            }
            None => {}
        }
    }
    let (y, iterations, residual) = match solved {
        Some((y, it)) => {
            let res = relative_residual(plan, &lay, &rows, cols, &rhs, &y, drop);
            (y, it, res)
        }
        None => {
            let (y, it, res) = cg(plan, &lay, &rows, cols, &rhs, &diag, drop, tol, maxit);
            if res.is_nan() || res > tol {
                return Err(MatchingError::SolveFailed {
                    what: "sinkhorn backward conjugate gradients",
                    iterations: it,
                    residual: res,
                });
            }
            (y, it, res)
        }
    };

    // Final pass: x_i = (q_r_i - P_i . y) / r_i, dL/dS_aug_ij = Q_ij - P_ij (x_i + y_j).
    let mut scores = vec![T::ZERO; r * n];
    let mut dustbin_parts = vec![0.0; lay.chunks];
    let out_rows_per_chunk = rpc;
    let pass_out = |(ch, (gc, dc)): (usize, (&mut [T], &mut [f64]))| {
        dispatch(|| {
            let mut q = vec![0.0; c];
            let mut dust = 0.0;
            let first = ch * out_rows_per_chunk;
            let last = ((ch + 1) * out_rows_per_chunk).min(r);
            for i in first..last {
                let prow = &plan[i * c..(i + 1) * c];
                q_row(&grad, prow, i, m, &mut q);
                let xi = (qr[i] - dot_mixed(prow, &y)) / rows[i];
                let gl = |j: usize| q[j] - prow[j].to_f64() * (xi + y[j]);
                if i < m {
                    let grow = &mut gc[(i - first) * n..(i - first + 1) * n];
                    for (j, gj) in grow.iter_mut().enumerate() {
                        *gj = T::from_f64(gl(j));
                    }
                    dust += gl(n);
                } else {
                    dust += (0..c).map(gl).sum::<f64>();
                }
            }
            dc[0] = dust;
        })
    };
    // Chunked like the plan: the score gradient gets a scratch row for the dustbin row.
    if par {
        scores
            .par_chunks_mut(rpc * n)
            .zip(dustbin_parts.par_chunks_mut(1))
            .enumerate()
            .for_each(pass_out);
    } else {
        scores
            .chunks_mut(rpc * n)
            .zip(dustbin_parts.chunks_mut(1))
            .enumerate()
            .for_each(pass_out);
    }
    scores.truncate(m * n);
    let dustbin = T::from_f64(dustbin_parts.iter().sum());
    if let Some(index) = scores.iter().position(|x| !x.is_finite()) {
        return Err(MatchingError::NonFinite {
            what: "sinkhorn score gradient",
            index,
        });
    }
    Ok(SinkhornGradient {
        scores,
        dustbin,
        solver_iterations: iterations,
        residual,
    })
}

/// `out = (diag(c) - P^T diag(1/r) P) y` on `j != drop`, `out_drop = 0` (`y_drop` is 0).
fn schur_apply<T: SinkhornScalar>(
    plan: &[T],
    lay: &Layout,
    rows: &[f64],
    cols: &[f64],
    y: &[f64],
    drop: usize,
    partials: &mut [f64],
    out: &mut [f64],
) {
    let (c, rpc) = (lay.c, lay.rows_per_chunk);
    let pass = |(ch, pc): (usize, &mut [f64])| {
        let end = ((ch + 1) * rpc).min(lay.r);
        schur_rows(plan, rows, y, ch * rpc, end, c, pc);
    };
    if lay.chunks > 1 {
        partials.par_chunks_mut(c).enumerate().for_each(pass);
    } else {
        partials.chunks_mut(c).enumerate().for_each(pass);
    }
    for j in 0..c {
        out[j] = cols[j] * y[j];
    }
    for p in partials.chunks(c) {
        for (o, x) in out.iter_mut().zip(p) {
            *o -= *x;
        }
    }
    out[drop] = 0.0;
}

simd_kernel! {
    /// Rows `start..end` of the Schur product's `P^T diag(1/r) P y`: each row's
    /// `t_i = P_i . y / r_i` and `t_i P_i` accumulated into the chunk's partial `pc`.
    fn schur_rows<T: SinkhornScalar>(
        plan: &[T],
        rows: &[f64],
        y: &[f64],
        start: usize,
        end: usize,
        c: usize,
        pc: &mut [f64],
    ) -> () {
        pc.fill(0.0);
        for i in start..end {
            let prow = &plan[i * c..(i + 1) * c];
            let t = dot_mixed(prow, y) / rows[i];
            axpy_mixed(t, prow, pc);
        }
    }
}

fn norm(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum::<f64>().sqrt()
}

fn dotf(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| a * b).sum()
}

fn relative_residual<T: SinkhornScalar>(
    plan: &[T],
    lay: &Layout,
    rows: &[f64],
    cols: &[f64],
    rhs: &[f64],
    y: &[f64],
    drop: usize,
) -> f64 {
    let mut partials = vec![0.0; lay.chunks * lay.c];
    let mut ay = vec![0.0; lay.c];
    schur_apply(plan, lay, rows, cols, y, drop, &mut partials, &mut ay);
    let bn = norm(rhs);
    if bn == 0.0 {
        return norm(&ay);
    }
    let res: Vec<f64> = rhs.iter().zip(&ay).map(|(b, a)| b - a).collect();
    norm(&res) / bn
}

/// Jacobi-preconditioned conjugate gradients on the Schur complement; returns
/// `(y, iterations, relative residual)`.
fn cg<T: SinkhornScalar>(
    plan: &[T],
    lay: &Layout,
    rows: &[f64],
    cols: &[f64],
    rhs: &[f64],
    diag: &[f64],
    drop: usize,
    tol: f64,
    maxit: usize,
) -> (Vec<f64>, usize, f64) {
    let c = lay.c;
    let mut y = vec![0.0; c];
    let bn = norm(rhs);
    if bn == 0.0 {
        return (y, 0, 0.0);
    }
    let mut partials = vec![0.0; lay.chunks * c];
    let mut res = rhs.to_vec();
    let mut z: Vec<f64> = res.iter().zip(diag).map(|(r, d)| r / d).collect();
    z[drop] = 0.0;
    let mut p = z.clone();
    let mut ap = vec![0.0; c];
    let mut rz = dotf(&res, &z);
    let mut rel = 1.0;
    for it in 0..maxit {
        schur_apply(plan, lay, rows, cols, &p, drop, &mut partials, &mut ap);
        let pap = dotf(&p, &ap);
        if pap.is_nan() || pap <= 0.0 {
            return (y, it, rel);
        }
        let step = rz / pap;
        for j in 0..c {
            y[j] += step * p[j];
            res[j] -= step * ap[j];
        }
        rel = norm(&res) / bn;
        if rel <= tol {
            return (y, it + 1, rel);
        }
        for j in 0..c {
            z[j] = res[j] / diag[j];
        }
        z[drop] = 0.0;
        let rz_new = dotf(&res, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        for j in 0..c {
            p[j] = z[j] + beta * p[j];
        }
    }
    (y, maxit, rel)
}

/// Dense Schur complement and Cholesky; `None` if it is not numerically positive definite.
fn dense_solve<T: SinkhornScalar>(
    plan: &[T],
    lay: &Layout,
    rows: &[f64],
    cols: &[f64],
    rhs: &[f64],
    drop: usize,
) -> Option<Vec<f64>> {
    let (r, c) = (lay.r, lay.c);
    let keep: Vec<usize> = (0..c).filter(|&j| j != drop).collect();
    let b = Mat::<f64>::from_fn(r, keep.len(), |i, k| {
        plan[i * c + keep[k]].to_f64() / rows[i].sqrt()
    });
    let mut a: Mat<f64> = -(b.transpose() * &b);
    for (k, &j) in keep.iter().enumerate() {
        a[(k, k)] += cols[j];
    }
    let llt = a.llt(Side::Lower).ok()?;
    let rhs_k = Col::<f64>::from_fn(keep.len(), |k| rhs[keep[k]]);
    let sol = llt.solve(&rhs_k);
    let mut y = vec![0.0; c];
    for (k, &j) in keep.iter().enumerate() {
        y[j] = sol[k];
    }
    y.iter().all(|v| v.is_finite()).then_some(y)
}
