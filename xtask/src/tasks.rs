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
    ("fine_features", "anchorreg-network", "fine_features"),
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
        // The registrar's fine stage runs host kernels between libtorch calls: it is timed
        // with the threads registration runs with (passive OpenMP waiting).
        if *target == "fine_features" {
            registration_threads(&mut command);
        }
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
/// `--max-pairs 10`), except `--rounds N`: the whole sequence N times over, then every
/// round's ratio and their median per size (a machine whose speed drifts between minutes
/// moves single ratios more than a change of the code does).
fn bench_register(extra: &[String]) -> Result<()> {
    let (rounds, extra) = take_rounds(extra)?;
    let torch = Libtorch::ensure()?;
    let dataset = "data/samples/sun3d-office-fragment";
    let mut results: Vec<(&str, usize, [f64; 3])> = Vec::new();
    for round in 1..=rounds {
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
            let ours = format!("out/bench-register/ours-{size}.json");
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
                &ours,
            ]
            .iter()
            .map(|a| a.to_string())
            .collect();
            args.extend_from_slice(&extra);
            run_cli_with(&torch, &args, &[("RAYON_NUM_THREADS", "2")])?;
            if rounds > 1 {
                let text = std::fs::read_to_string(workspace_root().join(&ours))
                    .with_context(|| format!("cannot read {ours}"))?;
                let number = |key: &str| {
                    json_number(&text, key).with_context(|| format!("{ours} has no {key:?}"))
                };
                results.push((
                    size,
                    round,
                    [
                        number("seconds_per_pair_mean")?,
                        number("peer_seconds_per_pair")?,
                        number("ratio")?,
                    ],
                ));
            }
        }
    }
    if rounds > 1 {
        let table = rounds_table(&results);
        println!("{table}");
        write_atomic(
            &workspace_root().join("out/bench-register/rounds.md"),
            table.as_bytes(),
        )?;
    }
    Ok(())
}

/// `--rounds N` taken out of the arguments for `speed` (1 without it).
fn take_rounds(extra: &[String]) -> Result<(usize, Vec<String>)> {
    let mut rounds = 1;
    let mut rest = Vec::with_capacity(extra.len());
    let mut args = extra.iter();
    while let Some(arg) = args.next() {
        if arg == "--rounds" {
            let value = args.next().context("--rounds needs a count")?;
            rounds = value
                .parse()
                .ok()
                .filter(|r| *r >= 1)
                .with_context(|| format!("--rounds {value:?} is not a count of at least 1"))?;
        } else {
            rest.push(arg.clone());
        }
    }
    Ok((rounds, rest))
}

/// The number after `"key":` in a JSON text (the flat fields `speed --out` writes).
fn json_number(text: &str, key: &str) -> Option<f64> {
    let start = text.find(&format!("\"{key}\":"))? + key.len() + 3;
    let value = text[start..].trim_start();
    let end = value
        .find(|c: char| !(c.is_ascii_digit() || matches!(c, '.' | '-' | '+' | 'e' | 'E')))
        .unwrap_or(value.len());
    value[..end].parse().ok()
}

/// Markdown table of every round's seconds and ratio, and the median ratio per size.
fn rounds_table(results: &[(&str, usize, [f64; 3])]) -> String {
    let mut table = String::from(
        "| size | round | ours s/pair | SIFT + RANSAC method s/pair | ours / SIFT |\n|---|---|---|---|---|\n",
    );
    for size in ["128", "256"] {
        let mut ratios = Vec::new();
        for (_, round, [ours, peer, ratio]) in results.iter().filter(|r| r.0 == size) {
            table.push_str(&format!(
                "| {size} | {round} | {ours:.4} | {peer:.4} | {ratio:.2} |\n"
            ));
            ratios.push(*ratio);
        }
        ratios.sort_by(f64::total_cmp);
        if let Some(median) = median_of_sorted(&ratios) {
            table.push_str(&format!("| {size} | median | | | {median:.2} |\n"));
        }
    }
    table
}

fn median_of_sorted(values: &[f64]) -> Option<f64> {
    let n = values.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(values[n / 2]),
        _ => Some(0.5 * (values[n / 2 - 1] + values[n / 2])),
    }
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

/// Writes `bytes` to `path` through a temporary file beside it and a rename, so that no
/// half-written file is left behind.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    let partial = path.with_extension("partial");
    std::fs::write(&partial, bytes)
        .with_context(|| format!("cannot write {}", partial.display()))?;
    std::fs::rename(&partial, path)
        .with_context(|| format!("cannot rename {} to {}", partial.display(), path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounds_are_taken_out_of_the_speed_arguments() {
        let args: Vec<String> = ["--max-pairs", "10", "--rounds", "3"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let (rounds, rest) = take_rounds(&args).unwrap();
        assert_eq!(rounds, 3);
        assert_eq!(rest, ["--max-pairs", "10"]);
        assert_eq!(take_rounds(&args[..2]).unwrap().0, 1);
        for bad in [&["--rounds"][..], &["--rounds", "0"], &["--rounds", "x"]] {
            let bad: Vec<String> = bad.iter().map(|s| s.to_string()).collect();
            assert!(take_rounds(&bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn the_flat_numbers_of_a_speed_report_are_read_and_the_median_taken() {
        let text = "{\n  \"seconds_per_pair_mean\": 0.0237,\n  \"peer_seconds_per_pair\": 2.68e-2,\n  \"ratio\": 0.88,\n  \"per_pair\": []\n}";
        assert_eq!(json_number(text, "ratio"), Some(0.88));
        assert_eq!(json_number(text, "peer_seconds_per_pair"), Some(0.0268));
        assert_eq!(json_number(text, "missing"), None);
        assert_eq!(median_of_sorted(&[]), None);
        assert_eq!(median_of_sorted(&[0.9, 1.1, 1.4]), Some(1.1));
        assert_eq!(median_of_sorted(&[0.9, 1.1]), Some(1.0));
        let table = rounds_table(&[
            ("128", 1, [0.03, 0.031, 0.97]),
            ("128", 2, [0.04, 0.03, 1.33]),
        ]);
        assert!(table.contains("| 128 | median | | | 1.15 |"), "{table}");
    }
}
