//! Vector-Jacobian product of the coherence cost.
//!
//! With `e = exp(-d^2 / sigma^2)` and upstream gradient `G = dL/d eta`:
//!
//! ```text
//! dL/dd_rs     = G_rs * 2 d_rs e_rs / sigma^2
//! dL/dsigma    = -sum_rs G_rs * 2 d_rs^2 e_rs / sigma^3
//! dL/da_r[k]   =  sum_s dL/dd_rs * sign(a_r[k] - b_s[k])      (a_r[k] = |x_r - x_k|)
//! dL/db_s[k]   = -sum_r dL/dd_rs * sign(a_r[k] - b_s[k])      (b_s[k] = |x_s - x_l|)
//! dL/dx_r      =  sum_k dL/da_r[k] * (x_r - x_k) / |x_r - x_k|,  dL/dx_k = -(same term)
//! ```
//!
//! `|.|` and the norm are not differentiable at zero; there the subgradient 0 is used.
//! Gradients of points shared by several blocks (overlapping windows) are summed.

use rayon::prelude::*;

use super::{AnchorDistances, CoherenceBlock, CoherenceCost, CoherenceInput, norm, sub, validate};
use crate::MatchingError;

/// Gradients of a scalar loss with respect to every input of [`super::coherence_cost`].
#[derive(Debug, Clone, PartialEq)]
pub struct CoherenceGradients {
    /// `dL/dsigma`.
    pub sigma: f64,
    /// `dL/dpoints_i`, one entry per point of frame `i` (zero for points in no block).
    pub points_i: Vec<[f64; 3]>,
    /// `dL/dpoints_j`.
    pub points_j: Vec<[f64; 3]>,
    /// `dL/danchors_i`.
    pub anchors_i: Vec<[f64; 3]>,
    /// `dL/danchors_j`.
    pub anchors_j: Vec<[f64; 3]>,
}

