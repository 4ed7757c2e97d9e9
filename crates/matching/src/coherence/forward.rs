//! Forward evaluation of `d_rs` and `eta_rs` over a batch of blocks.

use rayon::prelude::*;

use super::{AnchorDistances, CoherenceBlock, CoherenceInput, validate};
use crate::MatchingError;

/// The coherence cost of every block of a batch.
#[derive(Debug, Clone, PartialEq)]
pub struct CoherenceCost {
    /// Per block, the row-major `R x S` cost `eta_rs = -exp(-d_rs^2 / sigma^2)`.
    pub eta: Vec<Vec<f64>>,
    /// Per block, the row-major `R x S` anchor-distance discrepancy `d_rs`.
    pub d: Vec<Vec<f64>>,
}

/// Evaluates the spatial-coherence cost on each block of candidate pairs.
///
/// # Errors
/// [`MatchingError::NonFinite`] for a non-finite coordinate, [`MatchingError::ShapeMismatch`]
/// when the anchor lists differ in length, [`MatchingError::Empty`] without anchors,
/// [`MatchingError::InvalidParameter`] for `sigma <= 0`, [`MatchingError::IndexOutOfRange`]
/// for a block index past its point set.
///
/// # Example
/// ```
/// use anchorreg_matching::coherence::{coherence_cost, CoherenceBlock, CoherenceInput};
/// let anchors = [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]];
/// let points = [[0.5, 0.5, 1.0], [2.0, 2.0, 1.0]];
/// // Frame j is frame i shifted by one metre along z: distances agree on the diagonal.
/// let shift = |p: &[f64; 3]| [p[0], p[1], p[2] + 1.0];
/// let anchors_j: Vec<_> = anchors.iter().map(shift).collect();
/// let points_j: Vec<_> = points.iter().map(shift).collect();
/// let input = CoherenceInput {
///     points_i: &points, points_j: &points_j, anchors_i: &anchors, anchors_j: &anchors_j,
/// };
/// let cost = coherence_cost(&input, 1.0, &[CoherenceBlock::full(2, 2)]).unwrap();
/// approx::assert_relative_eq!(cost.eta[0][0], -1.0, epsilon = 1e-12); // (0, 0) coherent
/// assert!(cost.eta[0][1] > -0.01); // (0, 1) incoherent
/// ```
pub fn coherence_cost(
    input: &CoherenceInput<'_>,
    sigma: f64,
    blocks: &[CoherenceBlock],
) -> Result<CoherenceCost, MatchingError> {
    validate(input, sigma, blocks)?;
    let dist_i = AnchorDistances::new(input.points_i, input.anchors_i);
    let dist_j = AnchorDistances::new(input.points_j, input.anchors_j);
    let inv_s2 = 1.0 / (sigma * sigma);
    let (eta, d): (Vec<_>, Vec<_>) = blocks
        .par_iter()
        .map(|b| {
            let s = b.cols.len();
            let mut d = vec![0.0; b.rows.len() * s];
            d.par_chunks_mut(s.max(1))
                .zip(b.rows.par_iter())
                .for_each(|(drow, &r)| {
                    let ar = dist_i.row(r);
                    for (out, &c) in drow.iter_mut().zip(&b.cols) {
                        *out = l1(ar, dist_j.row(c));
                    }
                });
            let eta = d.iter().map(|&v| -(-v * v * inv_s2).exp()).collect();
            (eta, d)
        })
        .unzip();
    Ok(CoherenceCost { eta, d })
}

/// `sum_a |x_a - y_a|`.
#[inline]
pub(super) fn l1(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| (a - b).abs()).sum()
}
