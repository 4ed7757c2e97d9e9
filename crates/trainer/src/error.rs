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
    /// No frame pair of a clip gave a pose estimate past the anchor warm-up (every
    /// pair failed): a training step skips the clip instead of training on the cycle loss
    /// alone, and evaluation records the pair as a failure.
    #[error("{method}: every pair failed, {reason}")]
    EveryPairFailed {
        /// The method (the paper's or a baseline).
        method: String,
        /// What was left out on the way, or which stage found no pair.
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
    /// Registration (the test-time path, the bridged kernels, the shared stages) failed.
    #[error(transparent)]
    Register(#[from] anchorreg::RegisterError),
    /// Reading data or writing a file failed.
    #[error(transparent)]
    Rgbd(#[from] anchorreg_rgbd::RgbdError),
    /// A geometry routine (a metric, a synchronization) rejected its input.
    #[error("{op}: {source}")]
    Geometry {
        /// The operation.
        op: String,
        /// The geometry crate's error.
        source: anchorreg_geometry::GeometryError,
    },
}

impl TrainerError {
    /// Wraps a libtorch error with what was being done.
    pub fn torch(context: impl Into<String>) -> impl FnOnce(tch::TchError) -> Self {
        let context = context.into();
        move |source| Self::Torch { context, source }
    }

    /// Wraps a geometry error with the operation that met it.
    pub fn geometry(
        op: impl Into<String>,
    ) -> impl FnOnce(anchorreg_geometry::GeometryError) -> Self {
        let op = op.into();
        move |source| Self::Geometry { op, source }
    }

    /// Whether the error is the method failing on its input (a degenerate kernel input, a
    /// non-finite value) rather than bad data or a broken set-up: a training step skips
    /// such a clip and evaluation records such a pair as a failure.
    pub fn is_method_failure(&self) -> bool {
        use anchorreg::RegisterError as R;
        match self {
            Self::Kernel { .. }
            | Self::NonFinite { .. }
            | Self::Geometry { .. }
            | Self::EveryPairFailed { .. } => true,
            Self::Register(e) => matches!(
                e,
                R::Geometry { .. } | R::Matching { .. } | R::Kernel { .. } | R::NonFinite { .. }
            ),
            _ => false,
        }
    }
}
