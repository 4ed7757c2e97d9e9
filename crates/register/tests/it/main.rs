//! The registration crate's integration tests, one binary: the bridge from the kernels to
//! libtorch autograd, and the test-time path.

mod bridge;
mod pose_update;
mod registrar;
