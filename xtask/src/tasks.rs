//! The commands that build, lint, test and benchmark the workspace.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};

use crate::libtorch::Libtorch;

/// The workspace root (the parent of this crate's directory).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask lives in the workspace")
        .to_path_buf()
}

fn cargo() -> Command {
    let mut command = Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()));
    command.current_dir(workspace_root());
    command
}

/// A cargo command with the libtorch environment set.
fn cargo_with_torch(torch: &Libtorch) -> Command {
    let mut command = cargo();
    command.envs(torch.env());
    command
}

fn run(mut command: Command, what: &str) -> Result<()> {
    eprintln!("==> {what}");
    let status = command
        .status()
        .with_context(|| format!("cannot start: {what}"))?;
    if !status.success() {
        bail!("failed ({status}): {what}");
    }
    Ok(())
}

/// `cargo fmt --check` and clippy with `-D warnings` over every crate and target.
pub fn lint() -> Result<()> {
    let torch = Libtorch::ensure()?;
    lint_with(&torch)
}

fn lint_with(torch: &Libtorch) -> Result<()> {
    let mut fmt = cargo();
    fmt.args(["fmt", "--all", "--check"]);
    run(fmt, "cargo fmt --all --check")?;
    let mut clippy = cargo_with_torch(torch);
    clippy.args([
        "clippy",
        "--workspace",
        "--all-targets",
        "--",
        "-D",
        "warnings",
    ]);
    run(
        clippy,
        "cargo clippy --workspace --all-targets -- -D warnings",
    )
}

/// Set-up, lint, then every test of the workspace (unit, integration, doc tests).
pub fn test(with_lint: bool) -> Result<()> {
    let torch = Libtorch::ensure()?;
    if with_lint {
        lint_with(&torch)?;
    }
    let mut test = cargo_with_torch(&torch);
    if !workspace_root().join("target/debug").is_dir() {
        eprintln!(
            "==> the first build of the tests takes about 10 minutes on 2 cores (cargo shows \
             its progress below)"
        );
    }
    test.args(["test", "--workspace"]);
    run(test, "cargo test --workspace")
}

/// Criterion benchmarks: `(package, bench target)` for each name `cargo xtask bench` takes.
const BENCHES: &[(&str, &str, &str)] = &[
    ("kabsch", "anchorreg-geometry", "kabsch"),
    ("sync", "anchorreg-geometry", "sync"),
    ("sinkhorn", "anchorreg-matching", "sinkhorn"),
    ("sinkhorn", "anchorreg-network", "sinkhorn_vs_libtorch"),
    ("multimatch", "anchorreg-matching", "multimatch"),
    ("load", "anchorreg-rgbd", "load"),
    ("render", "anchorreg-rgbd", "render"),
    ("network", "anchorreg-network", "network"),
    ("attention", "anchorreg-network", "attention"),
];

/// Runs the benchmarks named `which` (or all), on two threads as recorded in the docs.
pub fn bench(which: &str, criterion_args: &[String]) -> Result<()> {
    if which == "register" {
        return bench_register(criterion_args);
    }
    let selected: Vec<_> = BENCHES
        .iter()
        .filter(|(name, ..)| which == "all" || *name == which)
        .collect();
    if selected.is_empty() {
        let names: Vec<_> = BENCHES.iter().map(|(name, ..)| *name).collect();
        bail!(
            "unknown benchmark {which:?}; one of: all, {}",
            names.join(", ")
        );
    }
    let torch = Libtorch::ensure()?;
    for (_, package, target) in selected {
        let mut command = cargo_with_torch(&torch);
        command
            .env("RAYON_NUM_THREADS", "2")
            .args(["bench", "-p", package, "--bench", target, "--"]);
        command.args(criterion_args);
        run(
            command,
            &format!("cargo bench -p {package} --bench {target}"),
        )?;
    }
    Ok(())
}

