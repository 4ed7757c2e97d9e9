//! Rounding of the factor `U` to partial permutations, pruning, and the output scores.
//!
//! Each block `U_i` (`m_i x d`) becomes the partial permutation maximizing
//! `sum U_i[p, u]` over assigned pairs with every kept entry at least the threshold
//! ([`crate::assignment`] with a partial threshold). Rows whose largest entry is under
//! the threshold cannot be assigned and are left out of the solve.
//!
//! Pruning then drops (repeatedly, until stable) every assignment whose *support*, the
//! mean input matching mass `W[p, q]` towards the other members `q` of its universe
//! point, is below `min_support`, and every universe point observed in fewer than
//! `min_frames` frames.

use rayon::prelude::*;

use super::sparse::SparseBlock;
use super::{MultiMatchOptions, PairMatches, PairwiseMatching};
use crate::MatchingError;

/// Per frame, per point, the universe id (before renumbering).
pub(crate) type Labels = Vec<Vec<Option<usize>>>;

pub(crate) fn project(
    u: &[f64],
    d: usize,
    offsets: &[usize],
    threshold: f64,
) -> Result<Labels, MatchingError> {
    let k = offsets.len() - 1;
    (0..k)
        .into_par_iter()
        .map(|f| assign_rows(&u[offsets[f] * d..offsets[f + 1] * d], d, threshold))
        .collect()
}

pub(crate) fn prune(
    w: &SparseBlock,
    offsets: &[usize],
    mut labels: Labels,
    d: usize,
    options: &MultiMatchOptions,
) -> Labels {
    for _ in 0..8 {
        // Members (frame, global row) of each universe point.
        let mut members: Vec<Vec<(usize, usize)>> = vec![Vec::new(); d];
        for (f, frame) in labels.iter().enumerate() {
            for (p, u) in frame.iter().enumerate() {
                if let Some(u) = *u {
                    members[u].push((f, offsets[f] + p));
                }
            }
        }
        let mut changed = false;
        for list in &members {
            if list.len() < options.min_frames.max(1) {
                for &(f, g) in list {
                    labels[f][g - offsets[f]] = None;
                    changed = true;
                }
                continue;
            }
            if list.len() < 2 {
                continue;
            }
            for &(f, g) in list {
                let mass: f64 = list
                    .iter()
                    .filter(|&&(f2, _)| f2 != f)
                    .map(|&(_, g2)| w.get(g, g2))
                    .sum();
                if mass / ((list.len() - 1) as f64) < options.min_support {
                    labels[f][g - offsets[f]] = None;
                    changed = true;
                }
            }
        }
        if !changed {
            break;
        }
    }
    labels
}

/// Renumbers universe ids by decreasing frame count (ties by old id) and drops unused
/// ids; returns the new labels and the per-id frame counts.
pub(crate) fn renumber(labels: Labels, d: usize) -> (Labels, Vec<usize>) {
    let mut count = vec![0usize; d];
    for frame in &labels {
        for u in frame.iter().flatten() {
            count[*u] += 1;
        }
    }
    let mut order: Vec<usize> = (0..d).filter(|&u| count[u] > 0).collect();
    order.sort_by_key(|&u| (std::cmp::Reverse(count[u]), u));
    let mut new_id = vec![None; d];
    for (n, &u) in order.iter().enumerate() {
        new_id[u] = Some(n);
    }
    let labels = labels
        .into_iter()
        .map(|frame| {
            frame
                .into_iter()
                .map(|u| u.and_then(|u| new_id[u]))
                .collect()
        })
        .collect();
    (labels, order.iter().map(|&u| count[u]).collect())
}

/// `(cycle_error, residual)`: the input mass the consistent matches leave out, and
/// `|W - U U^T|_F / |W|_F` over the off-diagonal blocks.
pub(crate) fn scores(pairs: &[PairwiseMatching], pairwise: &[PairMatches], k: usize) -> (f64, f64) {
    let mut total = 0.0;
    let mut total_sq = 0.0;
    let mut agree = 0.0;
    let mut selected = 0.0;
    for p in pairs {
        total += p.block.values.iter().sum::<f64>();
        total_sq += p.block.values.iter().map(|v| v * v).sum::<f64>();
        // Pairs are listed for i < j in row-major order of (i, j).
        let idx = p.i * k - p.i * (p.i + 1) / 2 + (p.j - p.i - 1);
        if let Some(m) = pairwise.get(idx) {
            agree += m
                .matches
                .iter()
                .map(|&(a, b)| p.block.get(a, b))
                .sum::<f64>();
        }
    }
    for m in pairwise {
        selected += m.matches.len() as f64;
    }
    let cycle_error = if total > 0.0 {
        (1.0 - agree / total).max(0.0)
    } else {
        0.0
    };
    // |W - P|^2 = |W|^2 - 2 <W, P> + |P|^2 with P binary.
    let residual2 = (total_sq - 2.0 * agree + selected).max(0.0);
    let residual = if total_sq > 0.0 {
        (residual2 / total_sq).sqrt()
    } else {
        0.0
    };
    (cycle_error, residual)
}

