//! Soft-argmax refinement of a match at test time: the centre feature of the window in
//! frame `i` is correlated with every feature of the window in frame `j`, the scores
//! are normalized to a heat map, and its expectation is the refined position:
//!
//! ```text
//! s_k = <f, g_k> / T,   p_k = exp(s_k) / sum_l exp(s_l),   x = sum_k p_k x_k
//! ```
//!
//! with temperature `T > 0` and pixel coordinates `x_k` of the window pixels. Invalid
//! (clamped) pixels take no mass. The heat map's peak probability and its entropy
//! `H = -sum p_k ln p_k` (and `1 - H / ln n`, one for a single peak and zero for a
//! uniform map) are returned as confidences.

use rayon::prelude::*;

use crate::MatchingError;
use crate::sinkhorn::scalar::{SinkhornScalar, dot};

/// A refined position with its heat-map confidences.
#[derive(Debug, Clone, PartialEq)]
pub struct SoftArgmax {
    /// Expected pixel coordinates under the heat map, in the units of the given coordinates.
    pub position: [f64; 2],
    /// Largest probability of the heat map.
    pub peak: f64,
    /// Entropy `-sum p ln p` of the heat map (nats).
    pub entropy: f64,
    /// `1 - entropy / ln(valid pixels)` (1 when only one pixel is valid).
    pub sharpness: f64,
    /// The heat map, one probability per window pixel (0 for invalid pixels).
    pub probabilities: Vec<f64>,
}

/// One refinement problem: the centre feature, the window's features (row-major
/// `n x channels`), the window pixels' coordinates and optional validity flags.
#[derive(Debug, Clone, Copy)]
pub struct RefineProblem<'a> {
    /// Feature of the centre pixel in frame `i` (`channels` values).
    pub centre: &'a [f64],
    /// Features of the `n` window pixels in frame `j`, row-major `n x channels`.
    pub window: &'a [f64],
    /// Pixel coordinates of the `n` window pixels.
    pub coords: &'a [[f64; 2]],
    /// Validity per pixel (`None`: all valid).
    pub valid: Option<&'a [bool]>,
}

