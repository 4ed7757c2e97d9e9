//! The error type of the registration crate.

use std::path::PathBuf;

use anchorreg_geometry::GeometryError;
use anchorreg_matching::MatchingError;

/// Everything that can go wrong while registering frames or writing what a registration
/// produced, with context. Errors of the lower crates are kept whole (`source()`).
#[derive(Debug, thiserror::Error)]
pub enum RegisterError {
    /// A libtorch call failed.
    #[error("libtorch error in {context}: {source}")]
    Torch {
        /// What was being done.
        context: String,
        /// The libtorch error.
        source: tch::TchError,
    },
    /// A geometry kernel (Kabsch, synchronization, a pose) rejected its input.
    #[error("{op}: {source}")]
    Geometry {
        /// The operation.
        op: String,
        /// The geometry crate's error.
        source: GeometryError,
    },
    /// A matching kernel (Sinkhorn, spatial coherence, scores) rejected its input.
    #[error("{op}: {source}")]
    Matching {
        /// The operation.
        op: String,
        /// The matching crate's error.
        source: MatchingError,
    },
    /// A bridged kernel was used out of order (a backward before its forward, ...).
    #[error("kernel {op} misused: {reason}")]
    Kernel {
        /// The bridged operation.
        op: String,
        /// What is wrong.
        reason: String,
    },
    /// Shapes that must agree do not.
    #[error("shape mismatch in {what}: expected {expected:?}, got {got:?}")]
    Shape {
        /// Which tensor.
        what: String,
        /// The expected shape.
        expected: Vec<i64>,
        /// The shape received.
        got: Vec<i64>,
    },
    /// A setting is out of range.
    #[error("invalid configuration: {reason}")]
    Config {
        /// What is wrong, naming the setting.
        reason: String,
    },
    /// A file could not be read or written.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Input data cannot be used (too few frames, no valid depth, ...).
    #[error("unusable data: {reason}")]
    Data {
        /// What is wrong, naming the frame.
        reason: String,
    },
    /// A value is NaN or infinite.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which value.
        what: String,
    },
    /// An output file could not be encoded.
    #[error("cannot encode {path}: {reason}")]
    Encode {
        /// The file being written.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
    /// A network call failed.
    #[error("network: {0}")]
    Network(#[from] anchorreg_network::NetworkError),
    /// Reading frames or writing files failed.
    #[error(transparent)]
    Rgbd(#[from] anchorreg_rgbd::RgbdError),
}

impl RegisterError {
    /// Wraps a libtorch error with what was being done.
    pub fn torch(context: impl Into<String>) -> impl FnOnce(tch::TchError) -> Self {
        let context = context.into();
        move |source| Self::Torch { context, source }
    }

    /// Wraps a geometry error with the operation that met it.
    pub fn geometry(op: impl Into<String>) -> impl FnOnce(GeometryError) -> Self {
        let op = op.into();
        move |source| Self::Geometry { op, source }
    }

    /// Wraps a matching error with the operation that met it.
    pub fn matching(op: impl Into<String>) -> impl FnOnce(MatchingError) -> Self {
        let op = op.into();
        move |source| Self::Matching { op, source }
    }
}
