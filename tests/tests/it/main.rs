//! The cross-crate integration tests, linked into one test binary: one module per former
//! test file.

mod real_data_geometry;
