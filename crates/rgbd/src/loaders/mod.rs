//! Readers of the on-disk RGB-D dataset layouts.

pub mod scannet;
pub mod threedmatch;
pub mod tum;