/// Projected power iterations on the labels: each point's score for universe point `u`
/// is the input mass towards the members of `u` in the *other* frames,
/// `S_i = sum_{j != i} M_ij U_j`, and frame `i` is re-assigned as the partial
/// permutation maximizing `S_i` with every kept score at least `threshold`. Frames are
/// updated one after the other with the latest labels (Gauss-Seidel), which does not
/// oscillate the way simultaneous updates can. Stops when a sweep changes nothing.
pub(crate) fn refine(
    w: &SparseBlock,
    offsets: &[usize],
    mut labels: Labels,
    d: usize,
    iters: usize,
    threshold: f64,
) -> Result<(Labels, usize), MatchingError> {
    let k = offsets.len() - 1;
    let mut flat: Vec<Option<usize>> = labels.iter().flatten().copied().collect();
    for it in 0..iters {
        let mut changed = false;
        for f in 0..k {
            let (lo, hi) = (offsets[f], offsets[f + 1]);
            let mut scores = vec![0.0; (hi - lo) * d];
            scores
                .par_chunks_mut(d)
                .enumerate()
                .with_min_len(64)
                .for_each(|(p, row)| {
                    for (q, v) in w.row(lo + p) {
                        if !(lo..hi).contains(&q)
                            && let Some(u) = flat[q]
                        {
                            row[u] += v;
                        }
                    }
                });
            // Normalize by the members of each universe point outside this frame: the
            // score becomes the mean mass towards them, so one stray link to a large
            // universe point does not outvote agreement with all its members.
            let mut others = vec![0usize; d];
            for (g, u) in flat.iter().enumerate() {
                if let Some(u) = *u
                    && !(lo..hi).contains(&g)
                {
                    others[u] += 1;
                }
            }
            for row in scores.chunks_exact_mut(d) {
                for (v, &c) in row.iter_mut().zip(&others) {
                    *v /= c.max(1) as f64;
                }
            }
            let next = assign_rows(&scores, d, threshold)?;
            if next != labels[f] {
                changed = true;
                flat[lo..hi].copy_from_slice(&next);
                labels[f] = next;
            }
        }
        if !changed {
            return Ok((labels, it));
        }
    }
    Ok((labels, iters))
}

/// Merges universe points whose members are linked by a mean input mass of at least
/// `min_support` per cross pair: the rounding can split one universe point over two
/// ids, and no single-point move repairs that. Where both have a member in the same
/// frame, the member with more mass towards the merged point stays and the other is
/// released (a later refinement sweep may place it). Greedy, strongest pair first.
pub(crate) fn merge_splits(
    w: &SparseBlock,
    offsets: &[usize],
    mut labels: Labels,
    d: usize,
    min_support: f64,
) -> Labels {
    let k = offsets.len() - 1;
    let n = offsets[k];
    // Each merge removes one id, so at most d rounds.
    for _ in 0..d {
        let mut flat = vec![None; n];
        for (f, frame) in labels.iter().enumerate() {
            flat[offsets[f]..offsets[f + 1]].copy_from_slice(frame);
        }
        let mut members: Vec<Vec<usize>> = vec![Vec::new(); d];
        for (g, u) in flat.iter().enumerate() {
            if let Some(u) = *u {
                members[u].push(g);
            }
        }
        let mut best: Option<(f64, usize, usize)> = None;
        for a in 0..d {
            let mut cross = std::collections::HashMap::<usize, f64>::new();
            for &g in &members[a] {
                for (q, v) in w.row(g) {
                    if let Some(b) = flat[q]
                        && b > a
                    {
                        *cross.entry(b).or_default() += v;
                    }
                }
            }
            for (b, mass) in cross {
                let mean = mass / (members[a].len() * members[b].len()) as f64;
                if mean >= min_support && best.is_none_or(|x| mean > x.0) {
                    best = Some((mean, a, b));
                }
            }
        }
        let Some((_, a, b)) = best else {
            return labels;
        };
        let merged: Vec<usize> = members[a].iter().chain(&members[b]).copied().collect();
        let frame_of = |g: usize| offsets.partition_point(|&o| o <= g) - 1;
        let mass_to_merged = |g: usize| -> f64 {
            w.row(g)
                .filter(|&(q, _)| q != g && merged.contains(&q))
                .map(|(_, v)| v)
                .sum()
        };
        for f in 0..k {
            let in_a = members[a].iter().find(|&&g| frame_of(g) == f);
            let in_b = members[b].iter().find(|&&g| frame_of(g) == f);
            match (in_a, in_b) {
                (Some(&ga), Some(&gb)) => {
                    let keep = if mass_to_merged(ga) >= mass_to_merged(gb) {
                        ga
                    } else {
                        gb
                    };
                    labels[f][ga - offsets[f]] = None;
                    labels[f][gb - offsets[f]] = None;
                    labels[f][keep - offsets[f]] = Some(a);
                }
                (None, Some(&gb)) => labels[f][gb - offsets[f]] = Some(a),
                _ => {}
            }
        }
    }
    labels
}

/// Partial assignment of the rows of a row-major `m x d` score block to universe ids.
fn assign_rows(
    block: &[f64],
    d: usize,
    threshold: f64,
) -> Result<Vec<Option<usize>>, MatchingError> {
    super::rotation::round_block(block, d, threshold)
}
