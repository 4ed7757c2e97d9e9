//! Time and peak memory of the feature network's forward and forward+backward passes for
//! clips of 2 and 6 frames at 128x128 and 256x256, on 2 libtorch threads.
//!
//! Each configuration runs in a child process (this executable re-run with `--child ...`) so
//! that its peak resident memory (`VmHWM` of `/proc/self/status`) is its own. The parent
//! prints one Markdown table row per configuration.
//!
//! Usage: `network [--reps N]` (any other argument, such as cargo's `--bench`, is ignored).

use std::process::Command;
use std::time::Instant;

use anchorreg_network::{AttentionMode, FeatureNetwork, NetworkConfig};
use tch::{Device, Kind, Tensor};

/// A line of `/proc/self/status` in KiB (`VmHWM`, `VmRSS`); 0 where unavailable.
fn status_kib(key: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(key))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        })
        .unwrap_or(0)
}

#[derive(Clone, Copy, PartialEq)]
enum Pass {
    Forward,
    ForwardBackward,
}

#[derive(Clone, Copy, PartialEq)]
enum Refinement {
    /// `Z_i` over the full 1/2-resolution map (linear attention).
    FullMap,
    /// `Z_i` in 7x7 windows around 32 anchors per frame (exact softmax, 1568 tokens).
    Windows,
}

struct Inputs {
    images: Tensor,
    points: Tensor,
    point_valid: Tensor,
    anchors: Tensor,
    centers: Tensor,
}

fn inputs(frames: i64, size: i64, anchors: i64) -> Inputs {
    let h = size / 2;
    let opts = (Kind::Float, Device::Cpu);
    let xy = Tensor::rand([frames, 2, h, h], opts) * 2.0 - 1.0;
    let z = Tensor::rand([frames, 1, h, h], opts) * 2.0 + 1.0;
    let points = Tensor::cat(&[xy * &z, z], 1);
    let centers = Tensor::randint(h, [frames, anchors, 2], (Kind::Int64, Device::Cpu));
    let index = centers.select(2, 1) * h + centers.select(2, 0);
    let flat = points.view([frames, 3, h * h]).permute([0, 2, 1]);
    let anchor_points = flat.gather(
        1,
        &index.unsqueeze(-1).expand([frames, anchors, 3], false),
        false,
    );
    Inputs {
        images: Tensor::rand([frames, 3, size, size], opts),
        point_valid: Tensor::rand([frames, h, h], opts).gt(0.05),
        points,
        anchors: anchor_points,
        centers,
    }
}

/// One pass; returns a scalar to keep the work observable.
fn run_once(net: &FeatureNetwork, x: &Inputs, pass: Pass, refinement: Refinement) -> f64 {
    let geometry = anchorreg_network::AnchorGeometry {
        points: &x.points,
        point_valid: Some(&x.point_valid),
        anchors: &x.anchors,
        anchor_valid: None,
    };
    let body = || {
        let train = pass == Pass::ForwardBackward;
        let backbone = net.extract(&x.images, train).expect("backbone");
        let coarse = net
            .coarse_descriptors(&backbone.features)
            .expect("coarse descriptors");
        let fine = match refinement {
            Refinement::FullMap => net.refine(&backbone.features, Some(&geometry)),
            Refinement::Windows => net
                .refine_windows(&backbone.features, Some(&geometry), &x.centers, 7)
                .map(|w| w.features),
        }
        .expect("refinement");
        let fine = net.fine_descriptors(&fine).expect("fine descriptors");
        coarse.mean(Kind::Float) + fine.mean(Kind::Float)
    };
    match pass {
        Pass::Forward => tch::no_grad(body).double_value(&[]),
        Pass::ForwardBackward => {
            for var in net.trainable_variables() {
                let mut grad = var.grad();
                if grad.defined() {
                    let _ = grad.zero_();
                }
            }
            let loss = body();
            loss.backward();
            loss.double_value(&[])
        }
    }
}

fn child(args: &[String]) {
    let frames: i64 = args[0].parse().expect("frames");
    let size: i64 = args[1].parse().expect("size");
    let pass = if args[2] == "fwd" {
        Pass::Forward
    } else {
        Pass::ForwardBackward
    };
    let refinement = if args[3] == "full" {
        Refinement::FullMap
    } else {
        Refinement::Windows
    };
    let reps: usize = args[4].parse().expect("reps");
    tch::set_num_threads(2);
    let mut config = NetworkConfig::default();
    config.attention.mode = match refinement {
        Refinement::FullMap => AttentionMode::Linear,
        Refinement::Windows => AttentionMode::Softmax,
    };
    let net = FeatureNetwork::with_seed(&config, Device::Cpu, 0).expect("network");
    let x = inputs(frames, size, 32);
    let rss_before = status_kib("VmRSS:");
    run_once(&net, &x, pass, refinement);
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps {
        let start = Instant::now();
        std::hint::black_box(run_once(&net, &x, pass, refinement));
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let min = times[0];
    println!(
        "RESULT {median:.1} {min:.1} {} {}",
        status_kib("VmHWM:"),
        rss_before
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--child") {
        child(&args[i + 1..]);
        return;
    }
    let reps: usize = args
        .iter()
        .position(|a| a == "--reps")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let exe = std::env::current_exe().expect("current executable");
    println!(
        "| frames | size | refinement | pass | median ms | min ms | peak RSS MiB | RSS before MiB |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let mut configs = Vec::new();
    for (frames, size) in [(2, 128), (6, 128), (2, 256), (6, 256)] {
        for pass in ["fwd", "fwdbwd"] {
            configs.push((frames, size, "full", pass));
        }
    }
    for pass in ["fwd", "fwdbwd"] {
        configs.push((6, 256, "windows", pass));
    }
    for (frames, size, refinement, pass) in configs {
        let output = Command::new(&exe)
            .args([
                "--child",
                &frames.to_string(),
                &size.to_string(),
                pass,
                refinement,
            ])
            .arg(reps.to_string())
            .output()
            .expect("child process");
        let stdout = String::from_utf8_lossy(&output.stdout);
        let Some(line) = stdout.lines().find(|l| l.starts_with("RESULT ")) else {
            eprintln!(
                "configuration {frames}x{size} {refinement} {pass} failed: {}",
                String::from_utf8_lossy(&output.stderr)
            );
            continue;
        };
        let f: Vec<&str> = line.split_whitespace().skip(1).collect();
        let mib = |s: &str| s.parse::<f64>().unwrap_or(0.0) / 1024.0;
        let pass_name = if pass == "fwd" {
            "forward"
        } else {
            "forward+backward"
        };
        let refinement_name = if refinement == "full" {
            "full map, linear"
        } else {
            "32 windows 7x7, softmax"
        };
        println!(
            "| {frames} | {size} | {refinement_name} | {pass_name} | {} | {} | {:.0} | {:.0} |",
            f[0],
            f[1],
            mib(f[2]),
            mib(f[3])
        );
    }
}
