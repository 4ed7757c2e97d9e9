//! Cycle-consistent multi-matching: synchronisation of partial pairwise matchings of `k`
//! frames into universe assignments, after Bernard, Thunberg, Goncalves & Theobalt
//! (2019), "Synchronisation of partial multi-matchings via non-negative factorisations".
//!
//! Frame `i` has `m_i` points; for pairs `i < j` a soft matching `M_ij` (`m_i x m_j`,
//! non-negative, e.g. a Sinkhorn plan) is given, `M_ji = M_ij^T`. The symmetric block
//! matrix `W` (`N = sum m_i` rows) holds the `M_ij` off the diagonal and identities on it.
//! A cycle-consistent multi-matching is a set of partial permutations `U_i` (`m_i x d`,
//! at most one 1 per row and column) into a universe of `d` points, and the
//! consistent pairwise matchings are `U_i U_j^T`: composing them around any cycle of
//! frames agrees, because each point carries one universe id.
//!
//! The pipeline (each step in its own file):
//!
//! 1. `sparse.rs`: sparsify every `M_ij` (top-k per row above a threshold) into CSR and
//!    assemble `W`;
//! 2. `eigen.rs`: the top-`d` eigenpairs `W V = V Theta` by block subspace iteration with
//!    Rayleigh-Ritz (dense for small `N`);
//! 3. `rotation.rs`: rotate `Y = V Theta^(1/2)` to a non-negative near-indicator `U`;
//! 4. `nmf.rs`: multiplicative updates on `min |W - U U^T|_F^2, U >= 0, U 1 <= 1`;
//! 5. `project.rs`: round each block `U_i` to a partial permutation with the assignment
//!    solver; refine the labels by projected power iterations (each frame re-assigned to
//!    the universe points its matches agree on, again with the assignment solver); merge
//!    universe points the rounding split; prune weakly supported assignments and
//!    universe points seen in too few frames; score the result.
//!
//! Universe ids in the output are renumbered `0..universe_size` by decreasing number of
//! frames observing them, so the points seen in all frames (the anchor points of the
//! registration pipeline) come first.

mod dense;
mod eigen;
mod nmf;
mod project;
mod rotation;
mod sparse;

pub use sparse::{SparseBlock, Sparsify};

use crate::MatchingError;

/// A soft pairwise matching between frames `i < j`, sparse.
#[derive(Debug, Clone, PartialEq)]
pub struct PairwiseMatching {
    /// Index of the first frame.
    pub i: usize,
    /// Index of the second frame (`j > i`).
    pub j: usize,
    /// `m_i x m_j` non-negative matching scores.
    pub block: SparseBlock,
}

/// A dense soft pairwise matching between frames `i < j` (row-major `m_i x m_j`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DensePairwise<'a> {
    /// Index of the first frame.
    pub i: usize,
    /// Index of the second frame (`j > i`).
    pub j: usize,
    /// Row-major `m_i x m_j` non-negative matching scores.
    pub values: &'a [f64],
}

/// Options of [`multi_match`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MultiMatchOptions {
    /// Universe size `d` (the rank of the factorization).
    pub universe: usize,
    /// Extra subspace vectors beyond `d` for the eigensolver.
    pub oversample: usize,
    /// Maximum subspace iterations.
    pub eigen_iters: usize,
    /// Relative change of the Ritz values that counts as converged.
    pub eigen_tol: f64,
    /// Procrustes refinements of the rotation.
    pub procrustes_iters: usize,
    /// Maximum multiplicative updates.
    pub nmf_iters: usize,
    /// Largest entry change of `U` that stops the updates.
    pub nmf_tol: f64,
    /// Entries of `U_i` below this are never assigned (partial-assignment threshold).
    pub assign_threshold: f64,
    /// Maximum label refinement sweeps (projected power iterations).
    pub refine_iters: usize,
    /// Input mass towards a universe point's members in other frames needed to assign a
    /// point to it during refinement.
    pub vote_threshold: f64,
    /// Universe points observed in fewer frames are dropped.
    pub min_frames: usize,
    /// An assignment whose mean input mass towards the other members of its universe
    /// point is below this is dropped.
    pub min_support: f64,
    /// Seed of the eigensolver's starting basis.
    pub seed: u64,
}

