//! The learned parts of anchorreg over libtorch (through `tch`): the ResNet-18 feature
//! backbone, the anchor-aware attention with its anchor point distance embedding, the
//! descriptor heads, the GRU pose block and the learned scalars of the method, with
//! checkpoints and the import of torchvision ResNet-18 weights.
//!
//! Entry point: [`FeatureNetwork`]. Everything runs on the CPU by default and on CUDA when
//! libtorch sees a GPU ([`default_device`]), with the same code.
//!
//! Tensor layouts: images `[N, 3, H, W]` (RGB in `[0, 1]`, `H` and `W` multiples of 4; `N`
//! frames of a clip), feature maps `[N, C, h, w]`, token sets `[B, L, C]`. Points and anchors
//! are in each frame's camera coordinates, metres.
//!
//! ```
//! use anchorreg_network::{AnchorGeometry, FeatureNetwork, NetworkConfig};
//! use tch::{Device, Kind, Tensor};
//!
//! let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 0)?;
//! let images = Tensor::rand([2, 3, 32, 32], (Kind::Float, Device::Cpu));
//! // Points on the 16x16 half-resolution grid and 4 anchors per frame, camera coordinates.
//! let points = Tensor::rand([2, 3, 16, 16], (Kind::Float, Device::Cpu)) + 1.0;
//! let anchors = Tensor::rand([2, 4, 3], (Kind::Float, Device::Cpu)) + 1.0;
//! let geometry = AnchorGeometry { points: &points, point_valid: None, anchors: &anchors, anchor_valid: None };
//! let out = tch::no_grad(|| net.forward_t(&images, Some(&geometry), false))?;
//! assert_eq!(out.backbone.features.size(), [2, 128, 8, 8]); // F_i at 1/4
//! assert_eq!(out.fine.size(), [2, 128, 16, 16]); // Z_i at 1/2
//! # Ok::<(), anchorreg_network::NetworkError>(())
//! ```

pub mod attention;
pub mod backbone;
pub mod checkpoint;
pub mod config;
pub mod device;
mod distance_rows;
pub mod embedding;
pub mod error;
pub mod gru;
mod host_coarse;
mod host_fine;
mod key_sums;
pub mod model;
pub mod scalars;
mod sparse;
mod tensor_util;

pub use attention::AnchorAttention;
pub use backbone::{BackboneFeatures, ResNetStem};
pub use checkpoint::{BackboneInit, CheckpointMetadata, Initialization};
pub use config::{
    AttentionConfig, AttentionMode, BackboneConfig, NetworkConfig, PoseGruConfig, ProjectionConfig,
    ScalarsConfig,
};
pub use device::{DevicePreference, default_device};
pub use embedding::AnchorGeometry;
pub use error::{NetworkError, Result};
pub use gru::{POSE_INPUT_DIM, PoseGru, PoseObservation, PoseUpdate};
pub use model::{FeatureNetwork, NetworkOutput, WindowFeatures};
pub use scalars::{LearnedScalars, ScalarValues};
