//! Sinkhorn with slack, side by side: `anchorreg_matching::sinkhorn` against libtorch running
//! SuperGlue's `log_optimal_transport` written with tch ops, on the same matrices.
//!
//! Forward: our fast path against the log-domain iterations (f64 and f32), 100 iterations
//! each. Backward: our implicit vector-Jacobian product against autograd through the
//! unrolled iterations, for `L = <W, P>` with a fixed random `W` over the augmented plan.
//!
//! Every measurement runs in a child process of its own (this binary re-executed with
//! `--child ...`), which reports its best time over a few repetitions and its peak resident
//! memory (`VmHWM`), and writes its result to a temporary file; the parent compares results
//! and prints the ratios. Threads: `tch::set_num_threads(2)` and `RAYON_NUM_THREADS=2`.
//!
//! Unrolled autograd keeps two `(n+1)^2` tensors per iteration; when 100 iterations do not
//! fit in a third of the available memory, it runs with fewer iterations (the forward
//! converges in far fewer on these matrices, so its gradient is the same) and the table
//! also shows the time and memory extrapolated linearly to 100 iterations.
//!
//! Beside them, per size and precision, the forward's cost per iteration against the
//! memory-bandwidth bound: the fastest streaming read of an `(n+1)^2` buffer of that
//! precision on the same threads (one exp-domain iteration is one such read), ours as
//! `(t(100) - t(1)) / 99`, and the Python peers of `data-scripts/bench/run.sh`: PyTorch
//! (the same libtorch) running the same `log_optimal_transport`, and POT's exp-domain
//! `ot.sinkhorn` (numpy, f64, no slack: a different, smaller problem, for scale).
//!
//! Sizes: `SINKHORN_VS_TORCH_SIZES` (comma-separated, default `1024,4096`);
//! `SINKHORN_VS_TORCH_PASSES=fwd` skips the backward rows.

use std::io::Write;
use std::process::Command;
use std::time::Instant;

use anchorreg_matching::sinkhorn::{
    BackwardOptions, PlanGradient, SinkhornOptions, SinkhornProblem, SinkhornScalar, sinkhorn,
    sinkhorn_backward,
};
use tch::{Device, Kind, Tensor};

const ITERATIONS: usize = 100;
const DUSTBIN: f64 = 1.0;
const THREADS: i32 = 2;

/// SplitMix64: a dependency-free, seeded source of test matrices.
struct SplitMix(u64);

impl SplitMix {
    fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Planted partial permutation (+4 on three quarters of the rows) over uniform `[-1, 1]`
/// noise: Sinkhorn converges on these.
fn scores(n: usize) -> Vec<f64> {
    let mut rng = SplitMix(1);
    let mut s: Vec<f64> = (0..n * n).map(|_| 2.0 * rng.next_f64() - 1.0).collect();
    let mut perm: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = (rng.next_f64() * (i + 1) as f64) as usize;
        perm.swap(i, j.min(i));
    }
    for i in 0..(3 * n / 4) {
        s[i * n + perm[i]] += 4.0;
    }
    s
}

/// The upstream gradient `W` over the augmented plan.
fn weights(n: usize) -> Vec<f64> {
    let mut rng = SplitMix(2);
    (0..(n + 1) * (n + 1))
        .map(|_| 2.0 * rng.next_f64() - 1.0)
        .collect()
}

