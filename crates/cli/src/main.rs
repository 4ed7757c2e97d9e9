//! `anchorreg`: the one command of the project.
//!
//! - `register`: two frames (from files or a dataset) or a whole sequence, with the
//!   embedded default model or a checkpoint; the relative pose as JSON, optionally the
//!   aligned clouds (PLY), a picture of the matches (PNG) and a TUM trajectory;
//! - `train`, `eval`, `ablate`: training, evaluation tables and the ablation table;
//! - `demo`: the README's main job;
//! - `render`: synthetic RGB-D scenes in the 3DMatch layout;
//! - `bench-register`: timing and accuracy sweeps of the test-time path.
//!
//! The library calls behind it are in the `anchorreg` and `anchorreg-trainer` crates; this
//! crate parses arguments and draws progress bars.

mod ablate;
mod bench_register;
mod demo;
mod device;
mod eval;
mod outputs;
mod progress;
mod register;
mod render;
mod train;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Self-supervised RGB-D registration with cycle-consistent anchor points.
#[derive(Parser)]
#[command(name = "anchorreg", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Register two frames, or a sequence, and print the relative pose as JSON.
    Register(Box<register::RegisterArgs>),
    /// Train the network (a TOML configuration, a run directory).
    Train(Box<train::Args>),
    /// Register the pairs of a sequence and print the registration tables.
    Eval(Box<eval::Args>),
    /// Train and evaluate the paper's ablation and baseline variants.
    Ablate(Box<ablate::Args>),
    /// Render a small scene and register it beside SyncMatch and the identity.
    Demo(Box<demo::Args>),
    /// Render synthetic RGB-D scenes in the 3DMatch layout.
    Render(Box<render::Args>),
    /// Timing and accuracy sweeps of the test-time registration path.
    BenchRegister(Box<bench_register::Cli>),
}

/// Exit codes: 0 success; 1 an error (bad input, a file that cannot be read or written,
/// a model that cannot be loaded; the message names the file or value); 2 wrong
/// arguments (clap); 3 `register` ran but found no pose (the report is written, with
/// `"status": "failed"` and the reason).
fn main() -> ExitCode {
    let outcome = match Cli::parse().command {
        Command::Register(args) => register::run(&args),
        Command::Train(args) => train::run(*args).map(|()| ExitCode::SUCCESS),
        Command::Eval(args) => eval::run(*args).map(|()| ExitCode::SUCCESS),
        Command::Ablate(args) => ablate::run(*args).map(|()| ExitCode::SUCCESS),
        Command::Demo(args) => demo::run(*args).map(|()| ExitCode::SUCCESS),
        Command::Render(args) => render::run(*args).map(|()| ExitCode::SUCCESS),
        Command::BenchRegister(args) => bench_register::run(*args).map(|()| ExitCode::SUCCESS),
    };
    outcome.unwrap_or_else(|e: anyhow::Error| {
        eprintln!("Error: {e:?}");
        ExitCode::FAILURE
    })
}
