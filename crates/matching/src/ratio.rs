//! Lowe-ratio match weighting for the SyncMatch / UR&R-style baseline.
//!
//! Features are L2-normalized; for each query feature `a` the two nearest targets by
//! cosine similarity give the feature distances `d_1 <= d_2` with
//! `d = |a - b| = sqrt(2 - 2 cos(a, b))` for unit vectors, and the match to the nearest
//! target is weighted
//!
//! ```text
//! w = 1 - d_1 / d_2
//! ```
//!
//! as in UR&R (El Banani et al. 2021; SyncMatch uses the same weighting): near 1 for a
//! distinctive match, 0 for an ambiguous one. The `K` highest-weighted matches can be
//! kept.

use rayon::prelude::*;

use crate::MatchingError;

/// A nearest-neighbour match with its ratio weight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RatioMatch {
    /// Index of the query feature.
    pub query: usize,
    /// Index of its nearest target.
    pub target: usize,
    /// `1 - d_1 / d_2`.
    pub weight: f64,
    /// Cosine similarity of the match.
    pub similarity: f64,
}

fn normalized(features: &[f64], dim: usize, what: &'static str) -> Result<Vec<f64>, MatchingError> {
    if let Some(index) = features.iter().position(|v| !v.is_finite()) {
        return Err(MatchingError::NonFinite { what, index });
    }
    let mut out = features.to_vec();
    for (i, row) in out.chunks_exact_mut(dim).enumerate() {
        let n = row.iter().map(|v| v * v).sum::<f64>().sqrt();
        if n == 0.0 {
            return Err(MatchingError::InvalidParameter {
                what: "ratio feature norm (zero feature)",
                value: i as f64,
            });
        }
        for v in row {
            *v /= n;
        }
    }
    Ok(out)
}

/// Ratio-weighted nearest-neighbour matches from each of the `queries` (row-major
/// `n_q x dim`) to the `targets` (`n_t x dim`, at least two), ordered by query, or the
/// `top_k` highest weights.
///
/// # Errors
/// [`MatchingError::Empty`] for `dim = 0`, no queries or fewer than two targets,
/// [`MatchingError::ShapeMismatch`] for lengths not a multiple of `dim`,
/// [`MatchingError::NonFinite`] for NaN or infinite features,
/// [`MatchingError::InvalidParameter`] for a zero feature (its index as the value).
///
/// # Example
/// ```
/// use anchorreg_matching::ratio::ratio_matches;
/// let queries = [1.0, 0.0];
/// let targets = [0.9, 0.1, /* */ 0.0, 1.0];
/// let m = ratio_matches(&queries, &targets, 2, None).unwrap();
/// assert_eq!(m[0].target, 0);
/// assert!(m[0].weight > 0.8);
/// ```
pub fn ratio_matches(
    queries: &[f64],
    targets: &[f64],
    dim: usize,
    top_k: Option<usize>,
) -> Result<Vec<RatioMatch>, MatchingError> {
    if dim == 0 {
        return Err(MatchingError::Empty {
            what: "ratio feature dimension",
        });
    }
    for (what, f) in [("ratio queries", queries), ("ratio targets", targets)] {
        if !f.len().is_multiple_of(dim) {
            return Err(MatchingError::ShapeMismatch {
                what,
                expected: format!("a multiple of {dim}"),
                got: format!("{}", f.len()),
            });
        }
    }
    if queries.is_empty() {
        return Err(MatchingError::Empty {
            what: "ratio queries",
        });
    }
    if targets.len() < 2 * dim {
        return Err(MatchingError::Empty {
            what: "ratio targets (need at least two)",
        });
    }
    let q = normalized(queries, dim, "ratio queries")?;
    let t = normalized(targets, dim, "ratio targets")?;
    let mut matches: Vec<RatioMatch> = q
        .par_chunks(dim)
        .enumerate()
        .map(|(i, a)| {
            let (mut best, mut second) = ((0usize, f64::NEG_INFINITY), f64::NEG_INFINITY);
            for (j, b) in t.chunks_exact(dim).enumerate() {
                let s: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
                if s > best.1 {
                    second = best.1;
                    best = (j, s);
                } else if s > second {
                    second = s;
                }
            }
            let dist = |s: f64| (2.0 - 2.0 * s).max(0.0).sqrt();
            let (d1, d2) = (dist(best.1), dist(second));
            let weight = if d2 > 0.0 { 1.0 - d1 / d2 } else { 0.0 };
            RatioMatch {
                query: i,
                target: best.0,
                weight,
                similarity: best.1,
            }
        })
        .collect();
    if let Some(k) = top_k {
        matches.sort_by(|a, b| b.weight.total_cmp(&a.weight).then(a.query.cmp(&b.query)));
        matches.truncate(k);
    }
    Ok(matches)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn matches_brute_force_and_weights() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let dim = 6;
        let q: Vec<f64> = (0..10 * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let t: Vec<f64> = (0..15 * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let m = ratio_matches(&q, &t, dim, None).unwrap();
        let unit = |v: &[f64]| {
            let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            v.iter().map(|x| x / n).collect::<Vec<_>>()
        };
        for (i, mm) in m.iter().enumerate() {
            let a = unit(&q[i * dim..(i + 1) * dim]);
            let mut d: Vec<(f64, usize)> = (0..15)
                .map(|j| {
                    let b = unit(&t[j * dim..(j + 1) * dim]);
                    let dd: f64 = a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum();
                    (dd.sqrt(), j)
                })
                .collect();
            d.sort_by(|x, y| x.0.total_cmp(&y.0));
            assert_eq!(mm.target, d[0].1);
            assert_relative_eq!(mm.weight, 1.0 - d[0].0 / d[1].0, epsilon = 1e-9);
            assert!((0.0..=1.0).contains(&mm.weight));
        }
    }

    #[test]
    fn ambiguous_matches_weigh_zero_and_top_k_sorts() {
        let q = [1.0, 0.0, /* */ 0.0, 1.0];
        // Two identical targets for query 0; query 1 has a unique one.
        let t = [2.0, 0.0, /* */ 1.0, 0.0, /* */ 0.0, 3.0];
        let m = ratio_matches(&q, &t, 2, None).unwrap();
        assert_relative_eq!(m[0].weight, 0.0, epsilon = 1e-12);
        assert_relative_eq!(m[1].weight, 1.0, epsilon = 1e-12);
        let top = ratio_matches(&q, &t, 2, Some(1)).unwrap();
        assert_eq!(top.len(), 1);
        assert_eq!(top[0].query, 1);
    }

    #[test]
    fn bad_input_is_rejected() {
        assert!(matches!(
            ratio_matches(&[1.0, 0.0], &[1.0, 0.0], 2, None),
            Err(MatchingError::Empty { .. })
        ));
        assert!(matches!(
            ratio_matches(&[1.0, 0.0, 1.0], &[1.0, 0.0, 0.0, 1.0], 2, None),
            Err(MatchingError::ShapeMismatch { .. })
        ));
        assert!(matches!(
            ratio_matches(&[0.0, 0.0], &[1.0, 0.0, 0.0, 1.0], 2, None),
            Err(MatchingError::InvalidParameter { .. })
        ));
        assert!(matches!(
            ratio_matches(&[f64::NAN, 0.0], &[1.0, 0.0, 0.0, 1.0], 2, None),
            Err(MatchingError::NonFinite { .. })
        ));
    }
}
