//! Reading a user's own files, as opposed to a published dataset layout: camera
//! intrinsics files in the forms people have at hand ([`intrinsics`]: JSON, Open3D's
//! `PinholeCameraIntrinsic` JSON, `fx fy cx cy` text or a 3x3 `K`) and a frame given as a
//! colour image plus a 16-bit depth PNG ([`frames`]), each checked against the other and
//! with errors that name the file and the value. Opening a dataset directory of any
//! layout is [`crate::loaders::discover`].

pub mod frames;
pub mod intrinsics;

pub use frames::{DEFAULT_DEPTH_UNITS_PER_METRE, FrameFiles, load_frame, load_sequence_frame};
pub use intrinsics::{CameraIntrinsics, parse_intrinsics, read_intrinsics};
