//! Time and peak memory of the anchor-aware attention `Z` as training runs it, forward plus
//! backward, for 3 views at 128x128 and 256x256 inputs (1/2-resolution maps of 4096 and
//! 16384 tokens), on 2 libtorch threads:
//!
//! - `softmax, window queries`: the paper's exact softmax for the pixels 50 windows of 7x7
//!   read (`FeatureNetwork::refine_map_at`, chunks of 256 queries; the training default);
//! - `linear, full map`: LoFTR's linear attention over every pixel (`refine`, the option);
//! - `softmax, full map`: the exact softmax with every pixel a query (128 only: at 256 the
//!   backward would keep 3 x 16384^2 floats, 3 GiB), what the query restriction avoids.
//!
//! Each configuration runs in a child process (this executable re-run with `--child ...`)
//! so that its peak resident memory (`VmHWM`) is its own; "above start" is the peak minus
//! the resident memory after the inputs and the network were made.
//!
//! Usage: `attention [--reps N]` (any other argument, such as cargo's `--bench`, is
//! ignored).

use std::process::Command;
use std::time::Instant;

use anchorreg_network::{AnchorGeometry, AttentionMode, FeatureNetwork, NetworkConfig};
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

const VIEWS: i64 = 3;
const ANCHORS: i64 = 50;
const WINDOW: i64 = 7;

/// Backbone-shaped features `[3, 128, S/4, S/4]`, points on the `S/2` grid, anchors, and
/// the window pixels of 50 random anchors per view.
struct Inputs {
    features: Tensor,
    points: Tensor,
    point_valid: Tensor,
    anchors: Tensor,
    pixels: Vec<Vec<i64>>,
}

fn inputs(size: i64) -> Inputs {
    tch::manual_seed(0);
    let (quarter, half) = (size / 4, size / 2);
    let opts = (Kind::Float, Device::Cpu);
    let xy = Tensor::rand([VIEWS, 2, half, half], opts) * 2.0 - 1.0;
    let z = Tensor::rand([VIEWS, 1, half, half], opts) * 2.0 + 1.0;
    let points = Tensor::cat(&[xy * &z, z], 1);
    let anchors = Tensor::rand([VIEWS, ANCHORS, 3], opts) * 2.0 + 0.5;
    let centres = Vec::<i64>::try_from(
        Tensor::randint_low(
            WINDOW / 2,
            half - WINDOW / 2,
            [VIEWS, ANCHORS, 2],
            (Kind::Int64, Device::Cpu),
        )
        .flatten(0, -1),
    )
    .expect("centres");
    let pixels = (0..VIEWS as usize)
        .map(|v| {
            let mut list = Vec::new();
            for a in 0..ANCHORS as usize {
                let (cx, cy) = (
                    centres[(v * ANCHORS as usize + a) * 2],
                    centres[(v * ANCHORS as usize + a) * 2 + 1],
                );
                for dy in -WINDOW / 2..=WINDOW / 2 {
                    for dx in -WINDOW / 2..=WINDOW / 2 {
                        list.push((cy + dy) * half + cx + dx);
                    }
                }
            }
            list.sort_unstable();
            list.dedup();
            list
        })
        .collect();
    Inputs {
        features: Tensor::randn([VIEWS, 128, quarter, quarter], opts).set_requires_grad(true),
        point_valid: Tensor::rand([VIEWS, half, half], opts).gt(0.05),
        points,
        anchors,
        pixels,
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Variant {
    SoftmaxWindowQueries,
    LinearFullMap,
    SoftmaxFullMap,
}

impl Variant {
    fn parse(s: &str) -> Self {
        match s {
            "softmax-windows" => Self::SoftmaxWindowQueries,
            "linear-full" => Self::LinearFullMap,
            _ => Self::SoftmaxFullMap,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Self::SoftmaxWindowQueries => "softmax, window queries",
            Self::LinearFullMap => "linear, full map",
            Self::SoftmaxFullMap => "softmax, full map",
        }
    }
}

/// One forward and backward pass of the refinement and the fine descriptors.
fn run_once(net: &FeatureNetwork, x: &Inputs, variant: Variant) -> f64 {
    let geometry = AnchorGeometry {
        points: &x.points,
        point_valid: Some(&x.point_valid),
        anchors: &x.anchors,
        anchor_valid: None,
    };
    let z = match variant {
        Variant::SoftmaxWindowQueries => net.refine_map_at(&x.features, Some(&geometry), &x.pixels),
        _ => net.refine(&x.features, Some(&geometry)),
    }
    .expect("refinement");
    let descriptors = net.fine_descriptors(&z).expect("fine descriptors");
    // The windows' pixels are what the matching reads.
    let mut loss = Tensor::zeros([], (Kind::Float, Device::Cpu));
    for (v, list) in x.pixels.iter().enumerate() {
        let index = Tensor::from_slice(list);
        let rows = descriptors
            .get(v as i64)
            .flatten(1, -1)
            .index_select(1, &index);
        loss += rows.square().mean(Kind::Float);
    }
    let grads = Tensor::run_backward(&[&loss], &[&x.features], false, false);
    std::hint::black_box(&grads);
    loss.double_value(&[])
}

fn child(args: &[String]) {
    let size: i64 = args[0].parse().expect("size");
    let variant = Variant::parse(&args[1]);
    let reps: usize = args[2].parse().expect("reps");
    tch::set_num_threads(2);
    let mut config = NetworkConfig::default();
    config.attention.mode = match variant {
        Variant::LinearFullMap => AttentionMode::Linear,
        _ => AttentionMode::Softmax,
    };
    let net = FeatureNetwork::with_seed(&config, Device::Cpu, 0).expect("network");
    let x = inputs(size);
    let rss_before = status_kib("VmRSS:");
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps {
        let start = Instant::now();
        std::hint::black_box(run_once(&net, &x, variant));
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    let queries: usize = x.pixels.iter().map(Vec::len).sum::<usize>() / x.pixels.len();
    println!(
        "RESULT {:.1} {:.1} {} {} {queries}",
        times[times.len() / 2],
        times[0],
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
        "| input | tokens a view | kernel | queries a view | median ms | min ms | peak above start MiB |"
    );
    println!("|---|---|---|---|---|---|---|");
    let configs = [
        (128, "softmax-windows"),
        (128, "linear-full"),
        (128, "softmax-full"),
        (256, "softmax-windows"),
        (256, "linear-full"),
    ];
    for (size, variant) in configs {
        let output = Command::new(&exe)
            .args(["--child", &size.to_string(), variant, &reps.to_string()])
            .output()
            .expect("child process");
        let stdout = String::from_utf8_lossy(&output.stdout);
        let Some(line) = stdout.lines().find(|l| l.starts_with("RESULT ")) else {
            eprintln!(
                "configuration {size} {variant} failed: {}",
                String::from_utf8_lossy(&output.stderr)
            );
            continue;
        };
        let f: Vec<&str> = line.split_whitespace().skip(1).collect();
        let kib = |s: &str| s.parse::<f64>().unwrap_or(0.0);
        let variant = Variant::parse(variant);
        let queries = if variant == Variant::SoftmaxWindowQueries {
            f[4].to_string()
        } else {
            ((size / 2) * (size / 2)).to_string()
        };
        println!(
            "| {size} px, 3 views | {} | {} | {queries} | {} | {} | {:.0} |",
            (size / 2) * (size / 2),
            variant.name(),
            f[0],
            f[1],
            (kib(f[2]) - kib(f[3])) / 1024.0
        );
    }
}