/// Soft-argmax of one window.
///
/// # Errors
/// [`MatchingError::InvalidParameter`] for a non-positive or non-finite temperature,
/// [`MatchingError::Empty`] for an empty centre feature or a window without valid
/// pixels, [`MatchingError::ShapeMismatch`] for inconsistent lengths,
/// [`MatchingError::NonFinite`] for NaN or infinite features or coordinates.
///
/// # Example
/// ```
/// use anchorreg_matching::refine::{soft_argmax, RefineProblem};
/// let centre = [1.0, 0.0];
/// let window = [1.0, 0.0, /* */ 0.0, 1.0, /* */ 1.0, 0.0];
/// let coords = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]];
/// let p = RefineProblem { centre: &centre, window: &window, coords: &coords, valid: None };
/// let r = soft_argmax(&p, 0.01).unwrap();
/// // Two equal peaks at x = 0 and x = 2: the expectation sits between them.
/// approx::assert_relative_eq!(r.position[0], 1.0, epsilon = 1e-9);
/// approx::assert_relative_eq!(r.peak, 0.5, epsilon = 1e-9);
/// ```
pub fn soft_argmax(
    problem: &RefineProblem<'_>,
    temperature: f64,
) -> Result<SoftArgmax, MatchingError> {
    if !(temperature.is_finite() && temperature > 0.0) {
        return Err(MatchingError::InvalidParameter {
            what: "soft-argmax temperature",
            value: temperature,
        });
    }
    let c = problem.centre.len();
    if c == 0 {
        return Err(MatchingError::Empty {
            what: "soft-argmax centre feature",
        });
    }
    let n = problem.coords.len();
    if problem.window.len() != n * c {
        return Err(MatchingError::ShapeMismatch {
            what: "soft-argmax window features",
            expected: format!("{n} x {c}"),
            got: format!("{}", problem.window.len()),
        });
    }
    if let Some(v) = problem.valid
        && v.len() != n
    {
        return Err(MatchingError::ShapeMismatch {
            what: "soft-argmax validity flags",
            expected: format!("{n}"),
            got: format!("{}", v.len()),
        });
    }
    for (what, values) in [
        ("soft-argmax centre feature", problem.centre),
        ("soft-argmax window features", problem.window),
        ("soft-argmax coordinates", problem.coords.as_flattened()),
    ] {
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            return Err(MatchingError::NonFinite { what, index });
        }
    }
    let is_valid = |k: usize| problem.valid.is_none_or(|v| v[k]);
    let scores: Vec<f64> = problem
        .window
        .chunks_exact(c)
        .map(|g| {
            g.iter()
                .zip(problem.centre)
                .map(|(a, b)| a * b)
                .sum::<f64>()
                / temperature
        })
        .collect();
    let max = (0..n)
        .filter(|&k| is_valid(k))
        .map(|k| scores[k])
        .fold(f64::NEG_INFINITY, f64::max);
    if max == f64::NEG_INFINITY {
        return Err(MatchingError::Empty {
            what: "soft-argmax valid window pixels",
        });
    }
    // Shift by the maximum so exp cannot overflow.
    let mut probabilities: Vec<f64> = (0..n)
        .map(|k| {
            if is_valid(k) {
                (scores[k] - max).exp()
            } else {
                0.0
            }
        })
        .collect();
    let total: f64 = probabilities.iter().sum();
    let mut position = [0.0; 2];
    let mut entropy = 0.0;
    let mut peak = 0.0f64;
    for (p, x) in probabilities.iter_mut().zip(problem.coords) {
        *p /= total;
        position[0] += *p * x[0];
        position[1] += *p * x[1];
        if *p > 0.0 {
            entropy -= *p * p.ln();
        }
        peak = peak.max(*p);
    }
    let valid_count = (0..n).filter(|&k| is_valid(k)).count();
    let sharpness = if valid_count > 1 {
        (1.0 - entropy / (valid_count as f64).ln()).clamp(0.0, 1.0)
    } else {
        1.0
    };
    Ok(SoftArgmax {
        position,
        peak,
        entropy,
        sharpness,
        probabilities,
    })
}

