//! RGB-D data for anchorreg: frame and clip types, readers of the 3DMatch/SUN3D,
//! ScanNet and TUM layouts, preprocessing for the network, clip and pair sampling,
//! and a synthetic indoor-scene renderer that writes the 3DMatch layout.

pub mod error;
pub mod frame;
pub mod loaders;
pub mod preprocess;
pub mod render;
pub mod sampling;
pub mod writer;

pub use error::RgbdError;
pub use frame::{Clip, FramePair, RgbdFrame};
pub use loaders::{FrameEntry, Sequence};
pub use preprocess::{ColorFilter, PreprocessConfig, preprocess};
pub use sampling::{ClipSampler, urr_test_pairs};
