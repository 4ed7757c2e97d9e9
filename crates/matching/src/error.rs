//! The error type of the matching crate.

/// Everything that can go wrong in the matching crate, with the offending value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MatchingError {
    /// A score or point that must be finite was NaN or infinite.
    #[error("non-finite value in {what} at index {index}")]
    NonFinite {
        /// Which input held the value.
        what: &'static str,
        /// Flat index of the first offending entry.
        index: usize,
    },
    /// Two inputs whose shapes must agree do not.
    #[error("shape mismatch in {what}: expected {expected}, got {got}")]
    ShapeMismatch {
        /// Which input is wrong.
        what: &'static str,
        /// The expected shape, as text.
        expected: String,
        /// The shape received, as text.
        got: String,
    },
    /// An input that must hold at least one element is empty.
    #[error("empty input: {what}")]
    Empty {
        /// Which input is empty.
        what: &'static str,
    },
    /// A value that must be strictly positive (a marginal entry) is zero or negative.
    #[error("non-positive value {value} in {what} at index {index}")]
    NonPositive {
        /// Which input held the value.
        what: &'static str,
        /// Index of the first offending entry.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// The row and column marginals of a transport problem carry different total mass.
    #[error("marginal masses disagree: rows sum to {rows}, columns to {cols}")]
    MarginalMassMismatch {
        /// Sum of the row marginal.
        rows: f64,
        /// Sum of the column marginal.
        cols: f64,
    },
    /// A parameter (iteration count, tolerance) is out of its valid range.
    #[error("invalid parameter {what} = {value}")]
    InvalidParameter {
        /// Which parameter.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// An iteration produced a non-finite state.
    #[error("{what} became non-finite at iteration {iteration}")]
    Diverged {
        /// Which quantity.
        what: &'static str,
        /// Iteration at which it was detected.
        iteration: usize,
    },
    /// An iterative linear solve did not reach its tolerance.
    #[error("{what} did not converge: relative residual {residual} after {iterations} iterations")]
    SolveFailed {
        /// Which solve.
        what: &'static str,
        /// Iterations performed.
        iterations: usize,
        /// Final relative residual.
        residual: f64,
    },
    /// An index into a point set or grid is out of range.
    #[error("index {index} out of range in {what} (length {len})")]
    IndexOutOfRange {
        /// Which index set.
        what: &'static str,
        /// The offending index.
        index: usize,
        /// The length it indexes into.
        len: usize,
    },
    /// A frame of a multi-matching problem has no points.
    #[error("frame {frame} has no points")]
    EmptyFrame {
        /// Index of the empty frame.
        frame: usize,
    },
    /// The multi-matching universe is larger than any frame (or zero).
    #[error("universe size {universe} invalid: frames have at most {largest_frame} points")]
    InvalidUniverse {
        /// Requested universe size `d`.
        universe: usize,
        /// Points in the largest frame.
        largest_frame: usize,
    },
}
