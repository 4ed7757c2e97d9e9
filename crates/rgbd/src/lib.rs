//! RGB-D data for anchorreg: frame and clip types, readers of the 3DMatch/SUN3D,
//! ScanNet and TUM layouts and of a user's own intrinsics and frame files, preprocessing
//! for the network, clip and pair sampling, a synthetic indoor-scene renderer that writes
//! the 3DMatch layout, and the paths of the real samples kept in the repository.
//!
//! Reading UR&R test pairs of a sequence and preparing them for the network:
//!
//! ```
//! # fn main() -> Result<(), anchorreg_rgbd::RgbdError> {
//! use anchorreg_rgbd::loaders::threedmatch;
//! use anchorreg_rgbd::{PreprocessConfig, preprocess, urr_test_pairs};
//! use anchorreg_rgbd::samples::{SUN3D_OFFICE_FRAGMENT, sample_dir};
//! let dir = sample_dir(SUN3D_OFFICE_FRAGMENT); // data/samples/ of the workspace
//! let seq = threedmatch::open(&dir)?; // lists frames; no image is decoded yet
//! let pairs = urr_test_pairs(seq.len(), 20)?; // frames[::20], consecutive ones paired
//! assert_eq!(pairs, [(0, 20), (20, 40)]);
//! let pair = seq.load_pair(pairs[0].0, pairs[0].1)?;
//! let t_ij = pair.ground_truth().unwrap(); // maps camera-i points into camera j
//! let source = preprocess(&pair.source, &PreprocessConfig::new(128))?;
//! assert_eq!((source.camera.width, source.camera.height), (128, 128));
//! # let _ = t_ij;
//! # Ok(())
//! # }
//! ```

pub mod augment;
pub mod error;
pub mod frame;
pub mod loaders;
pub mod preprocess;
pub mod render;
pub mod samples;
pub mod sampling;
pub mod user;
pub mod writer;

pub use error::RgbdError;
pub use frame::{Clip, FramePair, RgbdFrame};
pub use loaders::{FrameEntry, Sequence};
pub use preprocess::{ColorFilter, PreprocessConfig, preprocess};
pub use sampling::{ClipSampler, sliding_pairs, urr_test_pairs};
