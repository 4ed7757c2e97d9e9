//! The fast Sinkhorn path: exp-domain matrix scaling with absorption of large scalings
//! into the log duals (Schmitzer's stabilized scaling), one streaming pass over the kernel
//! per iteration, rows split over rayon.
//!
//! # Algorithm
//!
//! The plan is kept as `P = diag(u) K diag(v)` with the kernel `K = exp(S_aug + F 1^T + 1 G^T)`
//! and the absorbed log duals `F`, `G`; the log duals of the plan are `f = F + log u`,
//! `g = G + log v`. The kernel is stored factored, `K = diag(r) K' diag(e)`: the buffer
//! holds `K'` and the two short vectors `r`, `e` scale it where it is read. An exp-domain
//! iteration is
//!
//! ```text
//! u_i = a_i / (K v)_i,        v_j = b_j / (K^T u)_j,
//! ```
//!
//! done in *one* pass over the rows of `K'`: row `i` gives `(K v)_i = r_i K'_i . (e o v)`,
//! hence `u_i`, and is immediately accumulated as `u_i r_i K'_i` into `K^T u` (scaled by
//! `e` afterwards) while it is in cache.
//!
//! A *log step* is one exact log-domain iteration from the current duals: absorb
//! `F += log u`, `G += log v`, update `F` by a row `logsumexp`, then rebuild the kernel as
//! `K_ij = exp(S_aug_ij + F_i - c_j)` with `c_j = max_i (S_aug_ij + F_i)`, so that every
//! column of `K` has maximum exactly 1, and set `G = -c`, `u = 1`, `v = b / (K^T 1)`.
//! The row `logsumexp` leaves `K'_ij = exp(S_aug_ij + G_j - max_j)` in the kernel's rows,
//! and with `r_i = a_i / sum_j K'_ij` one has `S_aug_ij + F_i = log(r_i K'_ij) - G_j`. So
//! the same pass also gathers the column maxima `M_j = max_i r_i K'_ij` and column sums
//! of `r_i K'_ij` while each row is in cache: where every `K'_ij` is a normal number of at
//! least `TINY`, `c_j = log M_j - G_j`, the rebuilt kernel is `K = diag(r) K' diag(1 / M)`
//! (stored factored, no second pass and no second exponential per entry) and its column
//! sums are known. Otherwise the column maxima are taken from the scores and each entry's
//! exponential is taken again (`r = e = 1`).
//! The first iteration is a log step, so the kernel never overflows; a log step also
//! replaces any exp-domain iteration in which a scaling leaves `[1/ABSORB, ABSORB]` or a
//! row or column sum of the kernel underflows. Scores of any magnitude are therefore
//! handled, at the reference's cost when every iteration needs a log step.
//!
//! The scores' finiteness is not checked by a separate pass: a NaN or `+inf` score makes
//! its row's `F_i` NaN in the first row pass, and a `-inf` one leaves `K'_ij = 0 < TINY`;
//! either sends the check over the scores, which names the entry. The plan's finiteness
//! follows from its row sums (entries are non-negative), which the final pass computes.
//!
//! The iterates equal the reference's ([`super::sinkhorn_log`]) up to rounding, iteration
//! for iteration, and the stopping test is the same.

use rayon::prelude::*;

use super::scalar::{SinkhornScalar, add_assign, axpy, dot, max_of, min_of, simd_kernel, sum_of};
use super::{
    Checked, SinkhornOptions, SinkhornOutput, SinkhornProblem, check_all_but_scores, check_scores,
    marginal_violation,
};
use crate::error::MatchingError;

/// Where a pass over a chunk of rows reads its scores: the score matrix, the dustbin row,
/// the shape, and the chunk's first row.
struct RowsOf<'s, T> {
    scores: &'s [T],
    dustbin_row: &'s [T],
    m: usize,
    n: usize,
    c: usize,
    first: usize,
}

