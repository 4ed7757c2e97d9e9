//! Training the anchorreg network: the paper's training-time forward pass
//! ([`pipeline`]), the losses, Adam, configurations, the training loop with its
//! checkpoints ([`train`]), the SyncMatch-style baselines ([`baselines`]), evaluation
//! ([`eval`]) and the ablation table ([`ablate`]). Registration itself (the test-time
//! path, the kernels' bridge to autograd) is the [`anchorreg`] crate, which this one
//! builds on.

pub mod ablate;
pub mod adam;
pub mod baselines;
pub mod config;
pub mod default_model;
pub mod error;
pub mod eval;
pub mod losses;
pub mod pipeline;
pub mod progress;
pub mod train;

pub use adam::Adam;
pub use config::{AttentionKernel, Components, Method, TrainConfig};
pub use error::TrainerError;
pub use progress::{NoProgress, Progress};
