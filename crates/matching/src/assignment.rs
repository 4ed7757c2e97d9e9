//! Linear assignment: the rectangular shortest-augmenting-path solver of the
//! Jonker-Volgenant family, minimizing or maximizing, with optional partial assignment.
//!
//! Given a score matrix `C` of `n x m` (row-major), a full assignment picks `min(n, m)`
//! pairs `(i, sigma(i))`, no row and no column twice, optimizing `sum_i C[i, sigma(i)]`.
//!
//! With a threshold `tau` the assignment is *partial*: a row may stay unassigned, and the
//! solver optimizes
//!
//! ```text
//! minimize   sum_{assigned i} C[i, sigma(i)] + tau * #unassigned rows     (Minimize)
//! maximize   sum_{assigned i} C[i, sigma(i)] + tau * #unassigned rows     (Maximize)
//! ```
//!
//! so no pair worse than `tau` is ever kept. It is solved exactly by appending one dummy
//! column per row of value `tau` (the row's "stay unassigned" option).
//!
//! The solver is the O(n^2 m) shortest augmenting path method with dual potentials
//! (Jonker & Volgenant 1987, in the Dijkstra-like form without the initial column
//! reduction heuristics): every row is inserted by one shortest augmenting path in the
//! reduced costs `c_ij - u_i - v_j >= 0`, which keeps the partial solution optimal.

use crate::MatchingError;

/// Whether the assignment minimizes a cost or maximizes a score.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Objective {
    /// Minimize the sum of the selected entries (costs).
    Minimize,
    /// Maximize the sum of the selected entries (scores).
    Maximize,
}

/// Options of [`solve`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AssignmentOptions {
    /// Minimize costs or maximize scores.
    pub objective: Objective,
    /// Partial assignment: a pair is only kept when it beats this value (a score below it
    /// under [`Objective::Maximize`], a cost above it under [`Objective::Minimize`], leaves
    /// the row unassigned). `None` asks for a full assignment of `min(n, m)` pairs.
    pub threshold: Option<f64>,
}

impl AssignmentOptions {
    /// Full assignment maximizing the total score.
    pub fn maximize() -> Self {
        Self {
            objective: Objective::Maximize,
            threshold: None,
        }
    }

    /// Full assignment minimizing the total cost.
    pub fn minimize() -> Self {
        Self {
            objective: Objective::Minimize,
            threshold: None,
        }
    }

    /// The same options with a partial-assignment threshold.
    pub fn with_threshold(mut self, threshold: f64) -> Self {
        self.threshold = Some(threshold);
        self
    }
}

/// The result of [`solve`]: the matched pairs in both directions and their total.
#[derive(Debug, Clone, PartialEq)]
pub struct Assignment {
    /// For each row, its column, or `None` when unassigned.
    pub row_to_col: Vec<Option<usize>>,
    /// For each column, its row, or `None` when unassigned.
    pub col_to_row: Vec<Option<usize>>,
    /// Sum of the matrix entries of the assigned pairs (dummy options not included).
    pub total: f64,
}

impl Assignment {
    /// The assigned pairs `(row, col)`, ordered by row.
    pub fn pairs(&self) -> Vec<(usize, usize)> {
        self.row_to_col
            .iter()
            .enumerate()
            .filter_map(|(i, c)| c.map(|c| (i, c)))
            .collect()
    }

    /// Number of assigned pairs.
    pub fn len(&self) -> usize {
        self.row_to_col.iter().filter(|c| c.is_some()).count()
    }