simd_kernel! {
    /// The log step's row pass over a chunk: with row `i` of the kernel as scratch,
    /// `F_i = log a_i - logsumexp_j (S_ij + G_j)`, leaving
    /// `K'_ij = exp(S_ij + G_j - max_j (S_ij + G_j))` in the row,
    /// `(r_i, min_j K'_ij)` with `r_i = a_i / sum_j K'_ij` in `rc`, and the chunk's column
    /// maxima and sums of `r_i K'_ij` in `pm` and `ps`.
    fn log_rows<T: SinkhornScalar>(
        rows: &RowsOf<'_, T>,
        kc: &mut [T],
        fc: &mut [T],
        rc: &mut [(T, T)],
        pm: &mut [T],
        ps: &mut [T],
        big_g: &[T],
        alpha: T,
        log_a: &[T],
        a: &[T],
    ) -> () {
        let (m, n, c) = (rows.m, rows.n, rows.c);
        pm.fill(T::ZERO);
        ps.fill(T::ZERO);
        for (di, ((krow, fi), ri)) in kc
            .chunks_mut(c)
            .zip(fc.iter_mut())
            .zip(rc.iter_mut())
            .enumerate()
        {
            let i = rows.first + di;
            let s = score_row(rows.scores, rows.dustbin_row, m, n, i);
            for ((kj, sj), gj) in krow.iter_mut().zip(s).zip(big_g) {
                *kj = *sj + *gj;
            }
            krow[n] = alpha + big_g[n];
            let mx = max_of(krow);
            for kj in krow.iter_mut() {
                *kj = *kj - mx;
            }
            T::exp_in_place(krow);
            let sum = sum_of(krow);
            *fi = log_a[i] - mx - sum.ln();
            let scale = a[i] / sum;
            *ri = (scale, min_of(krow));
            for ((kj, mj), sj) in krow.iter().zip(pm.iter_mut()).zip(ps.iter_mut()) {
                let x = *kj * scale;
                *mj = x.max_non_negative(*mj);
                *sj += x;
            }
        }
    }
}

simd_kernel! {
    /// Column maxima `max_i (S_ij + F_i)` over rows `rows.first..end` into `pc`.
    fn column_max_rows<T: SinkhornScalar>(
        rows: &RowsOf<'_, T>,
        end: usize,
        big_f: &[T],
        alpha: T,
        pc: &mut [T],
    ) -> () {
        let (m, n) = (rows.m, rows.n);
        pc.fill(T::NEG_INFINITY);
        for i in rows.first..end {
            let s = score_row(rows.scores, rows.dustbin_row, m, n, i);
            let fi = big_f[i];
            for (pj, sj) in pc.iter_mut().zip(s) {
                let x = *sj + fi;
                *pj = if x > *pj { x } else { *pj };
            }
            let x = alpha + fi;
            pc[n] = if x > pc[n] { x } else { pc[n] };
        }
    }
}

simd_kernel! {
    /// The log step's kernel rebuild over a chunk where the row pass's kernel cannot be
    /// rescaled: `K_ij = exp(S_ij + F_i - c_j)`, the column sums accumulated into `pc`.
    fn rebuild_rows<T: SinkhornScalar>(
        rows: &RowsOf<'_, T>,
        kc: &mut [T],
        pc: &mut [T],
        big_f: &[T],
        cm: &[T],
        alpha: T,
    ) -> () {
        let (m, n, c) = (rows.m, rows.n, rows.c);
        pc.fill(T::ZERO);
        for (di, krow) in kc.chunks_mut(c).enumerate() {
            let i = rows.first + di;
            let s = score_row(rows.scores, rows.dustbin_row, m, n, i);
            let fi = big_f[i];
            for ((kj, sj), cj) in krow.iter_mut().zip(s).zip(cm) {
                *kj = *sj + fi - *cj;
            }
            krow[n] = alpha + fi - cm[n];
            T::exp_in_place(krow);
            add_assign(krow, pc);
        }
    }
}

simd_kernel! {
    /// The plan's rows of a chunk in place, `P_ij = u_i K_ij v_j`, with their sums into
    /// `rc` and the column sums accumulated into `pc`.
    fn finish_rows<T: SinkhornScalar>(
        kc: &mut [T],
        rc: &mut [T],
        pc: &mut [T],
        u: &[T],
        v: &[T],
        c: usize,
    ) -> () {
        pc.fill(T::ZERO);
        for (di, (krow, ri)) in kc.chunks_mut(c).zip(rc.iter_mut()).enumerate() {
            let ui = u[di];
            for (kj, vj) in krow.iter_mut().zip(v) {
                *kj = ui * *kj * *vj;
            }
            *ri = sum_of(krow);
            add_assign(krow, pc);
        }
    }
}

