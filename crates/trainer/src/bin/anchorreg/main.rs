//! `anchorreg`: the command users run on their own RGB-D frames.
//!
//! `anchorreg register` registers two frames (from files or a dataset) or a whole
//! sequence with the embedded default model or a checkpoint, and writes the relative
//! pose as JSON, optionally the aligned clouds (PLY), a picture of the matches (PNG) and,
//! for a sequence, a TUM trajectory. The library calls behind it are in
//! `anchorreg_trainer::export`.

mod register;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// Register RGB-D frames with a trained anchorreg model.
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
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Register(args) => register::run(&args),
    }
}
