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
}
