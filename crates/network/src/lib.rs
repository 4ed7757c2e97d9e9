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

pub mod attention;
pub mod backbone;
pub mod checkpoint;
pub mod config;
pub mod device;
pub mod embedding;
pub mod error;
pub mod gru;
pub mod model;
pub mod scalars;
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
