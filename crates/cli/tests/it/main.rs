//! The command line's integration tests, one binary: `anchorreg register`, `eval` and
//! `train` run as a user runs them, and the bad-input matrix (`bad_input_*`, one module
//! per entry point, over the shared `fixture`).

mod bad_input_eval;
mod bad_input_register_dataset;
mod bad_input_register_files;
mod bad_input_sequence;
mod bad_input_train;
mod eval;
mod fixture;
mod register;
mod train;
