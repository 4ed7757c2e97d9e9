//! Synthetic partial multi-matching problems with known ground truth, shared by the
//! multi-matching tests and benchmark.

#![allow(dead_code)]

include!("synthetic_body.rs");
