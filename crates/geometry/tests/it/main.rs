//! The integration tests of anchorreg-geometry, linked into one test binary: one module
//! per former test file.

mod kabsch;
mod lie;
mod lm;
mod metrics;
mod sampson;
mod sync;
mod sync_vjp;
