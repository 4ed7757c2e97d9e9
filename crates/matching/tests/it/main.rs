//! The integration tests of anchorreg-matching, linked into one test binary: one module
//! per former test file, and the shared helpers in `common`.

mod common;
mod multimatch;
mod multimatch_anchors;
mod multimatch_noise_curve;
mod sinkhorn;
mod sinkhorn_backward;
