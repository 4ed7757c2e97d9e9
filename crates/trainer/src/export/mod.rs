//! Reading a user's own frames and writing what a registration produced: the files behind
//! the `anchorreg register` command, for any program that registers frames.
//!
//! - [`intrinsics`]: a camera file, JSON `{fx, fy, cx, cy, width, height}` or text (one
//!   line `fx fy cx cy`, or three lines of the 3x3 `K`);
//! - [`frames`]: a colour image and a 16-bit depth PNG into an [`anchorreg_rgbd::RgbdFrame`];
//! - [`report`]: the JSON record of one registration (pose as matrix, quaternion and
//!   translation, confidence, inliers, time per stage);
//! - [`ply`]: both clouds, coloured, aligned into the target camera, in one PLY file;
//! - [`matches`]: the two colour images side by side with the strongest correspondences;
//! - [`trajectory`]: a sequence registered frame by frame, and its TUM trajectory file.
//!
//! Every relative pose here is `T_ij`, mapping source-camera (`i`) points into the target
//! camera (`j`): `x_target = T_ij x_source`. Every file is written atomically (a temporary
//! file in the same directory, then a rename).
//!
//! Registering two frames from files with the embedded default model, and writing the
//! report, the aligned clouds and the matches:
//!
//! ```no_run
//! use std::path::Path;
//! use anchorreg_trainer::default_model;
//! use anchorreg_trainer::export::frames::{FrameFiles, load_frame, DEFAULT_DEPTH_UNITS_PER_METRE};
//! use anchorreg_trainer::export::intrinsics::read_intrinsics;
//! use anchorreg_trainer::export::{matches, ply, report::PairReport};
//! use anchorreg_trainer::register::RegistrarConfig;
//!
//! let intrinsics = read_intrinsics(Path::new("camera.json"))?;
//! let load = |color: &str, depth: &str| {
//!     let files = FrameFiles::new(color, depth);
//!     load_frame(&files, &intrinsics, DEFAULT_DEPTH_UNITS_PER_METRE)
//! };
//! let (source, target) = (load("a.png", "a-depth.png")?, load("b.png", "b-depth.png")?);
//! let registrar = default_model::registrar(RegistrarConfig::default())?;
//! let result = registrar.register(&source, &target)?;
//! let t_ij = result.t_ij.to_se3()?; // x_target = t_ij * x_source
//! let report = PairReport::new(&result, &t_ij);
//! println!("{}", serde_json::to_string_pretty(&report).unwrap());
//! ply::write_aligned_clouds(Path::new("aligned.ply"), &source, &target, &t_ij, &Default::default())?;
//! matches::write_matches_png(Path::new("matches.png"), &source, &target, &result.correspondences, 100)?;
//! # Ok::<(), anchorreg_trainer::TrainerError>(())
//! ```

pub mod frames;
pub mod intrinsics;
pub mod matches;
pub mod ply;
pub mod report;
pub mod trajectory;

use std::path::Path;

use anchorreg_rgbd::RgbdError;

use crate::TrainerError;

/// Writes `bytes` to `path` atomically (a temporary file in the same directory, then a
/// rename), naming `path` on failure.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TrainerError> {
    anchorreg_rgbd::writer::write_atomic(path, bytes).map_err(|e| match e {
        RgbdError::Io { path, source } => TrainerError::Io { path, source },
        other => TrainerError::Encode {
            path: path.to_path_buf(),
            reason: other.to_string(),
        },
    })
}
