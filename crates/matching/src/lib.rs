//! Optimal-transport matching for anchorreg: Sinkhorn normalization with slack and its
//! implicit backward pass, cycle-consistent multi-matching, the spatial-coherence cost,
//! and the window, soft-argmax and hard-match helpers of the pipeline.
//!
//! Nothing here depends on a neural-network runtime; the trainer joins these kernels
//! to its autograd graph through their vector-Jacobian products.

pub mod assignment;
pub mod candidates;
pub mod coherence;
pub mod error;
pub mod hard_match;
pub mod multimatch;
pub mod ratio;
pub mod refine;
pub mod similarity;
pub mod sinkhorn;
pub mod windows;

pub use error::MatchingError;