fn status_kb(key: &str) -> u64 {
    let text = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    text.lines()
        .find(|l| l.starts_with(key))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

fn mem_available_kb() -> u64 {
    let text = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
    text.lines()
        .find(|l| l.starts_with("MemAvailable:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

fn write_f64(path: &str, data: &[f64]) {
    let bytes: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
    let tmp = format!("{path}.tmp");
    std::fs::write(&tmp, bytes).expect("write result");
    std::fs::rename(&tmp, path).expect("rename result");
}

fn read_f64(path: &str) -> Vec<f64> {
    let bytes = std::fs::read(path).expect("read result");
    bytes
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

/// SuperGlue's `log_optimal_transport` with tch ops: returns `log P` of the plan with
/// marginals `[1, ..., 1, n]`, `[1, ..., 1, m]` (normalized, iterated, multiplied back).
fn log_optimal_transport(scores: &Tensor, alpha: &Tensor, iters: usize) -> Tensor {
    let size = scores.size();
    let (m, n) = (size[0], size[1]);
    let opts = (scores.kind(), Device::Cpu);
    let bins0 = alpha.expand([m, 1], false);
    let bins1 = alpha.expand([1, n], false);
    let corner = alpha.expand([1, 1], false);
    let couplings = Tensor::cat(
        &[
            Tensor::cat(&[scores, &bins0], 1),
            Tensor::cat(&[&bins1, &corner], 1),
        ],
        0,
    );
    let norm = -((m + n) as f64).ln();
    let log_mu = Tensor::cat(
        &[
            Tensor::full([m], norm, opts),
            Tensor::full([1], (n as f64).ln() + norm, opts),
        ],
        0,
    );
    let log_nu = Tensor::cat(
        &[
            Tensor::full([n], norm, opts),
            Tensor::full([1], (m as f64).ln() + norm, opts),
        ],
        0,
    );
    let mut u = Tensor::zeros([m + 1], opts);
    let mut v = Tensor::zeros([n + 1], opts);
    for _ in 0..iters {
        u = &log_mu - (&couplings + v.unsqueeze(0)).logsumexp([1], false);
        v = &log_nu - (&couplings + u.unsqueeze(1)).logsumexp([0], false);
    }
    couplings + u.unsqueeze(1) + v.unsqueeze(0) - norm
}

fn tensor_to_f64(t: &Tensor) -> Vec<f64> {
    let t = t.to_kind(Kind::Double).contiguous().view([-1]);
    let len = t.size()[0] as usize;
    let mut out = vec![0.0; len];
    t.copy_data(&mut out, len);
    out
}

/// One measurement in this (child) process; prints `RESULT ...` and writes the result.
fn child(args: &[String]) {
    let (side, pass, n, dtype) = (&args[0], &args[1], args[2].parse().unwrap(), &args[3]);
    if side == "stream" {
        let reps: usize = args[5].parse().unwrap();
        let best = match dtype.as_str() {
            "f64" => stream_read::<f64>(n, reps),
            _ => stream_read::<f32>(n, reps),
        };
        write_f64(&args[6], &[]);
        println!("RESULT time_s={best} fwd_time_s={best} hwm_kb=0 base_kb=0 start_kb=0");
        return;
    }
    let iters: usize = args[4].parse().unwrap();
    let reps: usize = args[5].parse().unwrap();
    let out_path = &args[6];
    let start = status_kb("VmHWM:");
    if side == "torch" {
        tch::set_num_threads(THREADS);
    }
    let s = scores(n);
    let w = weights(n);
    let (best, fwd_time, base, hwm, result) = match (side.as_str(), dtype.as_str()) {
        ("ours", "f64") => ours::<f64>(pass, n, &s, &w, iters, reps),
        ("ours", "f32") => ours::<f32>(pass, n, &s, &w, iters, reps),
        ("torch", "f64") => torch(pass, n, &s, &w, Kind::Double, iters, reps),
        ("torch", "f32") => torch(pass, n, &s, &w, Kind::Float, iters, reps),
        other => panic!("unknown child configuration {other:?}"),
    };
    write_f64(out_path, &result);
    println!(
        "RESULT time_s={best} fwd_time_s={fwd_time} hwm_kb={hwm} base_kb={base} start_kb={start}"
    );
}

/// The fastest of `reps` streaming reads (a sum, split over the rayon threads) of an
/// `(n+1)^2` buffer of `T`: what one pass of an exp-domain iteration must at least cost.
fn stream_read<T: SinkhornScalar>(n: usize, reps: usize) -> f64 {
    use rayon::prelude::*;
    let len = (n + 1) * (n + 1);
    let buffer: Vec<T> = (0..len).map(|k| T::from_f64((k % 7) as f64)).collect();
    let mut best = f64::MAX;
    let mut checksum = 0.0;
    for _ in 0..reps {
        let t = Instant::now();
        let total: f64 = buffer
            .par_chunks(1 << 16)
            .map(|c| {
                // Eight independent lanes so the adds do not serialize on one register.
                let mut acc = [T::from_f64(0.0); 8];
                let (body, rest) = c.as_chunks::<8>();
                for chunk in body {
                    for (a, x) in acc.iter_mut().zip(chunk) {
                        *a += *x;
                    }
                }
                let tail: f64 = rest.iter().map(|x| x.to_f64()).sum();
                acc.iter().map(|a| a.to_f64()).sum::<f64>() + tail
            })
            .sum();
        best = best.min(t.elapsed().as_secs_f64());
        checksum += total;
    }
    std::hint::black_box(checksum);
    best
}

/// Runs `data-scripts/bench/run.sh ARGS` (PyTorch or POT on `scores_path`) and returns its
/// best time, or `None` (with the reason printed) when the peer cannot run here.
fn python_peer(args: &[String]) -> Option<f64> {
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../data-scripts/bench/run.sh"
    );
    let out = match Command::new(script)
        .args(args)
        .env("OMP_NUM_THREADS", THREADS.to_string())
        .output()
    {
        Ok(out) => out,
        Err(e) => {
            println!("# peer {} not run: {e}", args[0]);
            return None;
        }
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    let time = stdout
        .lines()
        .find_map(|l| l.strip_prefix("RESULT time_s="))
        .and_then(|v| v.trim().parse().ok());
    if time.is_none() {
        println!(
            "# peer {} failed ({}): {}",
            args[0],
            out.status,
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        );
    }
    time
}

fn ours<T: SinkhornScalar>(
    pass: &str,
    n: usize,
    s: &[f64],
    w: &[f64],
    iters: usize,
    reps: usize,
) -> Timed {
    let st: Vec<T> = s.iter().map(|x| T::from_f64(*x)).collect();
    let wt: Vec<T> = w.iter().map(|x| T::from_f64(*x)).collect();
    let base = status_kb("VmHWM:");
    let problem = SinkhornProblem::new(&st, n, n, T::from_f64(DUSTBIN));
    let opts = SinkhornOptions::fixed(iters);
    let mut fwd_best = f64::MAX;
    let mut fwd = None;
    for _ in 0..reps {
        drop(fwd.take());
        let t = Instant::now();
        fwd = Some(sinkhorn(&problem, &opts).expect("forward"));
        fwd_best = fwd_best.min(t.elapsed().as_secs_f64());
    }
    let fwd = fwd.unwrap();
    if pass == "fwd" {
        let hwm = status_kb("VmHWM:");
        let plan = fwd.plan.iter().map(|x| x.to_f64()).collect();
        return (fwd_best, fwd_best, base, hwm, plan);
    }
    let bo = BackwardOptions::default();
    let mut best = f64::MAX;
    let mut grad = None;
    for _ in 0..reps {
        drop(grad.take());
        let t = Instant::now();
        grad = Some(sinkhorn_backward(&fwd, PlanGradient::Augmented(&wt), &bo).expect("backward"));
        best = best.min(t.elapsed().as_secs_f64());
    }
    let hwm = status_kb("VmHWM:");
    let g = grad.unwrap();
    let flat = g
        .scores
        .iter()
        .map(|x| x.to_f64())
        .chain([g.dustbin.to_f64()])
        .collect();
    (best, fwd_best, base, hwm, flat)
}

fn torch(
    pass: &str,
    n: usize,
    s: &[f64],
    w: &[f64],
    kind: Kind,
    iters: usize,
    reps: usize,
) -> Timed {
    let n = n as i64;
    let st = Tensor::from_slice(s).view([n, n]).to_kind(kind);
    let wt = Tensor::from_slice(w).view([n + 1, n + 1]).to_kind(kind);
    let alpha = Tensor::from_slice(&[DUSTBIN]).to_kind(kind).view([]);
    let base = status_kb("VmHWM:");
    if pass == "fwd" {
        let mut best = f64::MAX;
        let mut plan = None;
        for _ in 0..reps {
            drop(plan.take());
            let t = Instant::now();
            plan = Some(tch::no_grad(|| {
                log_optimal_transport(&st, &alpha, iters).exp()
            }));
            best = best.min(t.elapsed().as_secs_f64());
        }
        let hwm = status_kb("VmHWM:");
        return (best, best, base, hwm, tensor_to_f64(&plan.unwrap()));
    }
    let (mut best, mut fwd_best) = (f64::MAX, f64::MAX);
    let mut grads = Vec::new();
    let mut hwm = 0;
    for _ in 0..reps {
        let sg = st.detach().set_requires_grad(true);
        let ag = alpha.detach().set_requires_grad(true);
        let t = Instant::now();
        let loss = (log_optimal_transport(&sg, &ag, iters).exp() * &wt).sum(kind);
        fwd_best = fwd_best.min(t.elapsed().as_secs_f64());
        let t = Instant::now();
        loss.backward();
        best = best.min(t.elapsed().as_secs_f64());
        hwm = status_kb("VmHWM:");
        let mut flat = tensor_to_f64(&sg.grad());
        flat.extend(tensor_to_f64(&ag.grad()));
        grads = flat;
    }
    (best, fwd_best, base, hwm, grads)
}

/// Best time, best forward time, VmHWM (kB) once the inputs exist and after the work, result.
type Timed = (f64, f64, u64, u64, Vec<f64>);

struct Measured {
    time_s: f64,
    fwd_time_s: f64,
    hwm_mb: f64,
    /// Peak before the measured work: the inputs.
    base_mb: f64,
    /// Peak at the start of the child, before the inputs.
    start_mb: f64,
    result: Vec<f64>,
}

impl Measured {
    /// Peak memory above the inputs.
    fn work_mb(&self) -> f64 {
        (self.hwm_mb - self.base_mb).max(1.0)
    }

    /// Peak memory above the process at start (the inputs included).
    fn used_mb(&self) -> f64 {
        (self.hwm_mb - self.start_mb).max(1.0)
    }
}

fn run_child(side: &str, pass: &str, n: usize, dtype: &str, iters: usize, reps: usize) -> Measured {
    let exe = std::env::current_exe().expect("own executable");
    let path = std::env::temp_dir().join(format!(
        "sinkhorn_vs_torch_{}_{side}_{pass}_{n}_{dtype}.bin",
        std::process::id()
    ));
    let path = path.to_string_lossy().to_string();
    let out = Command::new(exe)
        .args([
            "--child",
            side,
            pass,
            &n.to_string(),
            dtype,
            &iters.to_string(),
            &reps.to_string(),
            &path,
        ])
        .env("RAYON_NUM_THREADS", THREADS.to_string())
        .env("OMP_NUM_THREADS", THREADS.to_string())
        .output()
        .expect("spawn child");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .find(|l| l.starts_with("RESULT"))
        .unwrap_or_else(|| {
            panic!(
                "child {side} {pass} {n} {dtype} failed ({}): {}",
                out.status,
                String::from_utf8_lossy(&out.stderr)
            )
        });
    let field = |key: &str| -> f64 {
        line.split_whitespace()
            .find_map(|kv| kv.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
            .and_then(|v| v.parse().ok())
            .unwrap_or(f64::NAN)
    };
    let result = read_f64(&path);
    let _ = std::fs::remove_file(&path);
    Measured {
        time_s: field("time_s"),
        fwd_time_s: field("fwd_time_s"),
        hwm_mb: field("hwm_kb") / 1024.0,
        base_mb: field("base_kb") / 1024.0,
        start_mb: field("start_kb") / 1024.0,
        result,
    }
}

fn rel_frobenius(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    (num / den).sqrt()
}

/// `time ratio`, then memory: VmHWM of each side, the part above the child's start (inputs
/// included) and above the inputs, with the libtorch / ours ratios.
fn memory_report(ours: &Measured, torch_hwm: f64, torch_start: f64, torch_base: f64) -> String {
    let (torch_used, torch_work) = (
        (torch_hwm - torch_start).max(1.0),
        (torch_hwm - torch_base).max(1.0),
    );
    format!(
        "VmHWM ours {:.0} MB, libtorch {:.0} MB ({:.1}x); above start ours {:.0} MB, libtorch \
         {:.0} MB ({:.1}x); above inputs ours {:.0} MB, libtorch {:.0} MB ({:.1}x)",
        ours.hwm_mb,
        torch_hwm,
        torch_hwm / ours.hwm_mb,
        ours.used_mb(),
        torch_used,
        torch_used / ours.used_mb(),
        ours.work_mb(),
        torch_work,
        torch_work / ours.work_mb(),
    )
}

fn verdict(err: f64, tol: f64) -> &'static str {
    if err <= tol { "ok" } else { "ABOVE TOLERANCE" }
}

/// The forward per iteration against the bandwidth bound, and the Python peers on the
/// same scores, for one size and precision (`fo`, `ft`: ours and tch at 100 iterations).
fn per_iteration_report(n: usize, dtype: &str, fo: &Measured, ft: &Measured) {
    let bytes = if dtype == "f64" { 8.0 } else { 4.0 };
    let stream = run_child("stream", "fwd", n, dtype, 1, 5);
    let one = run_child("ours", "fwd", n, dtype, 1, if n >= 4096 { 3 } else { 5 });
    let ours_iter = (fo.time_s - one.time_s) / (ITERATIONS - 1) as f64;
    let gbps = ((n + 1) * (n + 1)) as f64 * bytes / stream.time_s / 1e9;
    println!(
        "n={n} {dtype} per iteration: bandwidth bound {:.2} ms ({gbps:.1} GB/s streaming read), \
         ours {:.2} ms ({:.2}x the bound; set-up and first iteration {:.3} s), \
         libtorch (tch) {:.1} ms",
        stream.time_s * 1e3,
        ours_iter * 1e3,
        ours_iter / stream.time_s,
        one.time_s,
        ft.time_s / ITERATIONS as f64 * 1e3,
    );
    let path = std::env::temp_dir().join(format!("sinkhorn_peers_{}_{n}.bin", std::process::id()));
    let path_s = path.to_string_lossy().to_string();
    write_f64(&path_s, &scores(n));
    let plan_path = format!("{path_s}.plan");
    let reps = if n >= 4096 { "1" } else { "3" };
    let iters = ITERATIONS.to_string();
    let n_s = n.to_string();
    let torch_args: Vec<String> = ["torch", &path_s, &n_s, dtype, &iters, reps, &plan_path]
        .iter()
        .map(|a| a.to_string())
        .collect();
    if let Some(py) = python_peer(&torch_args) {
        let agreement = std::fs::read(&plan_path)
            .ok()
            .map(|_| rel_frobenius(&read_f64(&plan_path), &ft.result));
        println!(
            "n={n} {dtype} PyTorch (Python, same libtorch, same code): {py:.3} s for {ITERATIONS} \
             iterations; tch / PyTorch {:.2}x; ours {:.1}x faster than PyTorch{}",
            ft.time_s / py,
            py / fo.time_s,
            agreement.map_or(String::new(), |d| format!(
                "; plan vs tch rel. diff {d:.1e}"
            )),
        );
    }
    if dtype == "f64" {
        let pot_args: Vec<String> = ["pot", &path_s, &n_s, &iters, reps, &plan_path]
            .iter()
            .map(|a| a.to_string())
            .collect();
        if let Some(pot) = python_peer(&pot_args) {
            println!(
                "n={n} POT ot.sinkhorn (exp-domain, f64, no slack, numpy): {pot:.3} s for \
                 {ITERATIONS} iterations = {:.2} ms per iteration; ours (f64, with slack) {:.2} ms",
                pot / ITERATIONS as f64 * 1e3,
                ours_iter * 1e3,
            );
        }
    }
    let _ = std::fs::remove_file(&path);
    let _ = std::fs::remove_file(&plan_path);
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(pos) = args.iter().position(|a| a == "--child") {
        child(&args[pos + 1..]);
        return;
    }
    let sizes: Vec<usize> = std::env::var("SINKHORN_VS_TORCH_SIZES")
        .unwrap_or_else(|_| "1024,4096".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let backward = std::env::var("SINKHORN_VS_TORCH_PASSES").map_or(true, |p| p != "fwd");
    println!("# Sinkhorn with slack: anchorreg-matching vs libtorch ({THREADS} threads each)");
    println!("# {ITERATIONS} iterations; times are the best of the repetitions");
    for &n in &sizes {
        for dtype in ["f64", "f32"] {
            let (bytes, tol) = if dtype == "f64" {
                (8.0, 1e-5)
            } else {
                (4.0, 1e-4)
            };
            let reps = if n >= 4096 { 1 } else { 3 };
            let fo = run_child("ours", "fwd", n, dtype, ITERATIONS, reps);
            let ft = run_child("torch", "fwd", n, dtype, ITERATIONS, reps);
            let fe = rel_frobenius(&fo.result, &ft.result);
            println!(
                "n={n} {dtype} forward: ours {:.4} s, libtorch {:.4} s, speed-up {:.1}x | {} | \
                 rel. diff {fe:.2e} ({})",
                fo.time_s,
                ft.time_s,
                ft.time_s / fo.time_s,
                memory_report(&fo, ft.hwm_mb, ft.start_mb, ft.base_mb),
                verdict(fe, tol),
            );
            per_iteration_report(n, dtype, &fo, &ft);
            drop((fo, ft));
            if !backward {
                let _ = std::io::stdout().flush();
                continue;
            }
            // Autograd keeps ~2 (n+1)^2 tensors per iteration: cap its iterations by memory.
            let per_iter_mb = 2.2 * ((n + 1) * (n + 1)) as f64 * bytes / (1024.0 * 1024.0);
            let budget_mb = mem_available_kb() as f64 / 1024.0 / 3.0;
            let torch_iters = ((budget_mb / per_iter_mb) as usize).clamp(10, ITERATIONS);
            let bo = run_child("ours", "bwd", n, dtype, ITERATIONS, reps);
            let bt = run_child("torch", "bwd", n, dtype, torch_iters, 1);
            let be = rel_frobenius(&bo.result, &bt.result);
            println!(
                "n={n} {dtype} backward: ours {:.4} s (its forward {:.4} s), libtorch autograd \
                 through {torch_iters} iterations {:.4} s (its forward {:.4} s), speed-up {:.1}x | \
                 {} | rel. diff {be:.2e} ({})",
                bo.time_s,
                bo.fwd_time_s,
                bt.time_s,
                bt.fwd_time_s,
                bt.time_s / bo.time_s,
                memory_report(&bo, bt.hwm_mb, bt.start_mb, bt.base_mb),
                verdict(be, tol),
            );
            if torch_iters < ITERATIONS {
                // Time and the memory above the inputs grow linearly with the iterations.
                let scale = ITERATIONS as f64 / torch_iters as f64;
                let hwm = bt.base_mb + (bt.hwm_mb - bt.base_mb) * scale;
                println!(
                    "n={n} {dtype} backward, libtorch extrapolated to {ITERATIONS} iterations: \
                     {:.2} s, speed-up {:.1}x | {}",
                    bt.time_s * scale,
                    bt.time_s * scale / bo.time_s,
                    memory_report(&bo, hwm, bt.start_mb, bt.base_mb),
                );
            }
            let _ = std::io::stdout().flush();
        }
    }
}
