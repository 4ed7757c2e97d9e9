//! The error type of the trainer crate.

/// Everything that can go wrong in the trainer, with context.
#[derive(Debug, thiserror::Error)]
pub enum TrainerError {
    /// A libtorch call failed.
    #[error("libtorch error in {context}: {source}")]
    Torch {
        /// What was being done.
        context: String,
        /// The libtorch error.
        source: tch::TchError,
    },
    /// A hand-written kernel rejected its input.
    #[error("kernel {op} failed: {reason}")]
    Kernel {
        /// The bridged operation.
        op: String,
        /// Its error, as text.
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
    /// A configuration value is out of range or a config file is malformed.
    #[error("invalid configuration: {reason}")]
    Config {
        /// What is wrong, naming the field or file.
        reason: String,
    },
    /// A file could not be read or written.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Input data cannot be used (too few frames, no valid depth, ...).
    #[error("unusable data: {reason}")]
    Data {
        /// What is wrong, naming the frame.
        reason: String,
    },
    /// A network call failed.
    #[error("network: {0}")]
    Network(#[from] anchorreg_network::NetworkError),
    /// A training mode needs ground-truth poses the clip does not have.
    #[error("{method} needs ground-truth poses for every frame of the clip")]
    GroundTruthRequired {
        /// The training mode, as written in the configuration.
        method: String,
    },
    /// A loss or gradient is NaN or infinite.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which value.
        what: String,
    },
    /// An input image cannot be used: corrupt, not the expected pixel format (e.g. depth
    /// that is not single-channel 16-bit), or a size that does not match.
    #[error("bad image {path}: {reason}")]
    BadImage {
        /// The image file.
        path: std::path::PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A camera intrinsics file is malformed or holds unusable values (NaN, non-positive
    /// focal length, a size that differs from the images).
    #[error("bad intrinsics in {path}: {reason}")]
    Intrinsics {
        /// The intrinsics file.
        path: std::path::PathBuf,
        /// What is wrong, naming the value.
        reason: String,
    },
    /// A depth image has no valid pixel (every value is 0, 65535 or beyond the range).
    #[error("depth image {path} has no valid pixel")]
    EmptyDepth {
        /// The depth file (or the frame's name).
        path: std::path::PathBuf,
    },
    /// A frame index outside the sequence.
    #[error("frame {index} out of range: {dataset} has {len} frames (0..{len})")]
    FrameOutOfRange {
        /// The index asked for.
        index: usize,
        /// Number of frames.
        len: usize,
        /// The dataset directory.
        dataset: std::path::PathBuf,
    },
    /// An output file could not be encoded.
    #[error("cannot encode {path}: {reason}")]
    Encode {
        /// The file being written.
        path: std::path::PathBuf,
        /// What failed.
        reason: String,
    },
}

impl TrainerError {
    /// Wraps a libtorch error with what was being done.
    pub fn torch(context: impl Into<String>) -> impl FnOnce(tch::TchError) -> Self {
        let context = context.into();
        move |source| Self::Torch { context, source }
    }
}
