//! The integration tests of anchorreg-network, linked into one test binary: one module per
//! former test file, and the shared helpers in `common`. The tests share libtorch's global
//! random generator and take turns on it (`common::lock_generator`).

mod checkpoint;
mod common;
mod determinism;
mod gradients;
mod invariance;
mod pose_gru;
mod shapes;
