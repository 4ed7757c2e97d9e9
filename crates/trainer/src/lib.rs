//! The anchorreg pipeline over libtorch: it joins the hand-written kernels of the
//! geometry and matching crates to the network's autograd graph through [`bridge`].

pub mod ablate;
pub mod adam;
pub mod baselines;
pub mod bridge;
pub mod config;
pub mod default_model;
pub mod error;
pub mod eval;
pub mod export;
pub mod kernels;
pub mod losses;
pub mod pipeline;
pub mod register;
pub mod train;

pub use adam::Adam;
pub use bridge::{BridgedOp, HostTensor, Tape};
pub use config::{Components, Method, TrainConfig};
pub use error::TrainerError;
