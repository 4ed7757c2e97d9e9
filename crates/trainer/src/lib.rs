//! The anchorreg pipeline over libtorch: it joins the hand-written kernels of the
//! geometry and matching crates to the network's autograd graph through [`bridge`].

pub mod bridge;
pub mod error;

pub use bridge::{BridgedOp, HostTensor, Tape};
pub use error::TrainerError;