simd_kernel! {
    /// [`finish_rows`] that also scans the chunk's inner rows (global index `first + di`
    /// below `inner_rows`, the plan's rows without its slack row) over their first
    /// `c - 1` entries (without the slack column): each row's first largest entry into
    /// `best` as `(value, column)`, and per column the order key of its first largest
    /// entry over these rows into `keys`. Row indices fit in `u32` (the caller checks).
    /// `spare` (as long as `keys`) is scratch: the running keys alternate between the two
    /// buffers, because an in-place running maximum compiles to masked stores on AVX2,
    /// which are slow on AMD Zen.
    fn finish_rows_matched<T: SinkhornScalar>(
        kc: &mut [T],
        rc: &mut [T],
        pc: &mut [T],
        keys: &mut [T::OrderKey],
        spare: &mut [T::OrderKey],
        best: &mut [(T, usize)],
        u: &[T],
        v: &[T],
        c: usize,
        first: usize,
        inner_rows: usize,
    ) -> () {
        pc.fill(T::ZERO);
        keys.fill(T::LOWEST_KEY);
        // Whether the running keys are in `spare` (after an odd number of inner rows).
        let mut in_spare = false;
        for (di, ((krow, ri), bi)) in kc
            .chunks_mut(c)
            .zip(rc.iter_mut())
            .zip(best.iter_mut())
            .enumerate()
        {
            let ui = u[di];
            for (kj, vj) in krow.iter_mut().zip(v) {
                *kj = ui * *kj * *vj;
            }
            *ri = sum_of(krow);
            add_assign(krow, pc);
            let i = first + di;
            if i >= inner_rows || c < 2 {
                continue;
            }
            // Plan entries are >= +0 (products of non-negative scalings and kernel
            // entries), as order keys need.
            let inner = &krow[..c - 1];
            let row = i as u32;
            let (from, to): (&[T::OrderKey], &mut [T::OrderKey]) =
                if in_spare { (spare, keys) } else { (keys, spare) };
            for ((out, key), x) in to.iter_mut().zip(from).zip(inner) {
                let candidate = x.order_key(row);
                *out = if candidate > *key { candidate } else { *key };
            }
            in_spare = !in_spare;
            *bi = (max_of(inner), usize::MAX);
            bi.1 = first_position(inner, bi.0);
        }
        if in_spare {
            keys.copy_from_slice(spare);
        }
    }
}

/// The first index of `target` in `xs` (`usize::MAX` if absent), found a lane block at a
/// time: a branch per block instead of per entry.
#[inline(always)]
fn first_position<T: SinkhornScalar>(xs: &[T], target: T) -> usize {
    let (blocks, rest) = xs.as_chunks::<16>();
    for (b, block) in blocks.iter().enumerate() {
        if block.iter().fold(false, |hit, x| hit | (*x == target))
            && let Some(j) = block.iter().position(|x| *x == target)
        {
            return b * 16 + j;
        }
    }
    rest.iter()
        .position(|x| *x == target)
        .map_or(usize::MAX, |j| blocks.len() * 16 + j)
}

simd_kernel! {
    /// One exp-domain iteration over a chunk of stored kernel rows `kc` (rows of `c`
    /// entries, `K = diag(r) K' diag(e)`, `ev = e o v`): for each row `i`,
    /// `s = r_i K'_i . ev = (K v)_i`, the new scaling `u_i = a_i / s` into `unc`, and
    /// `u_i r_i K'_i` accumulated into the chunk's column partial sums `pc`. Returns the
    /// chunk's largest relative row-marginal error of the current iterate and whether any
    /// scaling left `bounds` or any row sum underflowed.
    fn exp_iteration_rows<T: SinkhornScalar>(
        kc: &[T],
        rfc: &[T],
        uc: &[T],
        unc: &mut [T],
        pc: &mut [T],
        ev: &[T],
        a: &[T],
        c: usize,
        bounds: (T, T),
    ) -> Stat {
        let (lo, hi) = bounds;
        pc.fill(T::ZERO);
        let mut stat = Stat::default();
        for (i, (((krow, ri), ui), uni)) in
            kc.chunks(c).zip(rfc).zip(uc).zip(unc.iter_mut()).enumerate()
        {
            let s = *ri * dot(krow, ev);
            let ai = a[i].to_f64();
            let row_mass = (*ui * s).to_f64();
            stat.err = stat.err.max(((row_mass - ai) / ai).abs());
            let un = a[i] / s;
            stat.bad |= !(s > T::TINY && un <= hi && un >= lo);
            *uni = un;
            axpy(un * *ri, krow, pc);
        }
        stat
    }
}

/// Entries per chunk of rows below which a pass is not split.
const CHUNK_ENTRIES: usize = 16 * 1024;
/// Most chunks a pass is split into; fixed so results do not depend on the thread count.
const MAX_CHUNKS: usize = 64;

/// Fast Sinkhorn with slack on `problem` (see the [module docs](super) for the formulation
/// and [`self`] for the algorithm). Same contract as [`super::sinkhorn_log`].
///
/// ```
/// use anchorreg_matching::sinkhorn::{SinkhornOptions, SinkhornProblem, sinkhorn, sinkhorn_log};
/// # use approx::assert_relative_eq;
/// let scores = [4.0_f32, -1.0, 0.0, -2.0, 3.0, 0.5];
/// let problem = SinkhornProblem::new(&scores, 2, 3, 0.0);
/// let opts = SinkhornOptions::to_tolerance(1e-5, 500);
/// let fast = sinkhorn(&problem, &opts).unwrap();
/// let reference = sinkhorn_log(&problem, &opts).unwrap();
/// for (x, y) in fast.plan.iter().zip(&reference.plan) {
///     assert_relative_eq!(*x, *y, epsilon = 1e-5);
/// }
/// ```
pub fn sinkhorn<T: SinkhornScalar>(
    problem: &SinkhornProblem<'_, T>,
    options: &SinkhornOptions,
) -> Result<SinkhornOutput<T>, MatchingError> {
    sinkhorn_into(problem, options, Vec::new())
}

