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
    /// An image does not have the size its dataset layout requires (colour and depth of
    /// one frame differ, or a frame differs from the sequence's camera).
    #[error("size mismatch in {path}: expected {expected:?}, found {found:?} (width, height)")]
    SizeMismatch {
        /// The file.
        path: PathBuf,
        /// The required `(width, height)`.
        expected: (u32, u32),
        /// The `(width, height)` found.
        found: (u32, u32),
    },
    /// A dataset directory holds no usable frames.
    #[error("empty sequence: {path}")]
    EmptySequence {
        /// The directory.
        path: PathBuf,
    },
    /// A camera intrinsics file is malformed or holds unusable values (NaN, non-positive
    /// focal length, skew, a principal point outside the image, a size that differs from
    /// the images).
    #[error("bad intrinsics in {path}: {reason}")]
    Intrinsics {
        /// The intrinsics file (empty for values given in code).
        path: PathBuf,
        /// What is wrong, naming the value.
        reason: String,
    },
    /// A depth image has no valid pixel (every value is 0, 65535 or beyond the range).
    #[error("depth image {path} has no valid pixel")]
    EmptyDepth {
        /// The depth file.
        path: PathBuf,
    },
    /// A frame index outside the sequence.
    #[error("frame {index} out of range: {dataset} has {len} frames (0..{len})")]
    FrameOutOfRange {
        /// The index asked for.
        index: usize,
        /// Number of frames.
        len: usize,
        /// The dataset directory.
        dataset: PathBuf,
    },
    /// A directory holds no sequence of a known layout, itself or in its subdirectories.
    #[error("no 3DMatch, ScanNet or TUM sequence found in {path} or its subdirectories")]
    NoSequence {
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
    /// An image or manifest could not be encoded for writing.
    #[error("cannot encode {path}: {reason}")]
    Encode {
        /// The file being written.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
    /// An argument is out of its valid range.
    #[error("invalid argument: {reason}")]
    InvalidArgument {
        /// What is wrong.
        reason: String,
    },
}