/// [`soft_argmax`] over a batch of windows, in parallel.
///
/// # Errors
/// The first error of any problem.
pub fn soft_argmax_batch(
    problems: &[RefineProblem<'_>],
    temperature: f64,
) -> Result<Vec<SoftArgmax>, MatchingError> {
    problems
        .par_iter()
        .map(|p| soft_argmax(p, temperature))
        .collect()
}

/// The correlation `<c_m, g_e>` of every window entry `e` with the centre feature of its
/// match `m = e / window`: `centres` `[M, d]` and `targets` `[U, d]` row-major `f32`
/// features, `rows` the `M * window` rows of `targets` the window entries read (a window
/// pixel shared by several windows is stored once). The scores of [`soft_argmax`] without
/// gathering an `M x window x d` block: one dot product per entry.
///
/// # Errors
/// [`MatchingError::ShapeMismatch`] when the lengths do not fit `d` and `window`,
/// [`MatchingError::IndexOutOfRange`] for a row past the end of `targets`.
///
/// # Example
/// ```
/// use anchorreg_matching::refine::window_correlations;
/// // Two matches with 2-pixel windows over three distinct 2-channel targets.
/// let centres = [1.0f32, 0.0, /* */ 0.0, 2.0];
/// let targets = [1.0f32, 1.0, /* */ 3.0, 0.0, /* */ 0.0, 0.5];
/// let scores = window_correlations(&centres, &targets, &[0, 1, 1, 2], 2, 2)?;
/// assert_eq!(scores, [1.0, 3.0, 0.0, 1.0]);
/// # Ok::<(), anchorreg_matching::MatchingError>(())
/// ```
pub fn window_correlations(
    centres: &[f32],
    targets: &[f32],
    rows: &[usize],
    d: usize,
    window: usize,
) -> Result<Vec<f64>, MatchingError> {
    let matches = if d == 0 || window == 0 {
        0
    } else {
        centres.len() / d
    };
    if d == 0 || window == 0 || centres.len() != matches * d || rows.len() != matches * window {
        return Err(MatchingError::ShapeMismatch {
            what: "window correlations",
            expected: format!("{matches} centres of {d} channels and {window} rows each"),
            got: format!("{} centre values and {} rows", centres.len(), rows.len()),
        });
    }
    if !targets.len().is_multiple_of(d) {
        return Err(MatchingError::ShapeMismatch {
            what: "window correlation targets",
            expected: format!("rows of {d} channels"),
            got: format!("{} values", targets.len()),
        });
    }
    let len = targets.len() / d;
    if let Some(&index) = rows.iter().find(|&&r| r >= len) {
        return Err(MatchingError::IndexOutOfRange {
            what: "window correlation rows",
            index,
            len,
        });
    }
    let mut out = vec![0.0; rows.len()];
    correlate(centres, targets, rows, d, window, &mut out);
    Ok(out)
}

crate::simd_kernel! {
    /// [`window_correlations`] after its checks (generic over the precision only so that
    /// the SIMD dispatch applies; called in `f32`).
    fn correlate<T: SinkhornScalar>(
        centres: &[T],
        targets: &[T],
        rows: &[usize],
        d: usize,
        window: usize,
        out: &mut [f64],
    ) -> () {
        for (entry, (score, &row)) in out.iter_mut().zip(rows).enumerate() {
            let centre = &centres[entry / window * d..][..d];
            *score = dot(centre, &targets[row * d..][..d]).to_f64();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn grid(w: usize) -> Vec<[f64; 2]> {
        (0..w * w)
            .map(|k| [(k % w) as f64, (k / w) as f64])
            .collect()
    }

    #[test]
    fn window_correlations_equal_the_dot_products_of_the_gathered_rows() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        // 37 channels: a full SIMD block and a remainder.
        let (matches, window, d, distinct) = (6, 9, 37, 20);
        let values = |n: usize, rng: &mut ChaCha8Rng| -> Vec<f32> {
            (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
        };
        let centres = values(matches * d, &mut rng);
        let targets = values(distinct * d, &mut rng);
        let rows: Vec<usize> = (0..matches * window)
            .map(|_| rng.random_range(0..distinct))
            .collect();
        let scores = window_correlations(&centres, &targets, &rows, d, window).unwrap();
        for (entry, score) in scores.iter().enumerate() {
            let (m, row) = (entry / window, rows[entry]);
            let expected: f64 = (0..d)
                .map(|k| f64::from(centres[m * d + k]) * f64::from(targets[row * d + k]))
                .sum();
            assert_relative_eq!(*score, expected, epsilon = 1e-5);
        }
        let mut past = rows.clone();
        past[7] = distinct;
        assert!(matches!(
            window_correlations(&centres, &targets, &past, d, window),
            Err(MatchingError::IndexOutOfRange { index, .. }) if index == distinct
        ));
        assert!(matches!(
            window_correlations(&centres, &targets, &rows[1..], d, window),
            Err(MatchingError::ShapeMismatch { .. })
        ));
        assert!(matches!(
            window_correlations(&centres, &targets[1..], &rows, d, window),
            Err(MatchingError::ShapeMismatch { .. })
        ));
    }

    #[test]
    fn sharp_peak_gives_its_pixel_and_full_confidence() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (w, c) = (5, 8);
        let centre: Vec<f64> = (0..c).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut window: Vec<f64> = (0..w * w * c)
            .map(|_| rng.random_range(-0.1..0.1))
            .collect();
        let target = 17;
        window[target * c..(target + 1) * c].copy_from_slice(&centre);
        let coords = grid(w);
        let p = RefineProblem {
            centre: &centre,
            window: &window,
            coords: &coords,
            valid: None,
        };
        let r = soft_argmax(&p, 1e-3).unwrap();
        assert_relative_eq!(r.position[0], coords[target][0], epsilon = 1e-6);
        assert_relative_eq!(r.position[1], coords[target][1], epsilon = 1e-6);
        assert!(r.peak > 0.999 && r.sharpness > 0.99);
        assert_relative_eq!(r.probabilities.iter().sum::<f64>(), 1.0, epsilon = 1e-12);
    }

    #[test]
    fn high_temperature_gives_the_window_mean() {
        let coords = grid(3);
        let window = vec![0.3; 9 * 2];
        let centre = [1.0, -2.0];
        let p = RefineProblem {
            centre: &centre,
            window: &window,
            coords: &coords,
            valid: None,
        };
        let r = soft_argmax(&p, 1.0).unwrap();
        assert_relative_eq!(r.position[0], 1.0, epsilon = 1e-12);
        assert_relative_eq!(r.position[1], 1.0, epsilon = 1e-12);
        assert_relative_eq!(r.entropy, (9.0f64).ln(), epsilon = 1e-12);
        assert_relative_eq!(r.sharpness, 0.0, epsilon = 1e-12);
    }

    #[test]
    fn invalid_pixels_take_no_mass_and_batch_agrees() {
        let coords = grid(3);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let window: Vec<f64> = (0..9 * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        let centre = [0.5, 0.1, -0.3];
        let valid = [true, false, true, true, true, false, true, true, false];
        let p = RefineProblem {
            centre: &centre,
            window: &window,
            coords: &coords,
            valid: Some(&valid),
        };
        let r = soft_argmax(&p, 0.5).unwrap();
        for (prob, ok) in r.probabilities.iter().zip(valid) {
            assert!(ok || *prob == 0.0);
        }
        // Softmax by hand over the valid pixels.
        let s: Vec<f64> = (0..9)
            .map(|k| (0..3).map(|c| window[k * 3 + c] * centre[c]).sum::<f64>() / 0.5)
            .collect();
        let z: f64 = (0..9).filter(|&k| valid[k]).map(|k| s[k].exp()).sum();
        let x: f64 = (0..9)
            .filter(|&k| valid[k])
            .map(|k| s[k].exp() / z * coords[k][0])
            .sum();
        assert_relative_eq!(r.position[0], x, epsilon = 1e-12);
        let b = soft_argmax_batch(&[p, p], 0.5).unwrap();
        assert_eq!(b[1], r);
    }

    #[test]
    fn bad_input_is_rejected() {
        let coords = grid(2);
        let window = [0.0; 8];
        let ok = RefineProblem {
            centre: &[1.0, 0.0],
            window: &window,
            coords: &coords,
            valid: None,
        };
        assert!(matches!(
            soft_argmax(&ok, 0.0),
            Err(MatchingError::InvalidParameter { .. })
        ));
        assert!(matches!(
            soft_argmax(
                &RefineProblem {
                    window: &window[..6],
                    ..ok
                },
                1.0
            ),
            Err(MatchingError::ShapeMismatch { .. })
        ));
        assert!(matches!(
            soft_argmax(
                &RefineProblem {
                    centre: &[f64::NAN, 0.0],
                    ..ok
                },
                1.0
            ),
            Err(MatchingError::NonFinite { index: 0, .. })
        ));
        assert!(matches!(
            soft_argmax(
                &RefineProblem {
                    valid: Some(&[false; 4]),
                    ..ok
                },
                1.0
            ),
            Err(MatchingError::Empty { .. })
        ));
        assert!(matches!(
            soft_argmax(&RefineProblem { centre: &[], ..ok }, 1.0),
            Err(MatchingError::Empty { .. })
        ));
    }
}