impl MultiMatchOptions {
    /// Defaults for universe size `d`.
    pub fn new(universe: usize) -> Self {
        Self {
            universe,
            oversample: 8,
            eigen_iters: 8,
            eigen_tol: 5e-2,
            procrustes_iters: 1,
            nmf_iters: 6,
            nmf_tol: 1e-3,
            assign_threshold: 0.3,
            refine_iters: 10,
            vote_threshold: 0.1,
            min_frames: 2,
            min_support: 0.1,
            seed: 0,
        }
    }
}

/// The cycle-consistent matches between frames `i < j`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PairMatches {
    /// First frame.
    pub i: usize,
    /// Second frame.
    pub j: usize,
    /// `(point in i, point in j)` pairs sharing a universe id, ordered by the point in `i`.
    pub matches: Vec<(usize, usize)>,
}

/// Diagnostics of a multi-matching run.
#[derive(Debug, Clone, PartialEq)]
pub struct MultiMatchStats {
    /// The top `d` eigenvalues of `W`, non-increasing.
    pub eigenvalues: Vec<f64>,
    /// Subspace iterations run (0 when solved densely).
    pub eigen_iterations: usize,
    /// Multiplicative updates run.
    pub nmf_iterations: usize,
    /// Label refinement sweeps run.
    pub refine_iterations: usize,
    /// Stored entries of `W`.
    pub nnz: usize,
}

/// The result of [`multi_match`].
#[derive(Debug, Clone, PartialEq)]
pub struct MultiMatching {
    /// Per frame, per point: its universe id, or `None`.
    pub assignments: Vec<Vec<Option<usize>>>,
    /// Number of universe points kept (ids `0..universe_size`).
    pub universe_size: usize,
    /// Per universe id, the number of frames observing it (non-increasing).
    pub frames_observed: Vec<usize>,
    /// The consistent pairwise matchings `U_i U_j^T` for every `i < j`.
    pub pairwise: Vec<PairMatches>,
    /// Fraction of the (sparsified) input mass `sum_{i<j} sum M_ij` that the consistent
    /// matchings do not select: `1 - sum_{i<j} <M_ij, U_i U_j^T> / sum_{i<j} sum M_ij`.
    pub cycle_error: f64,
    /// Relative residual of the off-diagonal blocks, `|W - U U^T|_F / |W|_F`.
    pub residual: f64,
    /// Diagnostics.
    pub stats: MultiMatchStats,
}

impl MultiMatching {
    /// Universe ids observed in at least `min_frames` frames (all frames: the anchors).
    pub fn anchors(&self, min_frames: usize) -> Vec<usize> {
        (0..self.universe_size)
            .filter(|&u| self.frames_observed[u] >= min_frames)
            .collect()
    }

    /// Per frame, the point carrying universe id `u` (or `None`).
    pub fn members(&self, u: usize) -> Vec<Option<usize>> {
        self.assignments
            .iter()
            .map(|a| a.iter().position(|&x| x == Some(u)))
            .collect()
    }

    /// The consistent matches `(point in i, point in j)` between any two frames.
    pub fn matches(&self, i: usize, j: usize) -> Vec<(usize, usize)> {
        pair_matches(&self.assignments, i, j, self.universe_size)
    }
}

/// Matches between frames `i` and `j` through the universe ids.
fn pair_matches(
    assignments: &[Vec<Option<usize>>],
    i: usize,
    j: usize,
    universe: usize,
) -> Vec<(usize, usize)> {
    let (Some(ai), Some(aj)) = (assignments.get(i), assignments.get(j)) else {
        return Vec::new();
    };
    let mut in_j = vec![None; universe];
    for (q, u) in aj.iter().enumerate() {
        if let Some(u) = *u {
            in_j[u] = Some(q);
        }
    }
    ai.iter()
        .enumerate()
        .filter_map(|(p, u)| u.and_then(|u| in_j[u]).map(|q| (p, q)))
        .collect()
}

