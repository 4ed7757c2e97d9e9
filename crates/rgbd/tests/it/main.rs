//! The integration tests of anchorreg-rgbd, linked into one test binary: one module per
//! former test file, and the shared helpers in `common`.

mod bad_input;
mod common;
mod parsers_random;
mod render;
mod sampling;
mod scannet;
mod threedmatch;
mod tum;
