//! anchorreg: RGB-D registration with cycle-consistent anchor points.
//!
//! Given two RGB-D frames (colour, depth, intrinsics), [`Registrar::register`] estimates
//! the relative pose `T_ij` (mapping source-camera points into the target camera) and
//! dense correspondences with a trained network; [`default_model`] embeds the project's
//! default model, so no file is needed. The data flow follows the modules:
//!
//! frames ([`anchorreg_rgbd`]) -> features ([`anchorreg_network`]) -> coarse matching
//! ([`registrar`]'s `coarse`) -> anchors ([`pipeline::anchors`]) -> fine matching
//! (`fine`, [`pipeline::inner`]) -> poses (`pose`) -> synchronization (`sequence`).
//!
//! - [`registrar`]: the test-time path, one module per stage;
//! - [`pipeline`]: the stages the training-time forward pass shares with test time (the
//!   clip as tensors and point grids, the anchors, the inner iteration);
//! - [`bridge`] and [`kernels`]: the hand-written kernels of the geometry and matching
//!   crates as operations of libtorch's autograd graph;
//! - [`refine`]: the optional dense refinement on both depth maps (beyond the paper);
//! - [`export`]: the JSON report, the aligned-cloud PLY, the matches PNG and the TUM
//!   trajectory.
//!
//! ```
//! use anchorreg::{Registrar, RegistrarConfig};
//! use anchorreg_network::{FeatureNetwork, NetworkConfig};
//! use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence};
//! # let settings = RenderSettings::square(64)?;
//! # let scene = SyntheticSequence::generate(1, 12, &settings, &SequenceConfig::for_image(64, 64), None)?;
//! # let (source, target) = (scene.frame(0)?, scene.frame(10)?);
//! // An untrained network here; `anchorreg::default_model::registrar` loads the default.
//! let net = FeatureNetwork::with_seed(&NetworkConfig::default(), tch::Device::Cpu, 0)?;
//! let config = RegistrarConfig { image_size: 64, ..RegistrarConfig::default() };
//! let registration = Registrar::new(net, config).register(&source, &target)?;
//! let t_ij = registration.t_ij; // x_target = t_ij * x_source
//! assert!(t_ij.translation.norm().is_finite());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod bridge;
pub mod default_model;
pub mod error;
pub mod export;
pub mod kernels;
pub mod pipeline;
pub mod refine;
pub mod registrar;

pub use error::RegisterError;
pub use registrar::{
    Correspondence, FrameFeatures, Registrar, RegistrarConfig, Registration, RegistrationStatus,
    RegistrationTimes,
};

/// The README's Rust examples, compiled and run as doc tests of this crate.
#[cfg(doctest)]
#[doc = include_str!("../../../README.md")]
pub struct ReadmeExamples;
