//! `w x w` windows around anchor points on an `H x W` grid, for the pixel-level
//! matching the paper restricts to windows centred on the anchors.
//!
//! A window around centre `(row, col)` covers offsets `-r..=r` (`w = 2r + 1`) in both
//! directions and lists its pixels row-major as flat indices `row * W + col`. At the
//! border either each coordinate is clamped into the grid ([`Border::Clamp`]: the window
//! stays centred, out-of-grid pixels repeat the border pixel and are flagged invalid) or
//! the whole window is shifted inside ([`Border::Shift`]: every pixel valid, the centre
//! no longer in the middle).

use rayon::prelude::*;

use crate::MatchingError;

/// What a window does at the grid border.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Border {
    /// Clamp each coordinate; pixels that were outside are flagged invalid.
    Clamp,
    /// Shift the window so that it lies inside the grid; all pixels valid.
    Shift,
}

/// One window: flat pixel indices (row-major, `w * w`) and validity flags.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Window {
    /// Flat indices `row * width + col` into the grid, row-major over the window.
    pub indices: Vec<usize>,
    /// Whether each pixel lies at its nominal position inside the grid.
    pub valid: Vec<bool>,
    /// Grid `(row, col)` of the window's top-left pixel (may be negative when clamped).
    pub origin: (isize, isize),
}

impl Window {
    /// `(row, col)` of the window pixel `k` in grid coordinates (after clamping).
    pub fn pixel(&self, k: usize, width: usize) -> (usize, usize) {
        (self.indices[k] / width, self.indices[k] % width)
    }
}

/// Builds the `w x w` window around each centre `(row, col)` of an `height x width` grid.
///
/// # Errors
/// [`MatchingError::InvalidParameter`] for an even or zero `w`, or (with
/// [`Border::Shift`]) a window larger than the grid; [`MatchingError::Empty`] for an
/// empty grid; [`MatchingError::IndexOutOfRange`] for a centre outside the grid.
///
/// # Example
/// ```
/// use anchorreg_matching::windows::{windows, Border};
/// let w = windows(&[(0, 0)], 4, 5, 3, Border::Clamp).unwrap();
/// assert_eq!(w[0].indices, vec![0, 0, 1, 0, 0, 1, 5, 5, 6]);
/// assert_eq!(w[0].valid.iter().filter(|v| **v).count(), 4);
/// let s = windows(&[(0, 0)], 4, 5, 3, Border::Shift).unwrap();
/// assert_eq!(s[0].indices, vec![0, 1, 2, 5, 6, 7, 10, 11, 12]);
/// ```
pub fn windows(
    centres: &[(usize, usize)],
    height: usize,
    width: usize,
    w: usize,
    border: Border,
) -> Result<Vec<Window>, MatchingError> {
    if w == 0 || w.is_multiple_of(2) {
        return Err(MatchingError::InvalidParameter {
            what: "window size (must be odd)",
            value: w as f64,
        });
    }
    if height == 0 || width == 0 {
        return Err(MatchingError::Empty {
            what: "window grid",
        });
    }
    if border == Border::Shift && (w > height || w > width) {
        return Err(MatchingError::InvalidParameter {
            what: "window size (larger than the grid)",
            value: w as f64,
        });
    }
    for &(r, c) in centres {
        if r >= height {
            return Err(MatchingError::IndexOutOfRange {
                what: "window centre row",
                index: r,
                len: height,
            });
        }
        if c >= width {
            return Err(MatchingError::IndexOutOfRange {
                what: "window centre column",
                index: c,
                len: width,
            });
        }
    }
    let half = (w / 2) as isize;
    let (h, wd) = (height as isize, width as isize);
    Ok(centres
        .par_iter()
        .map(|&(r, c)| {
            let (r, c) = (r as isize, c as isize);
            let origin = match border {
                Border::Clamp => (r - half, c - half),
                Border::Shift => (
                    (r - half).clamp(0, h - w as isize),
                    (c - half).clamp(0, wd - w as isize),
                ),
            };
            let mut indices = Vec::with_capacity(w * w);
            let mut valid = Vec::with_capacity(w * w);
            for dr in 0..w as isize {
                for dc in 0..w as isize {
                    let (pr, pc) = (origin.0 + dr, origin.1 + dc);
                    let (cr, cc) = (pr.clamp(0, h - 1), pc.clamp(0, wd - 1));
                    indices.push((cr * wd + cc) as usize);
                    valid.push(cr == pr && cc == pc);
                }
            }
            Window {
                indices,
                valid,
                origin,
            }
        })
        .collect())
}

