//! Hard matches from a soft plan or a score matrix.
//!
//! [`from_plan`] keeps, for each row of a transport plan `P` (`m x n`, optionally with
//! a slack row and column appended), its best column `j* = argmax_j P_ij` when
//! `P_ij* >= threshold`, the column is not beaten by the row's slack entry, and (if
//! asked) the pair is a mutual nearest neighbour (`i` is also the best row of column
//! `j*`). [`from_row_argmax`] is the plain per-row argmax. Both can keep only the `K`
//! most confident matches.

use crate::MatchingError;

/// A hard match with its confidence (the plan or score entry).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HardMatch {
    /// Row (point of the first frame).
    pub row: usize,
    /// Column (point of the second frame).
    pub col: usize,
    /// The plan or score entry of the pair.
    pub confidence: f64,
}

/// Options of [`from_plan`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HardMatchOptions {
    /// Minimum plan entry of a kept match.
    pub threshold: f64,
    /// Require the pair to be each other's best match.
    pub mutual: bool,
    /// The plan has a slack (dustbin) row and column appended: it is `(m+1) x (n+1)`.
    pub slack: bool,
    /// Keep only the `K` most confident matches.
    pub top_k: Option<usize>,
}

impl Default for HardMatchOptions {
    /// Threshold 0.2 (the paper thresholds the plan at test time without giving the
    /// value), mutual check on, no slack, all matches.
    fn default() -> Self {
        Self {
            threshold: 0.2,
            mutual: true,
            slack: false,
            top_k: None,
        }
    }
}

fn check(
    values: &[f64],
    rows: usize,
    cols: usize,
    what: &'static str,
) -> Result<(), MatchingError> {
    if values.len() != rows * cols {
        return Err(MatchingError::ShapeMismatch {
            what,
            expected: format!("{rows} x {cols}"),
            got: format!("{}", values.len()),
        });
    }
    if let Some(index) = values.iter().position(|v| !v.is_finite()) {
        return Err(MatchingError::NonFinite { what, index });
    }
    Ok(())
}

fn argmax(values: impl Iterator<Item = f64>) -> Option<(usize, f64)> {
    values.enumerate().fold(None, |best, (j, v)| match best {
        Some((_, b)) if b >= v => best,
        _ => Some((j, v)),
    })
}

fn finish(mut matches: Vec<HardMatch>, top_k: Option<usize>) -> Vec<HardMatch> {
    if let Some(k) = top_k {
        matches.sort_by(|a, b| {
            b.confidence
                .total_cmp(&a.confidence)
                .then(a.row.cmp(&b.row))
        });
        matches.truncate(k);
    }
    matches
}

/// Hard matches of a row-major plan with `rows x cols` entries (including the slack
/// row and column when `options.slack`), ordered by row (or by confidence with `top_k`).
///
/// # Errors
/// [`MatchingError::ShapeMismatch`] for a wrong length (or a slack plan smaller than
/// `1 x 1`), [`MatchingError::NonFinite`] for NaN or infinite entries.
///
/// # Example
/// ```
/// use anchorreg_matching::hard_match::{from_plan, HardMatchOptions};
/// let plan = [0.8, 0.1,
///             0.6, 0.3];
/// let m = from_plan(&plan, 2, 2, &HardMatchOptions::default()).unwrap();
/// // Row 1 prefers column 0 but column 0 prefers row 0: not mutual.
/// assert_eq!(m.len(), 1);
/// assert_eq!((m[0].row, m[0].col), (0, 0));
/// ```
pub fn from_plan(
    plan: &[f64],
    rows: usize,
    cols: usize,
    options: &HardMatchOptions,
) -> Result<Vec<HardMatch>, MatchingError> {
    check(plan, rows, cols, "hard-match plan")?;
    let (m, n) = if options.slack {
        if rows == 0 || cols == 0 {
            return Err(MatchingError::ShapeMismatch {
                what: "hard-match plan with slack",
                expected: "at least 1 x 1".into(),
                got: format!("{rows} x {cols}"),
            });
        }
        (rows - 1, cols - 1)
    } else {
        (rows, cols)
    };
    let at = |i: usize, j: usize| plan[i * cols + j];
    // Best real row per column (slack row excluded; it competes below).
    let col_best: Vec<Option<(usize, f64)>> =
        (0..n).map(|j| argmax((0..m).map(|i| at(i, j)))).collect();
    let mut matches = Vec::new();
    for i in 0..m {
        let Some((j, v)) = argmax((0..n).map(|j| at(i, j))) else {
            continue;
        };
        if v < options.threshold {
            continue;
        }
        if options.slack && (at(i, n) > v || at(m, j) > v) {
            continue;
        }
        if options.mutual && col_best[j].map(|b| b.0) != Some(i) {
            continue;
        }
        matches.push(HardMatch {
            row: i,
            col: j,
            confidence: v,
        });
    }
    Ok(finish(matches, options.top_k))
}