/// [`sinkhorn`] with the plan written into `buffer` (resized to `(m + 1) x (n + 1)`, its
/// contents overwritten), so that a caller solving many problems of one size reuses one
/// allocation by passing the previous output's `plan` back. At 4096 x 4096 the plan is
/// 67 MB in `f32`, and a fresh one costs its page faults on every call.
///
/// ```
/// use anchorreg_matching::sinkhorn::{SinkhornOptions, SinkhornProblem, sinkhorn, sinkhorn_into};
/// let scores = [2.0f32, 0.1, 0.3, 1.5];
/// let problem = SinkhornProblem::new(&scores, 2, 2, 0.0);
/// let options = SinkhornOptions::fixed(20);
/// let first = sinkhorn_into(&problem, &options, Vec::new())?;
/// let again = sinkhorn_into(&problem, &options, first.plan.clone())?;
/// assert_eq!(again.plan, sinkhorn(&problem, &options)?.plan);
/// # Ok::<(), anchorreg_matching::MatchingError>(())
/// ```
pub fn sinkhorn_into<T: SinkhornScalar>(
    problem: &SinkhornProblem<'_, T>,
    options: &SinkhornOptions,
    buffer: Vec<T>,
) -> Result<SinkhornOutput<T>, MatchingError> {
    solve(problem, options, buffer, None).map(|(out, _)| out)
}

/// Mutual best matches `(row, column, plan entry)` of a plan's inner block.
pub type MutualMatches = Vec<(usize, usize, f64)>;

/// [`sinkhorn_into`] and the mutual best matches of its plan's inner block with plan
/// entry at least `threshold`: the same matches, in the same order, as
/// [`crate::hard_match::mutual_best_augmented`] of the returned plan, found in the pass
/// that writes the plan instead of a second pass over it (4097^2 entries at 256 x 256
/// input). Per column the pass keeps the order key of its first largest entry
/// ([`SinkhornScalar::order_key`]), per row its first largest entry.
///
/// # Errors
/// Those of [`sinkhorn_into`], and [`MatchingError::ShapeMismatch`] for more than
/// `u32::MAX` rows.
///
/// ```
/// use anchorreg_matching::hard_match::mutual_best_augmented;
/// use anchorreg_matching::sinkhorn::{SinkhornOptions, SinkhornProblem, sinkhorn_into_with_mutual_best};
/// let scores = [3.0_f32, 0.0, 0.5, 0.2, 2.5, 0.1];
/// let problem = SinkhornProblem::new(&scores, 2, 3, 0.0);
/// let (out, matches) =
///     sinkhorn_into_with_mutual_best(&problem, &SinkhornOptions::fixed(20), Vec::new(), 0.1)?;
/// assert_eq!(matches, mutual_best_augmented(&out.plan, 2, 3, 0.1));
/// assert_eq!(matches.iter().map(|m| (m.0, m.1)).collect::<Vec<_>>(), [(0, 0), (1, 1)]);
/// # Ok::<(), anchorreg_matching::MatchingError>(())
/// ```
pub fn sinkhorn_into_with_mutual_best<T: SinkhornScalar>(
    problem: &SinkhornProblem<'_, T>,
    options: &SinkhornOptions,
    buffer: Vec<T>,
    threshold: f64,
) -> Result<(SinkhornOutput<T>, MutualMatches), MatchingError> {
    // Order keys hold row indices in 32 bits.
    if u32::try_from(problem.rows).is_err() {
        return Err(MatchingError::ShapeMismatch {
            what: "sinkhorn plan for mutual best matches",
            expected: format!("at most {} rows", u32::MAX),
            got: format!("{} rows", problem.rows),
        });
    }
    solve(problem, options, buffer, Some(threshold)).map(|(out, m)| (out, m.unwrap_or_default()))
}