    /// Whether no pair is assigned.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Solves the linear assignment problem on the row-major `rows x cols` matrix `scores`.
///
/// Returns an empty assignment when either dimension is zero.
///
/// # Errors
/// [`MatchingError::ShapeMismatch`] when `scores.len() != rows * cols`,
/// [`MatchingError::NonFinite`] for a NaN or infinite entry or threshold.
///
/// # Example
/// ```
/// use anchorreg_matching::assignment::{solve, AssignmentOptions};
/// let scores = [0.9, 0.1, 0.8,
///               0.7, 0.2, 0.1];
/// let a = solve(&scores, 2, 3, AssignmentOptions::maximize()).unwrap();
/// assert_eq!(a.pairs(), vec![(0, 2), (1, 0)]);
/// approx::assert_relative_eq!(a.total, 1.5);
/// ```
pub fn solve(
    scores: &[f64],
    rows: usize,
    cols: usize,
    options: AssignmentOptions,
) -> Result<Assignment, MatchingError> {
    if scores.len() != rows * cols {
        return Err(MatchingError::ShapeMismatch {
            what: "assignment scores",
            expected: format!("{rows} x {cols} = {}", rows * cols),
            got: format!("{}", scores.len()),
        });
    }
    if let Some(index) = scores.iter().position(|s| !s.is_finite()) {
        return Err(MatchingError::NonFinite {
            what: "assignment scores",
            index,
        });
    }
    if let Some(t) = options.threshold
        && !t.is_finite()
    {
        return Err(MatchingError::NonFinite {
            what: "assignment threshold",
            index: 0,
        });
    }
    let mut result = Assignment {
        row_to_col: vec![None; rows],
        col_to_row: vec![None; cols],
        total: 0.0,
    };
    if rows == 0 || cols == 0 {
        return Ok(result);
    }
    let sign = match options.objective {
        Objective::Minimize => 1.0,
        Objective::Maximize => -1.0,
    };
    // The solver wants n <= m; solve the transpose otherwise.
    let transpose = rows > cols;
    let (n, m) = if transpose {
        (cols, rows)
    } else {
        (rows, cols)
    };
    let cost = |i: usize, j: usize| -> f64 {
        let v = if transpose {
            scores[j * cols + i]
        } else {
            scores[i * cols + j]
        };
        sign * v
    };
    let row_of_col = match options.threshold {
        None => shortest_augmenting_path(n, m, cost),
        Some(t) => {
            // One dummy column per (solver) row: staying unassigned costs `sign * t`.
            let dummy = sign * t;
            let mut r =
                shortest_augmenting_path(n, m + n, |i, j| if j < m { cost(i, j) } else { dummy });
            r.truncate(m);
            r
        }
    };
    for (j, i) in row_of_col.into_iter().enumerate() {
        let Some(i) = i else { continue };
        let (r, c) = if transpose { (j, i) } else { (i, j) };
        result.row_to_col[r] = Some(c);
        result.col_to_row[c] = Some(r);
        result.total += scores[r * cols + c];
    }
    Ok(result)
}

/// Minimum-cost assignment of all `n` rows into `m >= n` columns; returns, per column,
/// its row. Costs must be finite.
///
/// Dual potentials `u` (rows) and `v` (columns) keep reduced costs non-negative; each row
/// is added by a Dijkstra search over columns (`min_slack`, `way` record the tree) and
/// the augmenting path is flipped.
fn shortest_augmenting_path(
    n: usize,
    m: usize,
    cost: impl Fn(usize, usize) -> f64,
) -> Vec<Option<usize>> {
    // Index 0 of the column arrays is the virtual root column (1-based columns).
    let mut u = vec![0.0f64; n + 1];
    let mut v = vec![0.0f64; m + 1];
    let mut row_of = vec![0usize; m + 1]; // 0 = free, else row + 1
    let mut way = vec![0usize; m + 1];
    let mut min_slack = vec![f64::INFINITY; m + 1];
    let mut used = vec![false; m + 1];
    for i in 1..=n {
        row_of[0] = i;
        let mut j0 = 0usize;
        min_slack.fill(f64::INFINITY);
        used.fill(false);
        loop {
            used[j0] = true;
            let i0 = row_of[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0usize;
            for j in 1..=m {
                if used[j] {
                    continue;
                }
                let reduced = cost(i0 - 1, j - 1) - u[i0] - v[j];
                if reduced < min_slack[j] {
                    min_slack[j] = reduced;
                    way[j] = j0;
                }
                if min_slack[j] < delta {
                    delta = min_slack[j];
                    j1 = j;
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[row_of[j]] += delta;
                    v[j] -= delta;
                } else {
                    min_slack[j] -= delta;
                }
            }
            j0 = j1;
            if row_of[j0] == 0 {
                break;
            }
        }
        // Flip the augmenting path back to the root.
        loop {
            let j1 = way[j0];
            row_of[j0] = row_of[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    row_of[1..]
        .iter()
        .map(|&r| if r == 0 { None } else { Some(r - 1) })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Best value over all partial injections rows -> cols (brute force), where an
    /// unassigned row contributes `skip` (None: every row must be assigned if possible).
    fn brute_force(s: &[f64], rows: usize, cols: usize, maximize: bool, skip: Option<f64>) -> f64 {
        fn rec(
            s: &[f64],
            rows: usize,
            cols: usize,
            i: usize,
            used: &mut Vec<bool>,
            assigned: usize,
            maximize: bool,
            skip: Option<f64>,
        ) -> Option<f64> {
            if i == rows {
                // Full assignment must use min(rows, cols) pairs.
                if skip.is_none() && assigned < rows.min(cols) {
                    return None;
                }
                return Some(0.0);
            }
            let better = |a: Option<f64>, b: Option<f64>| match (a, b) {
                (None, x) | (x, None) => x,
                (Some(a), Some(b)) => Some(if maximize { a.max(b) } else { a.min(b) }),
            };
            let mut best = None;
            for j in 0..cols {
                if !used[j] {
                    used[j] = true;
                    let r = rec(s, rows, cols, i + 1, used, assigned + 1, maximize, skip);
                    used[j] = false;
                    best = better(best, r.map(|r| r + s[i * cols + j]));
                }
            }
            let r = rec(s, rows, cols, i + 1, used, assigned, maximize, skip);
            best = better(best, r.map(|r| r + skip.unwrap_or(0.0)));
            best
        }
        rec(s, rows, cols, 0, &mut vec![false; cols], 0, maximize, skip).unwrap()
    }

    fn check_valid(a: &Assignment, s: &[f64], rows: usize, cols: usize) {
        let mut total = 0.0;
        for (i, c) in a.row_to_col.iter().enumerate() {
            if let Some(c) = *c {
                assert_eq!(a.col_to_row[c], Some(i));
                total += s[i * cols + c];
            }
        }
        for (j, r) in a.col_to_row.iter().enumerate() {
            if let Some(r) = *r {
                assert_eq!(a.row_to_col[r], Some(j));
            }
        }
        assert_relative_eq!(total, a.total, epsilon = 1e-9);
        assert!(a.len() <= rows.min(cols));
    }

    #[test]
    fn full_assignment_matches_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200 {
            let rows = rng.random_range(1..=5);
            let cols = rng.random_range(1..=5);
            let s: Vec<f64> = (0..rows * cols)
                .map(|_| rng.random_range(-3.0..3.0))
                .collect();
            for maximize in [false, true] {
                let opts = if maximize {
                    AssignmentOptions::maximize()
                } else {
                    AssignmentOptions::minimize()
                };
                let a = solve(&s, rows, cols, opts).unwrap();
                check_valid(&a, &s, rows, cols);
                assert_eq!(a.len(), rows.min(cols));
                let best = brute_force(&s, rows, cols, maximize, None);
                assert_relative_eq!(a.total, best, epsilon = 1e-9);
            }
        }
    }

    #[test]
    fn partial_assignment_matches_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..200 {
            let rows = rng.random_range(1..=5);
            let cols = rng.random_range(1..=5);
            let s: Vec<f64> = (0..rows * cols)
                .map(|_| rng.random_range(0.0..1.0))
                .collect();
            let tau = rng.random_range(0.2..0.8);
            for maximize in [false, true] {
                let base = if maximize {
                    AssignmentOptions::maximize()
                } else {
                    AssignmentOptions::minimize()
                };
                let a = solve(&s, rows, cols, base.with_threshold(tau)).unwrap();
                check_valid(&a, &s, rows, cols);
                let unassigned = (rows - a.len()) as f64;
                let best = brute_force(&s, rows, cols, maximize, Some(tau));
                assert_relative_eq!(a.total + tau * unassigned, best, epsilon = 1e-9);
                // No kept pair is worse than the threshold.
                for (i, j) in a.pairs() {
                    let v = s[i * cols + j];
                    assert!(if maximize { v >= tau } else { v <= tau });
                }
            }
        }
    }

    #[test]
    fn identity_is_found_on_permuted_diagonal() {
        let n = 50;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut perm: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            perm.swap(i, rng.random_range(0..=i));
        }
        let mut s = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                s[i * n + j] = rng.random_range(0.0..0.5);
            }
            s[i * n + perm[i]] = 1.0;
        }
        let a = solve(&s, n, n, AssignmentOptions::maximize()).unwrap();
        for i in 0..n {
            assert_eq!(a.row_to_col[i], Some(perm[i]));
        }
    }

