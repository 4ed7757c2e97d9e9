//! The training crate's integration tests, one binary: the training-time forward pass,
//! the baselines, the training loop, the ablation, the presets and the default model's
//! accuracy floors.

mod ablate;
mod baselines;
mod common;
mod default_model;
mod pipeline;
mod sources;
mod train;
mod train_configs;