/// The iterations, then the plan (with the mutual best matches where `threshold` is
/// given).
fn solve<T: SinkhornScalar>(
    problem: &SinkhornProblem<'_, T>,
    options: &SinkhornOptions,
    buffer: Vec<T>,
    threshold: Option<f64>,
) -> Result<(SinkhornOutput<T>, Option<MutualMatches>), MatchingError> {
    let ck = check_all_but_scores(problem, options)?;
    let mut st = State::new(problem.scores, problem.dustbin, &ck, buffer);
    if !st.log_step() {
        check_scores(problem)?;
    }
    let mut iterations = options.max_iterations;
    for it in 1..options.max_iterations {
        match st.exp_iteration(options.tolerance) {
            Step::Converged => {
                iterations = it;
                break;
            }
            // The first log step has checked the scores.
            Step::Absorb => {
                st.log_step();
            }
            Step::Continue => {}
        }
    }
    let (out, matches) = st.finish(iterations, options.tolerance, threshold);
    // Plan entries are non-negative, so a non-finite entry makes its row sum, hence the
    // marginal error, non-finite.
    if !out.marginal_error.is_finite() {
        return Err(MatchingError::Diverged {
            what: "sinkhorn plan",
            iteration: out.iterations,
        });
    }
    Ok((out, matches))
}

enum Step {
    Converged,
    Absorb,
    Continue,
}

/// A chunk of the exp-domain pass: kernel rows, `r`, `u`, `u_new`, column accumulator,
/// stats.
type IterChunk<'x, T> = (
    usize,
    (
        (((&'x [T], &'x [T]), &'x [T]), &'x mut [T]),
        (&'x mut [T], &'x mut [Stat]),
    ),
);
/// A chunk of the log step's row pass: kernel rows, `F`, per-row scale and minimum,
/// column maxima and sums.
type RowChunk<'x, T> = (
    usize,
    (
        ((&'x mut [T], &'x mut [T]), &'x mut [(T, T)]),
        (&'x mut [T], &'x mut [T]),
    ),
);
/// A chunk of the final pass: kernel rows, row sums, column accumulator.
type FinishChunk<'x, T> = (usize, ((&'x mut [T], &'x mut [T]), &'x mut [T]));
/// A chunk of the final pass with the mutual best scan: kernel rows, row sums, column
/// accumulator, column order keys and their spare buffer, row bests.
type MatchedChunk<'x, T> = (
    usize,
    (
        ((&'x mut [T], &'x mut [T]), &'x mut [T]),
        (
            (
                &'x mut [<T as SinkhornScalar>::OrderKey],
                &'x mut [<T as SinkhornScalar>::OrderKey],
            ),
            &'x mut [(T, usize)],
        ),
    ),
);

/// The mutual best matches from the per-chunk column keys (`n` per chunk, merged by
/// maximum: the first largest entry of each column over all rows) and the inner rows'
/// bests, in row order.
fn mutual_of<T: SinkhornScalar>(
    keys: &[T::OrderKey],
    best: &[(T, usize)],
    n: usize,
    threshold: f64,
) -> MutualMatches {
    let mut column = keys[..n].to_vec();
    for chunk in keys.chunks(n).skip(1) {
        for (k, c) in column.iter_mut().zip(chunk) {
            *k = (*k).max(*c);
        }
    }
    best.iter()
        .enumerate()
        .filter(|&(i, &(v, j))| {
            j < n
                && v.to_f64() >= threshold
                && T::from_order_key(column[j]).1.map(|r| r as usize) == Some(i)
        })
        .map(|(i, &(v, j))| (i, j, v.to_f64()))
        .collect()
}

#[derive(Clone, Copy, Default)]
struct Stat {
    err: f64,
    bad: bool,
}

/// The iteration state and its scratch buffers.
struct State<'a, T> {
    scores: &'a [T],
    alpha: T,
    ck: &'a Checked<T>,
    r: usize,
    c: usize,
    /// The stored kernel `K'`, row-major `r x c`; the plan in place at the end.
    k: Vec<T>,
    /// Row factors `r` of the kernel, `K = diag(r) K' diag(e)`.
    row_factor: Vec<T>,
    /// Column factors `e`.
    col_factor: Vec<T>,
    /// `e o v`, the column vector a pass reads.
    scaled_v: Vec<T>,
    big_f: Vec<T>,
    big_g: Vec<T>,
    u: Vec<T>,
    v: Vec<T>,
    u_new: Vec<T>,
    /// `K^T u` or column sums.
    w: Vec<T>,
    /// One length-`c` accumulator per chunk.
    partials: Vec<T>,
    /// A second one, for the row pass's column sums.
    partial_sums: Vec<T>,
    stats: Vec<Stat>,
    rows_per_chunk: usize,
    parallel: bool,
}

/// Sums per-chunk accumulators (`partials`, chunks of `out.len()`) into `out`, in chunk order.
pub(super) fn sum_of_partials<T: SinkhornScalar>(partials: &[T], out: &mut [T]) {
    let c = out.len();
    out.copy_from_slice(&partials[..c]);
    for p in partials.chunks(c).skip(1) {
        add_assign(p, out);
    }
}

/// Element-wise maximum over per-chunk accumulators of length `c`.
pub(super) fn max_of_partials<T: SinkhornScalar>(partials: &[T], c: usize) -> Vec<T> {
    let mut out = partials[..c].to_vec();
    for p in partials.chunks(c).skip(1) {
        for (mj, pj) in out.iter_mut().zip(p) {
            *mj = mj.max(*pj);
        }
    }
    out
}

