//! The command line's integration tests, one binary: `anchorreg register`, `eval` and
//! `train` run as a user runs them.

mod eval;
mod register;
mod train;