/// Gathers the `channels`-dimensional features of a window's pixels from a row-major
/// `(height * width) x channels` feature map: a row-major `(w * w) x channels` block.
///
/// # Errors
/// [`MatchingError::ShapeMismatch`] when the map is not a multiple of `channels` long,
/// [`MatchingError::IndexOutOfRange`] when the window indexes past it.
pub fn gather_features(
    features: &[f64],
    channels: usize,
    window: &Window,
) -> Result<Vec<f64>, MatchingError> {
    if channels == 0 || !features.len().is_multiple_of(channels) {
        return Err(MatchingError::ShapeMismatch {
            what: "feature map",
            expected: format!("a multiple of {channels} channels"),
            got: format!("{}", features.len()),
        });
    }
    let pixels = features.len() / channels;
    let mut out = Vec::with_capacity(window.indices.len() * channels);
    for &i in &window.indices {
        if i >= pixels {
            return Err(MatchingError::IndexOutOfRange {
                what: "window pixel",
                index: i,
                len: pixels,
            });
        }
        out.extend_from_slice(&features[i * channels..(i + 1) * channels]);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interior_window_is_centred_and_valid() {
        let w = windows(&[(5, 6)], 10, 12, 5, Border::Clamp).unwrap();
        let s = windows(&[(5, 6)], 10, 12, 5, Border::Shift).unwrap();
        assert_eq!(w, s);
        assert!(w[0].valid.iter().all(|v| *v));
        assert_eq!(w[0].origin, (3, 4));
        assert_eq!(w[0].pixel(12, 12), (5, 6)); // the middle pixel is the centre
        assert_eq!(w[0].indices[0], 3 * 12 + 4);
    }

    #[test]
    fn border_modes_behave() {
        let (h, wd, k) = (6, 7, 5);
        for r in 0..h {
            for c in 0..wd {
                let cl = &windows(&[(r, c)], h, wd, k, Border::Clamp).unwrap()[0];
                let sh = &windows(&[(r, c)], h, wd, k, Border::Shift).unwrap()[0];
                assert_eq!(cl.indices[k * k / 2], r * wd + c, "clamped stays centred");
                assert!(sh.valid.iter().all(|v| *v));
                assert!(
                    sh.indices.contains(&(r * wd + c)),
                    "shifted still covers centre"
                );
                let mut uniq = sh.indices.clone();
                uniq.sort_unstable();
                uniq.dedup();
                assert_eq!(uniq.len(), k * k);
                for (i, (&idx, &ok)) in cl.indices.iter().zip(&cl.valid).enumerate() {
                    let (pr, pc) = (
                        cl.origin.0 + (i / k) as isize,
                        cl.origin.1 + (i % k) as isize,
                    );
                    let inside = pr >= 0 && pc >= 0 && pr < h as isize && pc < wd as isize;
                    assert_eq!(ok, inside);
                    if inside {
                        assert_eq!(idx, pr as usize * wd + pc as usize);
                    }
                }
            }
        }
    }

    #[test]
    fn gathers_features_in_window_order() {
        let feats: Vec<f64> = (0..4 * 4 * 2).map(|v| v as f64).collect();
        let w = &windows(&[(1, 1)], 4, 4, 3, Border::Clamp).unwrap()[0];
        let g = gather_features(&feats, 2, w).unwrap();
        assert_eq!(g.len(), 18);
        assert_eq!(&g[0..2], &[0.0, 1.0]); // pixel (0, 0)
        assert_eq!(&g[8..10], &[10.0, 11.0]); // centre pixel (1, 1) = flat 5
    }

    #[test]
    fn bad_input_is_rejected() {
        assert!(matches!(
            windows(&[(0, 0)], 4, 4, 4, Border::Clamp),
            Err(MatchingError::InvalidParameter { .. })
        ));
        assert!(matches!(
            windows(&[(0, 0)], 2, 4, 3, Border::Shift),
            Err(MatchingError::InvalidParameter { .. })
        ));
        assert!(matches!(
            windows(&[(4, 0)], 4, 4, 3, Border::Clamp),
            Err(MatchingError::IndexOutOfRange { index: 4, .. })
        ));
        assert!(matches!(
            windows(&[], 0, 4, 3, Border::Clamp),
            Err(MatchingError::Empty { .. })
        ));
        let w = &windows(&[(0, 0)], 4, 4, 3, Border::Clamp).unwrap()[0];
        assert!(matches!(
            gather_features(&[0.0; 6], 2, w),
            Err(MatchingError::IndexOutOfRange { .. })
        ));
        assert!(matches!(
            gather_features(&[0.0; 7], 2, w),
            Err(MatchingError::ShapeMismatch { .. })
        ));
    }
}