/// Sparsifies dense pairwise matchings and runs [`multi_match`].
///
/// # Errors
/// As [`SparseBlock::from_dense`] and [`multi_match`].
pub fn multi_match_dense(
    frame_sizes: &[usize],
    pairs: &[DensePairwise<'_>],
    sparsify: Sparsify,
    options: &MultiMatchOptions,
) -> Result<MultiMatching, MatchingError> {
    let sparse = pairs
        .iter()
        .map(|p| {
            let rows = frame_sizes.get(p.i).copied().unwrap_or(0);
            let cols = frame_sizes.get(p.j).copied().unwrap_or(0);
            check_pair(frame_sizes, p.i, p.j)?;
            Ok(PairwiseMatching {
                i: p.i,
                j: p.j,
                block: SparseBlock::from_dense(p.values, rows, cols, sparsify)?,
            })
        })
        .collect::<Result<Vec<_>, MatchingError>>()?;
    multi_match(frame_sizes, &sparse, options)
}

fn check_pair(frame_sizes: &[usize], i: usize, j: usize) -> Result<(), MatchingError> {
    let k = frame_sizes.len();
    for f in [i, j] {
        if f >= k {
            return Err(MatchingError::IndexOutOfRange {
                what: "pairwise matching frame",
                index: f,
                len: k,
            });
        }
    }
    if i >= j {
        return Err(MatchingError::ShapeMismatch {
            what: "pairwise matching frame order",
            expected: "i < j".into(),
            got: format!("({i}, {j})"),
        });
    }
    Ok(())
}

fn validate(
    frame_sizes: &[usize],
    pairs: &[PairwiseMatching],
    o: &MultiMatchOptions,
) -> Result<(), MatchingError> {
    if frame_sizes.is_empty() {
        return Err(MatchingError::Empty {
            what: "multi-matching frames",
        });
    }
    if let Some(frame) = frame_sizes.iter().position(|&m| m == 0) {
        return Err(MatchingError::EmptyFrame { frame });
    }
    let largest = frame_sizes.iter().copied().max().unwrap_or(0);
    if o.universe == 0 || o.universe > largest {
        return Err(MatchingError::InvalidUniverse {
            universe: o.universe,
            largest_frame: largest,
        });
    }
    for (what, v, ok) in [
        ("eigen_tol", o.eigen_tol, o.eigen_tol > 0.0),
        ("nmf_tol", o.nmf_tol, o.nmf_tol >= 0.0),
        ("assign_threshold", o.assign_threshold, true),
        ("min_support", o.min_support, true),
        ("vote_threshold", o.vote_threshold, true),
    ] {
        if !v.is_finite() || !ok {
            return Err(MatchingError::InvalidParameter { what, value: v });
        }
    }
    let k = frame_sizes.len();
    let mut seen = vec![false; k * k];
    for p in pairs {
        check_pair(frame_sizes, p.i, p.j)?;
        if std::mem::replace(&mut seen[p.i * k + p.j], true) {
            return Err(MatchingError::ShapeMismatch {
                what: "pairwise matchings",
                expected: "each frame pair at most once".into(),
                got: format!("({}, {}) twice", p.i, p.j),
            });
        }
        let b = &p.block;
        let (mi, mj) = (frame_sizes[p.i], frame_sizes[p.j]);
        if b.rows != mi
            || b.cols != mj
            || b.row_ptr.len() != mi + 1
            || b.row_ptr.last() != Some(&b.values.len())
            || b.col_idx.len() != b.values.len()
            || b.row_ptr.first() != Some(&0)
            || b.row_ptr.windows(2).any(|w| w[0] > w[1])
            || (0..mi).any(|r| {
                b.col_idx[b.row_ptr[r]..b.row_ptr[r + 1]]
                    .windows(2)
                    .any(|c| c[0] >= c[1])
            })
        {
            return Err(MatchingError::ShapeMismatch {
                what: "pairwise matching block",
                expected: format!("{mi} x {mj} CSR, sorted unique columns per row"),
                got: format!("{} x {} with {} entries", b.rows, b.cols, b.values.len()),
            });
        }
        if let Some(&c) = b.col_idx.iter().find(|&&c| c as usize >= mj) {
            return Err(MatchingError::IndexOutOfRange {
                what: "pairwise matching column",
                index: c as usize,
                len: mj,
            });
        }
        if let Some(index) = b.values.iter().position(|v| !v.is_finite()) {
            return Err(MatchingError::NonFinite {
                what: "pairwise matching value",
                index,
            });
        }
        if let Some(&value) = b.values.iter().find(|&&v| v < 0.0) {
            return Err(MatchingError::InvalidParameter {
                what: "pairwise matching value (must be >= 0)",
                value,
            });
        }
    }
    Ok(())
}

/// Assembles the `N x N` block matrix `W`: identity diagonal blocks, `M_ij` at block
/// `(i, j)` and `M_ij^T` at `(j, i)`.
fn assemble(frame_sizes: &[usize], pairs: &[PairwiseMatching]) -> (SparseBlock, Vec<usize>) {
    let mut offsets = Vec::with_capacity(frame_sizes.len() + 1);
    offsets.push(0);
    for &m in frame_sizes {
        offsets.push(offsets.last().copied().unwrap_or(0) + m);
    }
    let n = offsets[frame_sizes.len()];
    let transposed: Vec<SparseBlock> = pairs.iter().map(|p| p.block.transpose()).collect();
    // Per frame, the blocks contributing to its rows: (block, column offset).
    let k = frame_sizes.len();
    let mut by_frame: Vec<Vec<(&SparseBlock, usize)>> = vec![Vec::new(); k];
    for (p, t) in pairs.iter().zip(&transposed) {
        by_frame[p.i].push((&p.block, offsets[p.j]));
        by_frame[p.j].push((t, offsets[p.i]));
    }
    for list in &mut by_frame {
        list.sort_by_key(|e| e.1);
    }
    let mut row_ptr = Vec::with_capacity(n + 1);
    row_ptr.push(0);
    let mut col_idx = Vec::new();
    let mut values = Vec::new();
    for f in 0..k {
        for r in 0..frame_sizes[f] {
            let global = offsets[f] + r;
            let mut diagonal_done = false;
            for &(b, off) in &by_frame[f] {
                if !diagonal_done && off > offsets[f] {
                    col_idx.push(global as u32);
                    values.push(1.0);
                    diagonal_done = true;
                }
                for (c, v) in b.row(r) {
                    col_idx.push((off + c) as u32);
                    values.push(v);
                }
            }
            if !diagonal_done {
                col_idx.push(global as u32);
                values.push(1.0);
            }
            row_ptr.push(col_idx.len());
        }
    }
    (
        SparseBlock {
            rows: n,
            cols: n,
            row_ptr,
            col_idx,
            values,
        },
        offsets,
    )
}

/// Synchronises the pairwise matchings of `frame_sizes.len()` frames into a
/// cycle-consistent multi-matching with a universe of at most `options.universe` points.
///
/// Frame pairs absent from `pairs` count as having no matches.
///
/// # Errors
/// [`MatchingError::Empty`] without frames, [`MatchingError::EmptyFrame`] for a frame
/// without points, [`MatchingError::InvalidUniverse`] for `d = 0` or `d` larger than every
/// frame, [`MatchingError::ShapeMismatch`] / [`MatchingError::IndexOutOfRange`] for blocks
/// that do not fit the frames or repeat a pair, [`MatchingError::NonFinite`] and
/// [`MatchingError::InvalidParameter`] for non-finite or negative scores or bad options.
///
/// # Example
/// ```
/// use anchorreg_matching::multimatch::{multi_match, MultiMatchOptions, PairwiseMatching, SparseBlock};
/// // Three frames of two points; frame 1 lists them swapped.
/// let swap = SparseBlock::from_triplets(2, 2, &[(0, 1, 1.0), (1, 0, 1.0)]).unwrap();
/// let same = SparseBlock::from_triplets(2, 2, &[(0, 0, 1.0), (1, 1, 1.0)]).unwrap();
/// let pairs = [
///     PairwiseMatching { i: 0, j: 1, block: swap.clone() },
///     PairwiseMatching { i: 0, j: 2, block: same },
///     PairwiseMatching { i: 1, j: 2, block: swap },
/// ];
/// let mm = multi_match(&[2, 2, 2], &pairs, &MultiMatchOptions::new(2)).unwrap();
/// assert_eq!(mm.matches(0, 1), vec![(0, 1), (1, 0)]);
/// assert_eq!(mm.anchors(3).len(), 2);
/// approx::assert_relative_eq!(mm.cycle_error, 0.0, epsilon = 1e-12);
/// ```
pub fn multi_match(
    frame_sizes: &[usize],
    pairs: &[PairwiseMatching],
    options: &MultiMatchOptions,
) -> Result<MultiMatching, MatchingError> {
    validate(frame_sizes, pairs, options)?;
    let d = options.universe;
    let (w, offsets) = assemble(frame_sizes, pairs);
    let eig = eigen::top_eigenpairs(
        &w,
        d,
        options.oversample,
        options.eigen_iters,
        options.eigen_tol,
        options.seed,
    )?;
    let d_eff = eig.values.len();
    let mut y = eig.vectors.clone();
    for row in y.chunks_exact_mut(d_eff) {
        for (v, &theta) in row.iter_mut().zip(&eig.values) {
            *v *= theta.max(0.0).sqrt();
        }
    }
    // Off-diagonal mass per point (W has a unit diagonal).
    let linked_mass: Vec<f64> = (0..w.rows)
        .map(|r| w.row(r).filter(|&(c, _)| c != r).map(|(_, v)| v).sum())
        .collect();
    let mut u = rotation::rotate_to_indicator(
        &y,
        w.rows,
        d_eff,
        &offsets,
        &linked_mass,
        options.procrustes_iters,
    )?;
    let nmf_iterations = nmf::factorize(&w, &mut u, d_eff, options.nmf_iters, options.nmf_tol);
    if let Some(index) = u.iter().position(|v| !v.is_finite()) {
        return Err(MatchingError::NonFinite {
            what: "multi-matching factor U",
            index,
        });
    }
    let labels = project::project(&u, d_eff, &offsets, options.assign_threshold)?;
    let (labels, refine_iterations) = project::refine(
        &w,
        &offsets,
        labels,
        d_eff,
        options.refine_iters,
        options.vote_threshold,
    )?;
    let labels = project::merge_splits(&w, &offsets, labels, d_eff, options.min_support);
    let labels = project::prune(&w, &offsets, labels, d_eff, options);
    let (assignments, frames_observed) = project::renumber(labels, d_eff);
    let universe_size = frames_observed.len();
    let k = frame_sizes.len();
    let mut pairwise = Vec::with_capacity(k * (k.saturating_sub(1)) / 2);
    for i in 0..k {
        for j in i + 1..k {
            pairwise.push(PairMatches {
                i,
                j,
                matches: pair_matches(&assignments, i, j, universe_size),
            });
        }
    }
    let (cycle_error, residual) = project::scores(pairs, &pairwise, k);
    Ok(MultiMatching {
        assignments,
        universe_size,
        frames_observed,
        pairwise,
        cycle_error,
        residual,
        stats: MultiMatchStats {
            eigenvalues: eig.values,
            eigen_iterations: eig.iterations,
            nmf_iterations,
            refine_iterations,
            nnz: w.nnz(),
        },
    })
}

#[cfg(test)]
mod tests;