/// The per-row argmax of a row-major `rows x cols` score matrix (higher is better),
/// all rows or the `top_k` highest.
///
/// # Errors
/// As [`from_plan`].
pub fn from_row_argmax(
    scores: &[f64],
    rows: usize,
    cols: usize,
    top_k: Option<usize>,
) -> Result<Vec<HardMatch>, MatchingError> {
    check(scores, rows, cols, "hard-match scores")?;
    let matches = (0..rows)
        .filter_map(|i| {
            argmax(scores[i * cols..(i + 1) * cols].iter().copied()).map(|(j, v)| HardMatch {
                row: i,
                col: j,
                confidence: v,
            })
        })
        .collect();
    Ok(finish(matches, top_k))
}

/// Mutual best matches of the inner `m x n` block of an augmented `(m + 1) x (n + 1)`
/// row-major plan, with value at least `threshold`: `(row, col, value)` in row order.
/// The dustbins take no part in the maxima (as in SuperGlue), so a diffuse plan still
/// yields its strongest matches; ties go to the first index. The same matches as
/// [`from_plan`] with `mutual` and without `slack` on the inner block, in one
/// row-major pass over the `f32` plan (no inner copy, no strided column scan: at 256 x 256
/// input the plan has 4097^2 entries), split into row blocks scanned in parallel whose
/// column maxima are merged in row order.
pub fn mutual_best_augmented(
    plan: &[f32],
    m: usize,
    n: usize,
    threshold: f64,
) -> Vec<(usize, usize, f64)> {
    use rayon::prelude::*;
    type Best = (f32, usize);
    const BLOCKS: usize = 8;
    let c = n + 1;
    let rows_per_block = m.div_ceil(BLOCKS).max(1);
    let scan = |block: usize| -> (Vec<Best>, Vec<Best>) {
        let rows = block * rows_per_block..((block + 1) * rows_per_block).min(m);
        let mut col_best = vec![(f32::NEG_INFINITY, usize::MAX); n];
        let mut row_best = Vec::with_capacity(rows.len());
        for i in rows {
            let mut best = (f32::NEG_INFINITY, usize::MAX);
            for (j, (&v, cb)) in plan[i * c..i * c + n].iter().zip(&mut col_best).enumerate() {
                if v > best.0 {
                    best = (v, j);
                }
                if v > cb.0 {
                    *cb = (v, i);
                }
            }
            row_best.push(best);
        }
        (row_best, col_best)
    };
    let blocks = m.div_ceil(rows_per_block);
    let scanned: Vec<(Vec<Best>, Vec<Best>)> = (0..blocks).into_par_iter().map(scan).collect();
    // Earlier blocks hold smaller rows: a later block wins a column only with a larger value.
    let mut col_best = vec![(f32::NEG_INFINITY, usize::MAX); n];
    for (_, block_cols) in &scanned {
        for (best, &candidate) in col_best.iter_mut().zip(block_cols) {
            if candidate.0 > best.0 {
                *best = candidate;
            }
        }
    }
    scanned
        .into_iter()
        .flat_map(|(rows, _)| rows)
        .enumerate()
        .filter(|&(i, (v, j))| j < n && f64::from(v) >= threshold && col_best[j].1 == i)
        .map(|(i, (v, j))| (i, j, f64::from(v)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn mutual_check_and_threshold() {
        let plan = [
            0.7, 0.1, 0.0, //
            0.6, 0.05, 0.2, //
            0.0, 0.1, 0.15,
        ];
        let mut o = HardMatchOptions::default();
        let m = from_plan(&plan, 3, 3, &o).unwrap();
        assert_eq!(
            m.iter().map(|m| (m.row, m.col)).collect::<Vec<_>>(),
            vec![(0, 0)]
        );
        o.mutual = false;
        o.threshold = 0.12;
        let m = from_plan(&plan, 3, 3, &o).unwrap();
        assert_eq!(
            m.iter().map(|m| (m.row, m.col)).collect::<Vec<_>>(),
            vec![(0, 0), (1, 0), (2, 2)]
        );
    }

    #[test]
    fn slack_entries_veto_matches() {
        // 2 x 2 core plus slack: row 1's mass sits in its slack entry.
        let plan = [
            0.5, 0.0, 0.1, //
            0.0, 0.3, 0.6, //
            0.0, 0.1, 0.0,
        ];
        let o = HardMatchOptions {
            slack: true,
            ..HardMatchOptions::default()
        };
        let m = from_plan(&plan, 3, 3, &o).unwrap();
        assert_eq!(
            m.iter().map(|m| (m.row, m.col)).collect::<Vec<_>>(),
            vec![(0, 0)]
        );
    }

    #[test]
    fn top_k_keeps_the_most_confident() {
        let scores = [0.1, 0.9, 0.5, 0.2, 0.7, 0.3];
        let m = from_row_argmax(&scores, 3, 2, Some(2)).unwrap();
        assert_eq!(
            m.iter().map(|m| (m.row, m.col)).collect::<Vec<_>>(),
            vec![(0, 1), (2, 0)]
        );
        let all = from_row_argmax(&scores, 3, 2, None).unwrap();
        assert_eq!(all.len(), 3);
        assert_eq!((all[1].row, all[1].col), (1, 0));
    }

    #[test]
    fn bad_input_is_rejected() {
        assert!(matches!(
            from_plan(&[0.0; 3], 2, 2, &HardMatchOptions::default()),
            Err(MatchingError::ShapeMismatch { .. })
        ));
        assert!(matches!(
            from_row_argmax(&[0.0, f64::NAN], 1, 2, None),
            Err(MatchingError::NonFinite { index: 1, .. })
        ));
        assert!(matches!(
            from_plan(
                &[],
                0,
                0,
                &HardMatchOptions {
                    slack: true,
                    ..HardMatchOptions::default()
                }
            ),
            Err(MatchingError::ShapeMismatch { .. })
        ));
    }

    #[test]
    fn mutual_best_equals_the_matching_crates_mutual_hard_matches() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for (m, n) in [(1, 1), (3, 5), (17, 9), (40, 40), (0, 4), (4, 0), (300, 70)] {
            // Augmented plan with a dustbin row and column that must not take part; a few
            // duplicated values exercise the first-index tie rule.
            let mut plan: Vec<f32> = (0..(m + 1) * (n + 1))
                .map(|_| rng.random_range(0.0..1.0f32))
                .collect();
            plan[0] = plan[1.min(n)];
            if m == 300 {
                // Column ties within a row block (rows 5 and 20 of the first 38) and across
                // blocks (rows 6 and 250): the first row wins; a row tie (columns 10 and 20
                // of row 7: the first wins) and a dustbin entry above them all.
                let c = n + 1;
                plan[5 * c + 3] = 2.0;
                plan[20 * c + 3] = 2.0;
                plan[6 * c + 4] = 2.5;
                plan[250 * c + 4] = 2.5;
                plan[7 * c + 10] = 3.0;
                plan[7 * c + 20] = 3.0;
                plan[9 * c + n] = 9.0;
            }
            let inner: Vec<f64> = (0..m)
                .flat_map(|i| (0..n).map(move |j| (i, j)))
                .map(|(i, j)| f64::from(plan[i * (n + 1) + j]))
                .collect();
            for threshold in [0.0, 0.5] {
                let options = HardMatchOptions {
                    threshold,
                    mutual: true,
                    slack: false,
                    top_k: None,
                };
                let mut expected: Vec<(usize, usize)> = from_plan(&inner, m, n, &options)
                    .unwrap()
                    .iter()
                    .map(|h| (h.row, h.col))
                    .collect();
                expected.sort_unstable();
                let got: Vec<(usize, usize)> = mutual_best_augmented(&plan, m, n, threshold)
                    .iter()
                    .map(|&(i, j, _)| (i, j))
                    .collect();
                assert_eq!(got, expected, "{m} x {n}, threshold {threshold}");
            }
        }
    }
}