/// `cargo xtask bench register`: seconds per pair of the test-time path (release build of
/// `anchorreg bench-register speed`) beside the SIFT + RANSAC peer (`data-scripts/peers`)
/// on the same pairs (the repository's SUN3D sample, sliding pairs at gap 20), at 128 and
/// 256, each size the peer then ours, with the ratio; `extra` goes to `speed` (e.g.
/// `--max-pairs 10`).
fn bench_register(extra: &[String]) -> Result<()> {
    let torch = Libtorch::ensure()?;
    let dataset = "data/samples/sun3d-office-fragment";
    for size in ["128", "256"] {
        let out = format!("out/bench-register/sift-{size}");
        let mut peer = Command::new("data-scripts/peers/run.sh");
        peer.current_dir(workspace_root()).args([
            dataset,
            "--size",
            size,
            "--gap",
            "20",
            "--sliding",
            "--methods",
            "sift_ransac",
            "--out",
            &out,
        ]);
        run(peer, &format!("SIFT + RANSAC peer at {size}"))?;
        let mut args: Vec<String> = [
            "bench-register",
            "speed",
            "--dataset",
            dataset,
            "--gap",
            "20",
            "--size",
            size,
            "--peer",
            &format!("{out}/summary.json"),
            "--out",
            &format!("out/bench-register/ours-{size}.json"),
        ]
        .iter()
        .map(|a| a.to_string())
        .collect();
        args.extend_from_slice(extra);
        run_cli_with(&torch, &args, &[("RAYON_NUM_THREADS", "2")])?;
    }
    Ok(())
}

/// The subcommands of `anchorreg` that only register frames (nothing is trained).
const REGISTRATION_COMMANDS: &[&str] = &["register", "eval", "demo", "bench-register"];

/// libtorch threads for registration: every core, with OpenMP's passive waiting, unless the
/// user set `OMP_NUM_THREADS` or `OMP_WAIT_POLICY`. Passive waiting removes the barrier
/// stalls behind the one-thread default of training (a test-time pair at 128: 0.237 s
/// with two passive threads, 0.228 s with one, under load average 7; on an idle machine
/// 0.069 against 0.074 s at 128 and 0.30 against 0.41 s at 256; docs/benchmarks.md).
fn registration_threads(command: &mut Command) {
    if std::env::var_os("OMP_NUM_THREADS").is_none_or(|v| v.is_empty()) {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        command.env("OMP_NUM_THREADS", cores.to_string());
    }
    if std::env::var_os("OMP_WAIT_POLICY").is_none_or(|v| v.is_empty()) {
        command.env("OMP_WAIT_POLICY", "PASSIVE");
    }
}

/// Runs `anchorreg ARGS` (the CLI crate's release build) with the libtorch environment;
/// `args[0]` is the subcommand.
pub fn run_cli(args: &[String]) -> Result<()> {
    let torch = Libtorch::ensure()?;
    run_cli_with(&torch, args, &[])
}

fn run_cli_with(torch: &Libtorch, args: &[String], env: &[(&str, &str)]) -> Result<()> {
    let mut command = cargo_with_torch(torch);
    if args
        .first()
        .is_some_and(|c| REGISTRATION_COMMANDS.contains(&c.as_str()))
    {
        registration_threads(&mut command);
    }
    command.envs(env.iter().copied());
    announce_release_build();
    // cargo's own progress stays visible: the first release build takes minutes.
    command.args([
        "run",
        "--release",
        "-p",
        "anchorreg-cli",
        "--bin",
        "anchorreg",
        "--",
    ]);
    command.args(args);
    let what = format!("anchorreg {}", args.join(" "));
    run(command, &what)
}

/// Says what the first release build costs, once per workspace (a marker under target/).
fn announce_release_build() {
    let marker = workspace_root().join("target/release/anchorreg");
    if !marker.is_file() {
        eprintln!(
            "==> building the release binaries first (about 10 minutes on 2 cores the first \
             time; cargo shows its progress below)"
        );
    }
}
