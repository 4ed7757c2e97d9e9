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
/// `anchorreg-register-bench speed`) beside the SIFT + RANSAC peer (`data-scripts/peers`)
/// on the same pairs (SUN3D fragment, sliding pairs at gap 20), at 128 and 256, each size
/// the peer then ours, with the ratio; `extra` goes to `speed` (e.g. `--max-pairs 10`).
fn bench_register(extra: &[String]) -> Result<()> {
    let torch = Libtorch::ensure()?;
    let dataset = "../shared/data/sun3d-office-fragment";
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
        let mut ours = cargo_with_torch(&torch);
        registration_threads(&mut ours);
        ours.env("RAYON_NUM_THREADS", "2").args([
            "run",
            "--release",
            "--quiet",
            "-p",
            "anchorreg-trainer",
            "--bin",
            "anchorreg-register-bench",
            "--",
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
        ]);
        ours.args(extra);
        run(ours, &format!("anchorreg-register-bench speed at {size}"))?;
    }
    Ok(())
}

/// Renders synthetic scenes with the release build of `anchorreg-render`.
pub fn render(args: &[String]) -> Result<()> {
    let mut command = cargo();
    command.args([
        "run",
        "--release",
        "--quiet",
        "-p",
        "anchorreg-rgbd",
        "--bin",
        "anchorreg-render",
        "--",
    ]);
    command.args(args);
    run(command, "anchorreg-render")
}

/// The trainer's binaries that only register frames (nothing is trained).
const REGISTRATION_BINARIES: &[&str] = &[
    "anchorreg",
    "anchorreg-eval",
    "anchorreg-demo",
    "anchorreg-register-bench",
];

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

/// Runs a binary of the trainer crate (release build) with the libtorch environment.
pub fn run_trainer_binary(binary: &str, args: &[String]) -> Result<()> {
    let torch = Libtorch::ensure()?;
    let mut command = cargo_with_torch(&torch);
    if REGISTRATION_BINARIES.contains(&binary) {
        registration_threads(&mut command);
    }
    command.args([
        "run",
        "--release",
        "--quiet",
        "-p",
        "anchorreg-trainer",
        "--bin",
        binary,
        "--",
    ]);
    command.args(args);
    run(command, binary)
}

/// `anchorreg register ARGS` (release build) with the libtorch environment.
pub fn register(args: &[String]) -> Result<()> {
    let mut full = vec!["register".to_string()];
    full.extend_from_slice(args);
    run_trainer_binary("anchorreg", &full)
}
