//! Project automation for anchorreg, in plain Rust (`cargo xtask <command>`).
//!
//! xtask builds without libtorch: it is what installs it. Every command that builds or
//! runs code over `tch` gets the libtorch environment from [`libtorch::Libtorch::env`].

mod libtorch;
mod tasks;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// Automation for the anchorreg workspace.
#[derive(Parser)]
#[command(name = "cargo xtask", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Install libtorch 2.13.0 once into the cache directory (or check `LIBTORCH`).
    Setup,
    /// Print the shell exports that point cargo at libtorch, for running cargo by hand.
    Env,
    /// `cargo fmt --check` and clippy with `-D warnings` over every crate.
    Lint,
    /// Everything CI checks: set-up, lint, then every test of the workspace.
    Test {
        /// Skip the lint step.
        #[arg(long)]
        no_lint: bool,
    },
    /// Run criterion benchmarks (all of them, or one kernel).
    Bench {
        /// Which benchmark: kabsch, sync, sinkhorn (with the libtorch comparison),
        /// multimatch, load, render, network, attention, fine_features, or all; `register`
        /// times the test-time path beside the SIFT + RANSAC peer (not part of `all`).
        #[arg(default_value = "all")]
        which: String,
        /// Extra arguments passed to criterion (after `--`).
        #[arg(last = true)]
        criterion_args: Vec<String>,
    },
    /// Train a model (`anchorreg train`, release build, libtorch set up first).
    Train {
        /// Arguments of `anchorreg train` (e.g. `--config configs/cpu.toml --out runs/cpu`).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Evaluate registration on a sequence (`anchorreg eval`, release build).
    Eval {
        /// Arguments of `anchorreg eval` (e.g. `--dataset DIR --gap 20 --sliding`).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Register your own frames, a dataset pair or a sequence (`anchorreg register`,
    /// release build).
    Register {
        /// Arguments of `anchorreg register` (e.g. `--dataset DIR --frames 0 20`).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Train and evaluate the paper's ablation and baseline variants (`anchorreg ablate`,
    /// release build): the table in `runs/ablate/ablation.md`.
    Ablate {
        /// Arguments of `anchorreg ablate` (e.g. `--steps 150 --variants ours,ours-gc`).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Render a small scene, register it with the default model beside SyncMatch and the
    /// identity, write a PLY and a PNG (`anchorreg demo`, release build).
    Demo {
        /// Arguments of `anchorreg demo` (e.g. `--out out/demo`).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Render synthetic RGB-D scenes in the 3DMatch layout.
    Render {
        /// Arguments of `anchorreg render` (e.g. `--scenes 4 --frames 100 --out DIR`).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Setup => {
            let torch = libtorch::Libtorch::ensure()?;
            println!(
                "libtorch {} ready at {}",
                libtorch::TORCH_VERSION,
                torch.root.display()
            );
            Ok(())
        }
        Command::Env => {
            let torch = libtorch::Libtorch::ensure()?;
            for (key, value) in torch.env() {
                println!("export {key}={}", shell_quote(&value));
            }
            Ok(())
        }
        Command::Lint => tasks::lint(),
        Command::Test { no_lint } => tasks::test(!no_lint),
        Command::Bench {
            which,
            criterion_args,
        } => tasks::bench(&which, &criterion_args),
        Command::Render { args } => tasks::run_cli(&subcommand("render", args)),
        Command::Eval { args } => tasks::run_cli(&subcommand("eval", args)),
        Command::Register { args } => tasks::run_cli(&subcommand("register", args)),
        Command::Train { args } => tasks::run_cli(&subcommand("train", args)),
        Command::Ablate { args } => tasks::run_cli(&subcommand("ablate", args)),
        Command::Demo { args } => tasks::run_cli(&subcommand("demo", args)),
    }
}

/// `anchorreg NAME ARGS...`.
fn subcommand(name: &str, args: Vec<String>) -> Vec<String> {
    std::iter::once(name.to_string()).chain(args).collect()
}

fn shell_quote(value: &str) -> String {
    format!("'{}'", value.replace('\'', r"'\''"))
}
