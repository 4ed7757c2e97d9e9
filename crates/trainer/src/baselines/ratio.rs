//! Differentiable Lowe-ratio matching over a score matrix, the libtorch twin of the
//! matching crate's `ratio` module.
//!
//! For each query row `r` of a score matrix `S` (cosine similarities of unit
//! descriptors, possibly minus a geometric cost), the two best columns give
//! `s_1 >= s_2`, the distances `d_k = sqrt(2 - 2 s_k)`, and the weight
//!
//! ```text
//! w_r = 1 - d_1 / d_2
//! ```
//!
//! The argmax (which column, which rows survive the top-K cut) is a discrete choice made
//! on detached values; the weights stay functions of `S`, so the loss reaches the
//! descriptors through them.

use tch::{Kind, Tensor};

use crate::TrainerError;

/// The ratio-weighted nearest-neighbour matches of one frame pair.
pub struct RatioMatches {
    /// Row (query) index of each kept match.
    pub query: Tensor,
    /// Column (nearest target) index of each kept match.
    pub target: Tensor,
    /// `w = 1 - d_1 / d_2` of each kept match `[K]` (with gradient).
    pub weights: Tensor,
}

impl RatioMatches {
    /// Number of matches kept.
    pub fn len(&self) -> usize {
        self.query.size()[0] as usize
    }

    /// Whether no match was kept.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Nearest neighbour of every row of `scores` (`[N, M]`, `M >= 2`) with its ratio weight,
/// keeping the `top_k` highest-weighted rows (in decreasing weight).
///
/// # Example
/// ```
/// use anchorreg_trainer::baselines::ratio::ratio_top_k;
/// use tch::Tensor;
/// // Row 0 has a distinctive best match (column 0), row 1 an ambiguous one.
/// let scores = Tensor::from_slice(&[0.95f32, 0.1, 0.0, 0.6, 0.59, 0.0]).view([2, 3]);
/// let m = ratio_top_k(&scores, 1).unwrap();
/// assert_eq!(m.query.int64_value(&[0]), 0);
/// assert_eq!(m.target.int64_value(&[0]), 0);
/// let d = |s: f64| (2.0 - 2.0 * s).sqrt();
/// approx::assert_relative_eq!(
///     m.weights.double_value(&[0]),
///     1.0 - d(0.95) / d(0.1),
///     epsilon = 1e-5
/// );
/// ```
///
/// # Errors
/// [`TrainerError::Shape`] unless `scores` is `[N >= 1, M >= 2]`.
pub fn ratio_top_k(scores: &Tensor, top_k: usize) -> Result<RatioMatches, TrainerError> {
    let size = scores.size();
    if size.len() != 2 || size[0] < 1 || size[1] < 2 {
        return Err(TrainerError::Shape {
            what: "ratio scores (need [N >= 1, M >= 2])".into(),
            expected: vec![-1, -1],
            got: size,
        });
    }
    let (best, index) = scores.topk(2, 1, true, true);
    let distance = (best * -2.0 + 2.0).clamp_min(1e-12).sqrt();
    let d1 = distance.select(1, 0);
    let d2 = distance.select(1, 1);
    let weights = (-(d1 / d2.clamp_min(1e-6)) + 1.0).clamp_min(0.0);
    let k = (top_k as i64).clamp(1, size[0]);
    let (_, query) = weights.detach().topk(k, 0, true, true);
    let target = index.select(1, 0).index_select(0, &query);
    Ok(RatioMatches {
        weights: weights.index_select(0, &query).to_kind(Kind::Float),
        query,
        target,
    })
}