    #[test]
    fn threshold_above_everything_assigns_nothing() {
        let s = [0.1, 0.2, 0.3, 0.4];
        let a = solve(&s, 2, 2, AssignmentOptions::maximize().with_threshold(0.5)).unwrap();
        assert!(a.is_empty());
        assert_eq!(a.total, 0.0);
    }

    #[test]
    fn empty_dimensions_give_empty_assignment() {
        let a = solve(&[], 0, 4, AssignmentOptions::minimize()).unwrap();
        assert_eq!(a.col_to_row, vec![None; 4]);
        let a = solve(&[], 3, 0, AssignmentOptions::minimize()).unwrap();
        assert_eq!(a.row_to_col, vec![None; 3]);
    }

    #[test]
    fn bad_input_is_rejected() {
        assert!(matches!(
            solve(&[1.0, 2.0], 2, 2, AssignmentOptions::minimize()),
            Err(MatchingError::ShapeMismatch { .. })
        ));
        assert_eq!(
            solve(&[1.0, f64::NAN], 1, 2, AssignmentOptions::minimize()),
            Err(MatchingError::NonFinite {
                what: "assignment scores",
                index: 1
            })
        );
        assert!(matches!(
            solve(
                &[1.0],
                1,
                1,
                AssignmentOptions::minimize().with_threshold(f64::INFINITY)
            ),
            Err(MatchingError::NonFinite { .. })
        ));
    }
}
