//! Rotation of the spectral embedding to a non-negative near-indicator `U`.
//!
//! For exact cycle-consistent input `W = U U^T` with universe columns of disjoint
//! support, the scaled eigenvectors `Y = V Theta^(1/2)` satisfy `Y = U R` for an
//! orthogonal `R`: every point's row `y_p` is the unit direction of its universe point.
//! The rotation `Q ~ R^T` is recovered in two steps:
//!
//! 1. greedy sequential rounding: frame by frame, points are assigned with the
//!    assignment solver to the universe points whose mean embedding they project onto
//!    (coefficient at least one half); points left over with `|y_p|^2 >= 1/2` open new
//!    universe points, up to `d`. This gives an indicator `Z`, and `Q = polar(Y^T Z)`
//!    (the orthogonal matrix nearest to `Y^T Z`, orthogonal Procrustes);
//! 2. a few refinements alternating `Z = round(Y Q)` (per frame, partial assignment with
//!    threshold one half) and `Q = polar(Y^T Z)`.
//!
//! The result `U = max(Y Q, 0)` starts the non-negative factorization.

use faer::{Accum, Mat, Par};

use super::dense::mul_small;
use rayon::prelude::*;

use crate::MatchingError;
use crate::assignment::{AssignmentOptions, solve};

pub(crate) fn rotate_to_indicator(
    y: &[f64],
    n: usize,
    d: usize,
    offsets: &[usize],
    linked_mass: &[f64],
    procrustes_iters: usize,
) -> Result<Vec<f64>, MatchingError> {
    let z = greedy_rounding(y, d, offsets, linked_mass)?;
    let mut q = polar_of(&y_t_z(y, d, &z))?;

    let mut u = vec![0.0; n * d];
    for it in 0..=procrustes_iters {
        mul_small(y, n, d, q.as_ref(), &mut u);
        if it == procrustes_iters {
            break;
        }
        // Z: per-frame partial-permutation rounding of U; Q = polar(Y^T Z).
        let mut z = Vec::with_capacity(n);
        for f in 0..offsets.len() - 1 {
            let block = &u[offsets[f] * d..offsets[f + 1] * d];
            z.extend(round_block(block, d, 0.5)?);
        }
        q = polar_of(&y_t_z(y, d, &z))?;
    }
    for v in &mut u {
        *v = v.max(0.0);
    }
    Ok(u)
}

/// `Y^T Z` for the indicator `Z` given as labels.
fn y_t_z(y: &[f64], d: usize, z: &[Option<usize>]) -> Mat<f64> {
    let mut m = Mat::<f64>::zeros(d, d);
    for (p, t) in z.iter().enumerate() {
        if let Some(t) = *t {
            for a in 0..d {
                m[(a, t)] += y[p * d + a];
            }
        }
    }
    m
}

/// The orthogonal polar factor `A B^T` of `M = A S B^T`.
fn polar_of(m: &Mat<f64>) -> Result<Mat<f64>, MatchingError> {
    let svd = m.svd().map_err(|_| MatchingError::Diverged {
        what: "Procrustes rotation SVD",
        iteration: 0,
    })?;
    let mut q = Mat::<f64>::zeros(m.nrows(), m.ncols());
    faer::linalg::matmul::matmul(
        &mut q,
        Accum::Replace,
        svd.U(),
        svd.V().transpose(),
        1.0,
        Par::Seq,
    );
    Ok(q)
}

/// Partial-permutation rounding of one frame's rows (`m x d` scores) with threshold;
/// rows with no score at the threshold cannot be assigned and skip the solve.
pub(crate) fn round_block(
    block: &[f64],
    d: usize,
    threshold: f64,
) -> Result<Vec<Option<usize>>, MatchingError> {
    let m = block.len() / d.max(1);
    let candidates: Vec<usize> = block
        .chunks_exact(d)
        .enumerate()
        .filter(|(_, row)| row.iter().any(|&v| v >= threshold))
        .map(|(p, _)| p)
        .collect();
    let mut scores = Vec::with_capacity(candidates.len() * d);
    for &p in &candidates {
        scores.extend_from_slice(&block[p * d..(p + 1) * d]);
    }
    let a = solve(
        &scores,
        candidates.len(),
        d,
        AssignmentOptions::maximize().with_threshold(threshold),
    )?;
    let mut labels = vec![None; m];
    for (c, col) in a.row_to_col.iter().enumerate() {
        labels[candidates[c]] = *col;
    }
    Ok(labels)
}

/// Greedy sequential rounding of the embedding: frame by frame, each point is assigned
/// (partial assignment, threshold one half) to the universe point whose mean embedding
/// it projects onto with coefficient `<y_p, c> / |c|^2`; points left over with
/// `|y_p|^2 >= 1/2` open new universe points, up to `d`, the most strongly linked
/// first (`linked_mass`: the off-diagonal row sums of `W`). A point without any match
/// is an eigenvector of `W` by itself and must not take a universe id.
fn greedy_rounding(
    y: &[f64],
    d: usize,
    offsets: &[usize],
    linked_mass: &[f64],
) -> Result<Vec<Option<usize>>, MatchingError> {
    let n = offsets[offsets.len() - 1];
    let mut labels = vec![None; n];
    let mut sums: Vec<Vec<f64>> = Vec::new();
    let mut counts: Vec<usize> = Vec::new();
    for f in 0..offsets.len() - 1 {
        let (lo, hi) = (offsets[f], offsets[f + 1]);
        let c = sums.len();
        if c > 0 {
            let means: Vec<Vec<f64>> = sums
                .iter()
                .zip(&counts)
                .map(|(s, &k)| s.iter().map(|v| v / k as f64).collect())
                .collect();
            let norms: Vec<f64> = means
                .iter()
                .map(|m| m.iter().map(|v| v * v).sum::<f64>().max(1e-12))
                .collect();
            let mut scores = vec![0.0; (hi - lo) * c];
            scores
                .par_chunks_mut(c)
                .enumerate()
                .with_min_len(64)
                .for_each(|(p, row)| {
                    let yp = &y[(lo + p) * d..(lo + p + 1) * d];
                    for t in 0..c {
                        let dot: f64 = yp.iter().zip(&means[t]).map(|(a, b)| a * b).sum();
                        row[t] = dot / norms[t];
                    }
                });
            let a = solve(
                &scores,
                hi - lo,
                c,
                AssignmentOptions::maximize().with_threshold(0.5),
            )?;
            for (p, t) in a.row_to_col.iter().enumerate() {
                labels[lo + p] = *t;
            }
        }
        let mut fresh: Vec<(f64, usize)> = (lo..hi)
            .filter(|&g| labels[g].is_none())
            .filter(|&g| y[g * d..(g + 1) * d].iter().map(|v| v * v).sum::<f64>() >= 0.5)
            .filter(|&g| linked_mass[g] > 0.0)
            .map(|g| (linked_mass[g], g))
            .collect();
        fresh.sort_by(|a, b| b.0.total_cmp(&a.0));
        for (_, g) in fresh {
            if sums.len() == d {
                break;
            }
            labels[g] = Some(sums.len());
            sums.push(vec![0.0; d]);
            counts.push(0);
        }
        for g in lo..hi {
            if let Some(t) = labels[g] {
                for (s, v) in sums[t].iter_mut().zip(&y[g * d..(g + 1) * d]) {
                    *s += v;
                }
                counts[t] += 1;
            }
        }
    }
    Ok(labels)
}