/// The first `n` augmented scores of row `i` (the last one is always `alpha`).
#[inline(always)]
fn score_row<'s, T>(
    scores: &'s [T],
    dustbin_row: &'s [T],
    m: usize,
    n: usize,
    i: usize,
) -> &'s [T] {
    if i < m {
        &scores[i * n..(i + 1) * n]
    } else {
        dustbin_row
    }
}

impl<'a, T: SinkhornScalar> State<'a, T> {
    /// `kernel` becomes the kernel (and finally the plan) buffer: every entry is written by
    /// the first [`Self::log_step`] before it is read, so its old contents do not matter.
    fn new(scores: &'a [T], alpha: T, ck: &'a Checked<T>, mut kernel: Vec<T>) -> Self {
        let (r, c) = (ck.m + 1, ck.n + 1);
        kernel.resize(r * c, T::ZERO);
        let chunks = (r * c / CHUNK_ENTRIES).clamp(1, MAX_CHUNKS).min(r);
        let rows_per_chunk = r.div_ceil(chunks);
        let chunks = r.div_ceil(rows_per_chunk);
        Self {
            scores,
            alpha,
            ck,
            r,
            c,
            k: kernel,
            row_factor: vec![T::ONE; r],
            col_factor: vec![T::ONE; c],
            scaled_v: vec![T::ONE; c],
            big_f: vec![T::ZERO; r],
            big_g: vec![T::ZERO; c],
            u: vec![T::ONE; r],
            v: vec![T::ONE; c],
            u_new: vec![T::ONE; r],
            w: vec![T::ZERO; c],
            partials: vec![T::ZERO; chunks * c],
            partial_sums: vec![T::ZERO; chunks * c],
            stats: vec![Stat::default(); chunks],
            rows_per_chunk,
            parallel: chunks > 1,
        }
    }

    /// Sums the per-chunk accumulators into `w` in chunk order.
    fn reduce_partials(&mut self) {
        sum_of_partials(&self.partials, &mut self.w);
    }

    /// One exact log-domain iteration from the current duals; rebuilds the kernel.
    /// Returns `false` where the row pass met a non-finite `F_i` or an entry below `TINY`:
    /// then the scores may hold a non-finite entry, and a caller that has not checked them
    /// must.
    fn log_step(&mut self) -> bool {
        let (m, n, c, rpc) = (self.ck.m, self.ck.n, self.c, self.rows_per_chunk);
        for (fi, ui) in self.big_f.iter_mut().zip(&self.u) {
            *fi += ui.ln();
        }
        for (gj, vj) in self.big_g.iter_mut().zip(&self.v) {
            *gj += vj.ln();
        }
        let dustbin_row = vec![self.alpha; n];
        let (scores, alpha, log_a, a) = (self.scores, self.alpha, &self.ck.log_a, &self.ck.a);
        let big_g = &self.big_g;
        // Per row: `r_i = a_i / sum_j K'_ij` and `min_j K'_ij` of the row pass's kernel `K'`.
        let mut row_scale = vec![(T::ZERO, T::ZERO); self.r];

        // F_i = log a_i - logsumexp_j (S_ij + G_j), with row i of K as scratch: it keeps
        // K'_ij = exp(S_ij + G_j - max_j (S_ij + G_j)); column maxima and sums of r_i K'_ij.
        let row_pass = |(ch, (((kc, fc), rc), (pm, ps))): RowChunk<'_, T>| {
            let rows = RowsOf {
                scores,
                dustbin_row: &dustbin_row,
                m,
                n,
                c,
                first: ch * rpc,
            };
            log_rows(&rows, kc, fc, rc, pm, ps, big_g, alpha, log_a, a);
        };
        if self.parallel {
            self.k
                .par_chunks_mut(rpc * c)
                .zip(self.big_f.par_chunks_mut(rpc))
                .zip(row_scale.par_chunks_mut(rpc))
                .zip(
                    self.partials
                        .par_chunks_mut(c)
                        .zip(self.partial_sums.par_chunks_mut(c)),
                )
                .enumerate()
                .for_each(row_pass);
        } else {
            self.k
                .chunks_mut(rpc * c)
                .zip(self.big_f.chunks_mut(rpc))
                .zip(row_scale.chunks_mut(rpc))
                .zip(
                    self.partials
                        .chunks_mut(c)
                        .zip(self.partial_sums.chunks_mut(c)),
                )
                .enumerate()
                .for_each(row_pass);
        }
        let finite = self.big_f.iter().all(|f| f.is_finite());
        let rescale = finite && row_scale.iter().all(|&(_, lowest)| lowest >= T::TINY);

