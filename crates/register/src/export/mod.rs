//! Writing what a registration produced: the files behind the `anchorreg register`
//! command, for any program that registers frames (a user's own frames are read by
//! [`anchorreg_rgbd::user`]).
//!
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
//! use anchorreg::default_model;
//! use anchorreg_rgbd::user::frames::{FrameFiles, load_frame, DEFAULT_DEPTH_UNITS_PER_METRE};
//! use anchorreg_rgbd::user::intrinsics::read_intrinsics;
//! use anchorreg::export::{matches, ply, report::PairReport};
//! use anchorreg::RegistrarConfig;
//!
//! let intrinsics = read_intrinsics(Path::new("camera.json"))?;
//! let load = |color: &str, depth: &str| {
//!     let files = FrameFiles::new(color, depth);
//!     load_frame(&files, &intrinsics, DEFAULT_DEPTH_UNITS_PER_METRE)
//! };
//! let (source, target) = (load("a.png", "a-depth.png")?, load("b.png", "b-depth.png")?);
//! let registrar = default_model::registrar(RegistrarConfig::default())?;
//! let result = registrar.register(&source, &target)?;
//! let t_ij = result.t_ij; // x_target = t_ij * x_source
//! let report = PairReport::new(&result);
//! println!("{}", serde_json::to_string_pretty(&report).unwrap());
//! ply::write_aligned_clouds(Path::new("aligned.ply"), &source, &target, &t_ij, &Default::default())?;
//! matches::write_matches_png(Path::new("matches.png"), &source, &target, &result.correspondences, 100)?;
//! # Ok::<(), anchorreg::RegisterError>(())
//! ```

pub mod matches;
pub mod ply;
pub mod report;
pub mod trajectory;
