//! The spatial-coherence cost of the paper (its equation for `d_rs` and `eta_ij`) and
//! its vector-Jacobian product.
//!
//! For a candidate correspondence `(r, s)` between frames `i` and `j`, with anchor
//! pairs `(k, l)` (anchor `x_k` of frame `i` matched to anchor `x_l` of frame `j`):
//!
//! ```text
//! d_rs   = sum_(k,l) | |x_r - x_k| - |x_s - x_l| |
//! eta_rs = -exp(-d_rs^2 / sigma^2)
//! ```
//!
//! `eta` is near `-1` for a spatially coherent pair (the distances to the anchors agree,
//! as they do under any rigid motion) and near `0` for an incoherent one; it enters the
//! pixel-matching cost `D = -P - eta - gamma`. The sum runs over the anchors, so `sigma`
//! scales with their number (the paper learns it).
//!
//! Each point's vector of anchor distances `a_r = (|x_r - x_k|)_k` is computed once
//! ([`AnchorDistances`]), so an `R x S` block costs `O(R S A)`. Blocks (e.g. the
//! `w x w` windows around each anchor match) are evaluated in one batch, in parallel
//! over blocks and rows.
//!
//! Layout: `forward.rs` evaluates blocks, `backward.rs` the vector-Jacobian product with
//! respect to `sigma`, the points and the anchors.

mod backward;
mod forward;

pub use backward::{CoherenceGradients, coherence_vjp};
pub use forward::{CoherenceCost, coherence_cost};

use crate::MatchingError;

/// The inputs shared by every block of a frame pair: the 3D points of both frames
/// (each in its own camera frame) and the matched anchor pairs `anchors_i[a] <-> anchors_j[a]`.
#[derive(Debug, Clone, Copy)]
pub struct CoherenceInput<'a> {
    /// Points of frame `i`, indexed by [`CoherenceBlock::rows`].
    pub points_i: &'a [[f64; 3]],
    /// Points of frame `j`, indexed by [`CoherenceBlock::cols`].
    pub points_j: &'a [[f64; 3]],
    /// Anchors of frame `i`.
    pub anchors_i: &'a [[f64; 3]],
    /// The anchors of frame `j` matched to `anchors_i` (same length, same order).
    pub anchors_j: &'a [[f64; 3]],
}

/// One `R x S` block of candidate pairs: `rows` index `points_i`, `cols` index `points_j`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct CoherenceBlock {
    /// Indices into [`CoherenceInput::points_i`].
    pub rows: Vec<usize>,
    /// Indices into [`CoherenceInput::points_j`].
    pub cols: Vec<usize>,
}

impl CoherenceBlock {
    /// The block of all pairs between the first `n_i` and `n_j` points.
    pub fn full(n_i: usize, n_j: usize) -> Self {
        Self {
            rows: (0..n_i).collect(),
            cols: (0..n_j).collect(),
        }
    }
}

/// Per-point anchor distance vectors `dist[p * A + a] = |x_p - anchor_a|` of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct AnchorDistances {
    /// Number of points.
    pub n_points: usize,
    /// Number of anchors `A`.
    pub n_anchors: usize,
    /// Row-major `n_points x n_anchors` distances.
    pub dist: Vec<f64>,
}

impl AnchorDistances {
    /// Computes the distances of every point to every anchor.
    pub fn new(points: &[[f64; 3]], anchors: &[[f64; 3]]) -> Self {
        let a = anchors.len();
        let mut dist = vec![0.0; points.len() * a];
        for (p, row) in points.iter().zip(dist.chunks_exact_mut(a.max(1))) {
            for (d, k) in row.iter_mut().zip(anchors) {
                *d = norm(sub(*p, *k));
            }
        }
        Self {
            n_points: points.len(),
            n_anchors: a,
            dist,
        }
    }

    /// The anchor distance vector of point `p`.
    pub fn row(&self, p: usize) -> &[f64] {
        &self.dist[p * self.n_anchors..(p + 1) * self.n_anchors]
    }
}

pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(crate) fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// Checks finiteness, anchor counts, index ranges and `sigma > 0`.
fn validate(
    input: &CoherenceInput<'_>,
    sigma: f64,
    blocks: &[CoherenceBlock],
) -> Result<(), MatchingError> {
    let finite = |what: &'static str, pts: &[[f64; 3]]| -> Result<(), MatchingError> {
        match pts.iter().flatten().position(|v| !v.is_finite()) {
            Some(index) => Err(MatchingError::NonFinite { what, index }),
            None => Ok(()),
        }
    };
    finite("coherence points_i", input.points_i)?;
    finite("coherence points_j", input.points_j)?;
    finite("coherence anchors_i", input.anchors_i)?;
    finite("coherence anchors_j", input.anchors_j)?;
    if input.anchors_i.len() != input.anchors_j.len() {
        return Err(MatchingError::ShapeMismatch {
            what: "coherence anchors_j",
            expected: format!("{} anchors (as anchors_i)", input.anchors_i.len()),
            got: format!("{}", input.anchors_j.len()),
        });
    }
    if input.anchors_i.is_empty() {
        return Err(MatchingError::Empty {
            what: "coherence anchors",
        });
    }
    if !(sigma.is_finite() && sigma > 0.0) {
        return Err(MatchingError::InvalidParameter {
            what: "coherence sigma",
            value: sigma,
        });
    }
    for b in blocks {
        for (what, idx, len) in [
            ("coherence block rows", &b.rows, input.points_i.len()),
            ("coherence block cols", &b.cols, input.points_j.len()),
        ] {
            if let Some(&index) = idx.iter().find(|&&p| p >= len) {
                return Err(MatchingError::IndexOutOfRange { what, index, len });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