        if rescale {
            // c_j = log M_j - G_j with M_j = max_i r_i K'_ij; K = diag(r) K' diag(1 / M),
            // whose column sums are (sum_i r_i K'_ij) / M_j. The factors stay finite:
            // K'_ij >= TINY and r_i >= a_i / (n + 1) bound M_j from below.
            let col_max = max_of_partials(&self.partials, c);
            sum_of_partials(&self.partial_sums, &mut self.w);
            for j in 0..c {
                let mj = col_max[j];
                self.big_g[j] = self.big_g[j] - mj.ln();
                self.col_factor[j] = T::ONE / mj;
                self.w[j] = self.w[j] / mj;
                self.v[j] = self.ck.b[j] / self.w[j];
            }
            for (fi, (scale, _)) in self.row_factor.iter_mut().zip(&row_scale) {
                *fi = *scale;
            }
        } else {
            // Column maxima c_j = max_i (S_ij + F_i) from the scores, per chunk then
            // reduced, and K_ij = exp(S_ij + F_i - c_j) with its column sums.
            let big_f = &self.big_f;
            let max_pass = |(ch, pc): (usize, &mut [T])| {
                let rows = RowsOf {
                    scores,
                    dustbin_row: &dustbin_row,
                    m,
                    n,
                    c,
                    first: ch * rpc,
                };
                column_max_rows(&rows, ((ch + 1) * rpc).min(m + 1), big_f, alpha, pc);
            };
            if self.parallel {
                self.partials
                    .par_chunks_mut(c)
                    .enumerate()
                    .for_each(max_pass);
            } else {
                self.partials.chunks_mut(c).enumerate().for_each(max_pass);
            }
            let col_max = max_of_partials(&self.partials, c);
            let cm = &col_max;
            let rebuild_pass = |(ch, (kc, pc)): (usize, (&mut [T], &mut [T]))| {
                let rows = RowsOf {
                    scores,
                    dustbin_row: &dustbin_row,
                    m,
                    n,
                    c,
                    first: ch * rpc,
                };
                rebuild_rows(&rows, kc, pc, big_f, cm, alpha);
            };
            if self.parallel {
                self.k
                    .par_chunks_mut(rpc * c)
                    .zip(self.partials.par_chunks_mut(c))
                    .enumerate()
                    .for_each(rebuild_pass);
            } else {
                self.k
                    .chunks_mut(rpc * c)
                    .zip(self.partials.chunks_mut(c))
                    .enumerate()
                    .for_each(rebuild_pass);
            }
            self.reduce_partials();
            for j in 0..c {
                self.big_g[j] = -col_max[j];
                self.v[j] = self.ck.b[j] / self.w[j];
            }
            self.row_factor.fill(T::ONE);
            self.col_factor.fill(T::ONE);
        }
        self.u.fill(T::ONE);
        rescale
    }

    /// One exp-domain iteration; reports convergence of the current iterate or the need
    /// for a log step instead of applying an unsafe update.
    fn exp_iteration(&mut self, tolerance: f64) -> Step {
        let (c, rpc) = (self.c, self.rows_per_chunk);
        for ((sv, vj), ej) in self.scaled_v.iter_mut().zip(&self.v).zip(&self.col_factor) {
            *sv = *vj * *ej;
        }
        let (ev, a) = (&self.scaled_v, &self.ck.a);
        let (lo, hi) = (T::ONE / T::ABSORB, T::ABSORB);
        let pass = |(ch, ((((kc, rfc), uc), unc), (pc, sc))): IterChunk<'_, T>| {
            // A named `#[inline(always)]` function compiled once more with AVX2 + FMA: a
            // closure handed to a dispatcher is not reliably inlined into it, and then
            // runs at the baseline's SSE2 width.
            sc[0] = exp_iteration_rows(kc, rfc, uc, unc, pc, ev, &a[ch * rpc..], c, (lo, hi));
        };
        if self.parallel {
            self.k
                .par_chunks(rpc * c)
                .zip(self.row_factor.par_chunks(rpc))
                .zip(self.u.par_chunks(rpc))
                .zip(self.u_new.par_chunks_mut(rpc))
                .zip(
                    self.partials
                        .par_chunks_mut(c)
                        .zip(self.stats.par_chunks_mut(1)),
                )
                .enumerate()
                .for_each(pass);
        } else {
            self.k
                .chunks(rpc * c)
                .zip(self.row_factor.chunks(rpc))
                .zip(self.u.chunks(rpc))
                .zip(self.u_new.chunks_mut(rpc))
                .zip(self.partials.chunks_mut(c).zip(self.stats.chunks_mut(1)))
                .enumerate()
                .for_each(pass);
        }
        let err = self.stats.iter().fold(0.0_f64, |e, s| e.max(s.err));
        if tolerance > 0.0 && err <= tolerance {
            return Step::Converged;
        }
        if self.stats.iter().any(|s| s.bad) {
            return Step::Absorb;
        }
        self.reduce_partials();
        for (wj, ej) in self.w.iter_mut().zip(&self.col_factor) {
            *wj = *wj * *ej;
        }
        if self.w.iter().zip(&self.ck.b).any(|(wj, bj)| {
            let vj = *bj / *wj;
            !(*wj > T::TINY && vj <= hi && vj >= lo)
        }) {
            return Step::Absorb;
        }
        std::mem::swap(&mut self.u, &mut self.u_new);
        for ((vj, wj), bj) in self.v.iter_mut().zip(&self.w).zip(&self.ck.b) {
            *vj = *bj / *wj;
        }
        Step::Continue
    }

    /// Scales the kernel into the plan in place and assembles the output; with a
    /// `threshold`, also the plan's mutual best matches (see
    /// [`sinkhorn_into_with_mutual_best`]).
    fn finish(
        mut self,
        iterations: usize,
        tolerance: f64,
        threshold: Option<f64>,
    ) -> (SinkhornOutput<T>, Option<MutualMatches>) {
        let (c, rpc) = (self.c, self.rows_per_chunk);
        let mut row_sums = vec![T::ZERO; self.r];
        // P = diag(u o r) K' diag(e o v).
        let ur: Vec<T> = self
            .u
            .iter()
            .zip(&self.row_factor)
            .map(|(ui, ri)| *ui * *ri)
            .collect();
        let ev: Vec<T> = self
            .v
            .iter()
            .zip(&self.col_factor)
            .map(|(vj, ej)| *vj * *ej)
            .collect();
        let (ur, ev) = (&ur, &ev);
        let (m, n) = (self.ck.m, self.ck.n);
        let mut matches = None;
        if let Some(threshold) = threshold {
            // `n >= 1`: empty problems are refused before the iterations.
            let chunks = self.partials.len() / c;
            let mut keys = vec![T::LOWEST_KEY; chunks * n];
            let mut spare = vec![T::LOWEST_KEY; chunks * n];
            let mut best = vec![(T::ZERO, usize::MAX); self.r];
            let pass = |(ch, (((kc, rc), pc), ((kk, ks), bc))): MatchedChunk<'_, T>| {
                let u = &ur[ch * rpc..];
                finish_rows_matched(kc, rc, pc, kk, ks, bc, u, ev, c, ch * rpc, m);
            };
            if self.parallel {
                self.k
                    .par_chunks_mut(rpc * c)
                    .zip(row_sums.par_chunks_mut(rpc))
                    .zip(self.partials.par_chunks_mut(c))
                    .zip(
                        keys.par_chunks_mut(n)
                            .zip(spare.par_chunks_mut(n))
                            .zip(best.par_chunks_mut(rpc)),
                    )
                    .enumerate()
                    .for_each(pass);
            } else {
                self.k
                    .chunks_mut(rpc * c)
                    .zip(row_sums.chunks_mut(rpc))
                    .zip(self.partials.chunks_mut(c))
                    .zip(
                        keys.chunks_mut(n)
                            .zip(spare.chunks_mut(n))
                            .zip(best.chunks_mut(rpc)),
                    )
                    .enumerate()
                    .for_each(pass);
            }
            matches = Some(mutual_of(&keys, &best[..m], n, threshold));
        } else {
            let pass = |(ch, ((kc, rc), pc)): FinishChunk<'_, T>| {
                finish_rows(kc, rc, pc, &ur[ch * rpc..], ev, c);
            };
            if self.parallel {
                self.k
                    .par_chunks_mut(rpc * c)
                    .zip(row_sums.par_chunks_mut(rpc))
                    .zip(self.partials.par_chunks_mut(c))
                    .enumerate()
                    .for_each(pass);
            } else {
                self.k
                    .chunks_mut(rpc * c)
                    .zip(row_sums.chunks_mut(rpc))
                    .zip(self.partials.chunks_mut(c))
                    .enumerate()
                    .for_each(pass);
            }
        }
        self.reduce_partials();
        let marginal_error = marginal_violation(&row_sums, &self.w, &self.ck.a, &self.ck.b);
        let f = self
            .big_f
            .iter()
            .zip(&self.u)
            .map(|(fi, ui)| *fi + ui.ln())
            .collect();
        let g = self
            .big_g
            .iter()
            .zip(&self.v)
            .map(|(gj, vj)| *gj + vj.ln())
            .collect();
        let out = SinkhornOutput {
            plan: self.k,
            rows: self.ck.m,
            cols: self.ck.n,
            log_row_duals: f,
            log_col_duals: g,
            iterations,
            marginal_error,
            converged: marginal_error <= tolerance,
        };
        (out, matches)
    }
}
