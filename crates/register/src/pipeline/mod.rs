//! The stages of the paper's forward pass that training and test time share:
//!
//! - [`clip`]: the frames as network input and as point grids at 1/2 and 1/4 resolution;
//! - [`anchors`]: coarse matching between every pair, multi-matching anchors, initial
//!   poses, anchor refinement (the outer iteration);
//! - [`inner`]: pixel matching in windows around the anchors, weighted Kabsch and the GRU
//!   pose update (the inner iteration).

pub mod anchors;
pub mod clip;
pub mod inner;
