//! The error type of the RGB-D crate.

use std::path::PathBuf;

/// Everything that can go wrong reading or preparing RGB-D data; each variant names the
/// file or value at fault.
#[derive(Debug, thiserror::Error)]
pub enum RgbdError {
    /// A file could not be read or written.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// An image could not be decoded or has the wrong pixel format.
    #[error("bad image {path}: {reason}")]
    BadImage {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A text file (pose, intrinsics, index) is malformed.
    #[error("cannot parse {path}, line {line}: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A dataset directory holds no usable frames.
    #[error("empty sequence: {path}")]
    EmptySequence {
        /// The directory.
        path: PathBuf,
    },
    /// Geometry rejected a value (pose, intrinsics).
    #[error("{context}: {source}")]
    Geometry {
        /// Where the value came from.
        context: String,
        /// The geometry error.
        source: anchorreg_geometry::GeometryError,
    },
    /// An argument is out of its valid range.
    #[error("invalid argument: {reason}")]
    InvalidArgument {
        /// What is wrong.
        reason: String,
    },
}