/// Back-propagates `grad_eta` (per block, row-major `R x S`, `dL/d eta`) through the
/// coherence cost evaluated as `cost` on the same `input`, `sigma` and `blocks`.
///
/// # Errors
/// As [`super::coherence_cost`], plus [`MatchingError::ShapeMismatch`] when `cost` or
/// `grad_eta` do not have the blocks' shapes and [`MatchingError::NonFinite`] for a
/// non-finite upstream gradient.
pub fn coherence_vjp(
    input: &CoherenceInput<'_>,
    sigma: f64,
    blocks: &[CoherenceBlock],
    cost: &CoherenceCost,
    grad_eta: &[Vec<f64>],
) -> Result<CoherenceGradients, MatchingError> {
    validate(input, sigma, blocks)?;
    let lists: [(&'static str, &[Vec<f64>]); 2] = [
        ("coherence cost d", &cost.d),
        ("coherence grad_eta", grad_eta),
    ];
    for (what, list) in lists {
        if list.len() != blocks.len() {
            return Err(MatchingError::ShapeMismatch {
                what,
                expected: format!("{} blocks", blocks.len()),
                got: format!("{}", list.len()),
            });
        }
        for (b, m) in blocks.iter().zip(list.iter()) {
            if m.len() != b.rows.len() * b.cols.len() {
                return Err(MatchingError::ShapeMismatch {
                    what,
                    expected: format!("{} x {}", b.rows.len(), b.cols.len()),
                    got: format!("{}", m.len()),
                });
            }
        }
    }
    if let Some(index) = grad_eta.iter().flatten().position(|v| !v.is_finite()) {
        return Err(MatchingError::NonFinite {
            what: "coherence grad_eta",
            index,
        });
    }
    let n_a = input.anchors_i.len();
    let dist_i = AnchorDistances::new(input.points_i, input.anchors_i);
    let dist_j = AnchorDistances::new(input.points_j, input.anchors_j);
    let s2 = sigma * sigma;

    // Per block: dL/dd, dL/dsigma, and the gradients of the anchor-distance vectors.
    let per_block: Vec<(f64, Vec<f64>, Vec<f64>)> = blocks
        .par_iter()
        .zip(cost.d.par_iter())
        .zip(grad_eta.par_iter())
        .map(|((b, d), g)| {
            let mut g_sigma = 0.0;
            let g_d: Vec<f64> = d
                .iter()
                .zip(g)
                .map(|(&d, &g)| {
                    let e = (-d * d / s2).exp();
                    g_sigma -= g * 2.0 * d * d * e / (s2 * sigma);
                    g * 2.0 * d * e / s2
                })
                .collect();
            let s = b.cols.len();
            let mut g_a = vec![0.0; b.rows.len() * n_a];
            g_a.par_chunks_mut(n_a)
                .zip(b.rows.par_iter().enumerate())
                .for_each(|(out, (ri, &r))| {
                    let ar = dist_i.row(r);
                    for (ci, &c) in b.cols.iter().enumerate() {
                        let w = g_d[ri * s + ci];
                        if w == 0.0 {
                            continue;
                        }
                        for ((o, &x), &y) in out.iter_mut().zip(ar).zip(dist_j.row(c)) {
                            *o += w * sign(x - y);
                        }
                    }
                });
            let mut g_b = vec![0.0; s * n_a];
            g_b.par_chunks_mut(n_a)
                .zip(b.cols.par_iter().enumerate())
                .for_each(|(out, (ci, &c))| {
                    let bs = dist_j.row(c);
                    for (ri, &r) in b.rows.iter().enumerate() {
                        let w = g_d[ri * s + ci];
                        if w == 0.0 {
                            continue;
                        }
                        for ((o, &x), &y) in out.iter_mut().zip(dist_i.row(r)).zip(bs) {
                            *o -= w * sign(x - y);
                        }
                    }
                });
            (g_sigma, g_a, g_b)
        })
        .collect();

    // Sum the distance-vector gradients per point (blocks may share points).
    let mut g_dist_i = vec![0.0; input.points_i.len() * n_a];
    let mut g_dist_j = vec![0.0; input.points_j.len() * n_a];
    let mut g_sigma = 0.0;
    for (b, (gs, ga, gb)) in blocks.iter().zip(&per_block) {
        g_sigma += gs;
        for (ri, &r) in b.rows.iter().enumerate() {
            for a in 0..n_a {
                g_dist_i[r * n_a + a] += ga[ri * n_a + a];
            }
        }
        for (ci, &c) in b.cols.iter().enumerate() {
            for a in 0..n_a {
                g_dist_j[c * n_a + a] += gb[ci * n_a + a];
            }
        }
    }
    let (points_i, anchors_i) = chain_distances(input.points_i, input.anchors_i, &g_dist_i);
    let (points_j, anchors_j) = chain_distances(input.points_j, input.anchors_j, &g_dist_j);
    Ok(CoherenceGradients {
        sigma: g_sigma,
        points_i,
        points_j,
        anchors_i,
        anchors_j,
    })
}

fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// Chain rule through `dist[p, a] = |x_p - anchor_a|` to points and anchors.
fn chain_distances(
    points: &[[f64; 3]],
    anchors: &[[f64; 3]],
    g_dist: &[f64],
) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let n_a = anchors.len();
    let mut g_points = vec![[0.0; 3]; points.len()];
    let mut g_anchors = vec![[0.0; 3]; n_a];
    for (p, (x, gp)) in points.iter().zip(g_points.iter_mut()).enumerate() {
        for (a, (k, gk)) in anchors.iter().zip(g_anchors.iter_mut()).enumerate() {
            let w = g_dist[p * n_a + a];
            if w == 0.0 {
                continue;
            }
            let diff = sub(*x, *k);
            let n = norm(diff);
            if n == 0.0 {
                continue;
            }
            for c in 0..3 {
                let t = w * diff[c] / n;
                gp[c] += t;
                gk[c] -= t;
            }
        }
    }
    (g_points, g_anchors)
}
