//! The error type of the network crate.

use std::path::PathBuf;

/// Everything that can go wrong in the network crate, with the offending value, tensor or file.
#[derive(Debug, thiserror::Error)]
pub enum NetworkError {
    /// A configuration value outside its valid range.
    #[error("invalid network configuration: {field} = {value}: {reason}")]
    InvalidConfig {
        /// Dotted path of the field, e.g. `attention.embedding_dim`.
        field: &'static str,
        /// The offending value, as text.
        value: String,
        /// What the value must satisfy.
        reason: &'static str,
    },
    /// An input tensor whose shape (or kind) does not fit the operation.
    #[error("input `{name}` has shape {found:?}, expected {expected}")]
    InputShape {
        /// Which input.
        name: &'static str,
        /// Its shape.
        found: Vec<i64>,
        /// The expected shape, as text.
        expected: String,
    },
    /// An input tensor whose values violate a precondition (NaN, negative weight, pixel outside
    /// the map, a frame without any valid anchor).
    #[error("input `{name}` is invalid: {reason}")]
    InputValue {
        /// Which input.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A weight file holds a tensor whose shape differs from the network's variable.
    #[error("tensor `{tensor}` in {}: shape {found:?}, the network expects {expected:?}", file.display())]
    TensorShapeMismatch {
        /// Variable name, e.g. `backbone.layer1.0.conv1.weight`.
        tensor: String,
        /// The weight file.
        file: PathBuf,
        /// The network variable's shape.
        expected: Vec<i64>,
        /// The stored tensor's shape.
        found: Vec<i64>,
    },
    /// A weight file lacks a tensor the network needs.
    #[error("tensor `{tensor}` is missing from {}", file.display())]
    MissingTensor {
        /// Name looked up in the file.
        tensor: String,
        /// The weight file.
        file: PathBuf,
    },
    /// A checkpoint holds a tensor that is no variable of the network.
    #[error("tensor `{tensor}` in {} is not a variable of this network", file.display())]
    UnexpectedTensor {
        /// The stored tensor's name.
        tensor: String,
        /// The checkpoint file.
        file: PathBuf,
    },
    /// A checkpoint written for a different network configuration.
    #[error(
        "checkpoint {} has `{field}` = {found}, this network has {expected}",
        file.display()
    )]
    ConfigMismatch {
        /// Dotted path of the first differing configuration field.
        field: String,
        /// The value in this network's configuration.
        expected: String,
        /// The value recorded in the checkpoint.
        found: String,
        /// The checkpoint's metadata file.
        file: PathBuf,
    },
    /// Safetensors data that cannot be parsed: truncated, a malformed header, offsets that
    /// do not match the buffer.
    #[error("malformed safetensors data in {}: {source}", file.display())]
    Safetensors {
        /// The weight file, or a label such as `<in-memory checkpoint>` for bytes in memory.
        file: PathBuf,
        /// The underlying error.
        #[source]
        source: safetensors::SafeTensorError,
    },
    /// A stored tensor of an element type the loader does not convert.
    #[error("tensor `{tensor}` in {} has unsupported dtype {dtype}", file.display())]
    UnsupportedDtype {
        /// The stored tensor's name.
        tensor: String,
        /// The weight file, or a label for bytes in memory.
        file: PathBuf,
        /// The stored element type, e.g. `F16`.
        dtype: String,
    },
    /// A checkpoint path that does not end in `.safetensors`.
    #[error("checkpoint path {} must end in `.safetensors`", path.display())]
    CheckpointExtension {
        /// The path given.
        path: PathBuf,
    },
    /// Reading or writing a file failed.
    #[error("i/o error on {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A checkpoint metadata file that is not valid JSON of the expected layout.
    #[error("malformed checkpoint metadata {}: {source}", path.display())]
    Metadata {
        /// The metadata file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: serde_json::Error,
    },
    /// A device name that is none of `auto`, `cpu`, `cuda`, `cuda:N`.
    #[error("unknown device {text:?}: expected auto, cpu, cuda or cuda:N")]
    InvalidDevice {
        /// The text given.
        text: String,
    },
    /// A CUDA device was requested but libtorch sees none (or not that many).
    #[error("CUDA device {index} requested, libtorch sees {available} CUDA device(s)")]
    DeviceUnavailable {
        /// The requested device index.
        index: usize,
        /// How many CUDA devices libtorch reports.
        available: usize,
    },
    /// libtorch reported an error.
    #[error("libtorch failed while {context}: {source}")]
    Torch {
        /// What the crate was doing.
        context: String,
        /// The underlying error.
        #[source]
        source: tch::TchError,
    },
}

impl NetworkError {
    /// Wraps a libtorch error with what the crate was doing.
    pub(crate) fn torch(context: impl Into<String>) -> impl FnOnce(tch::TchError) -> Self {
        let context = context.into();
        move |source| Self::Torch { context, source }
    }
}

/// The crate's result type.
pub type Result<T, E = NetworkError> = std::result::Result<T, E>;
