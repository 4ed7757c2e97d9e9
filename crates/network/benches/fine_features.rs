//! The test-time fine descriptors: [`FeatureNetwork::fine_descriptors_at`] (the fused path
//! the registrar calls) against [`FeatureNetwork::refine_at`] followed by
//! [`FeatureNetwork::fine_row_descriptors`] (the rows, then the head), with linear attention
//! and the distance embedding, for one pair (`N = 2` frames), at 128x128
//! and 256x256 inputs (1/4-resolution features of 32^2 and 64^2 cells, 1/2-resolution maps
//! of 64^2 and 128^2 pixels), 64 anchors, 400 centre pixels in frame 0 and 400 windows of
//! 5x5 in frame 1 (their distinct pixels), on 2 libtorch threads, without gradients.
//!
//! Prints the median and the fastest of `--reps N` timed calls of each (default 30, the two
//! alternating call by call) after 3 warm-up calls. Usage:
//! `cargo bench -p anchorreg-network --bench fine_features [-- --reps N] [--only fused]`.

use std::time::Instant;

use anchorreg_network::{AnchorGeometry, AttentionMode, FeatureNetwork, NetworkConfig};
use tch::{Device, Kind, Tensor};

const ANCHORS: i64 = 64;
const MATCHES: i64 = 400;
const WINDOW: i64 = 5;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let reps = args
        .iter()
        .position(|a| a == "--reps")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(30usize);
    let only_fused = args.windows(2).any(|a| a[0] == "--only" && a[1] == "fused");
    tch::set_num_threads(2);
    tch::manual_seed(0);
    let mut config = NetworkConfig::default();
    config.attention.mode = AttentionMode::Linear;
    let net = FeatureNetwork::with_seed(&config, Device::Cpu, 0).expect("network");
    println!(
        "| input | pixels (frame 0 / frame 1) | rows + head median ms | fastest | fused median ms | fastest | fused / rows + head |"
    );
    println!("|---|---|---|---|---|---|---|");
    for size in [128i64, 256] {
        let (h, w) = (size / 4, size / 4);
        let (big_h, big_w) = (2 * h, 2 * w);
        let features = Tensor::randn([2, 128, h, w], (Kind::Float, Device::Cpu));
        let points = Tensor::rand([2, 3, big_h, big_w], (Kind::Float, Device::Cpu)) + 0.5;
        let valid = Tensor::rand([2, big_h, big_w], (Kind::Float, Device::Cpu)).gt(0.1);
        let anchors = Tensor::rand([2, ANCHORS, 3], (Kind::Float, Device::Cpu)) + 0.5;
        let geometry = AnchorGeometry {
            points: &points,
            point_valid: Some(&valid),
            anchors: &anchors,
            anchor_valid: None,
        };
        // Centres on the even pixels of a spread of coarse cells; windows around them.
        let step = (h * w / MATCHES).max(1);
        let cells: Vec<i64> = (0..MATCHES).map(|k| (k * step) % (h * w)).collect();
        let centres: Vec<i64> = cells
            .iter()
            .map(|c| 2 * (c / w) * big_w + 2 * (c % w))
            .collect();
        let mut windows: Vec<i64> = Vec::new();
        for c in &cells {
            let (y, x) = (2 * (c / w), 2 * (c % w));
            for dy in -WINDOW / 2..=WINDOW / 2 {
                for dx in -WINDOW / 2..=WINDOW / 2 {
                    let (yy, xx) = ((y + dy).clamp(0, big_h - 1), (x + dx).clamp(0, big_w - 1));
                    windows.push(yy * big_w + xx);
                }
            }
        }
        windows.sort_unstable();
        windows.dedup();
        let pixels = vec![centres, windows];
        let unfused = || {
            tch::no_grad(|| -> Vec<Tensor> {
                let rows = net
                    .refine_at(&features, Some(&geometry), &pixels)
                    .expect("refine_at");
                rows.iter()
                    .map(|r| net.fine_row_descriptors(r).expect("head"))
                    .collect()
            })
        };
        let fused = || {
            tch::no_grad(|| net.fine_descriptors_at(&features, Some(&geometry), &pixels))
                .expect("fine_descriptors_at")
        };
        for _ in 0..3 {
            unfused();
            fused();
        }
        let time = |f: &dyn Fn() -> Vec<Tensor>| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64() * 1e3
        };
        let (mut rows_head, mut fused_times) = (Vec::new(), Vec::new());
        for _ in 0..reps {
            if !only_fused {
                rows_head.push(time(&unfused));
            }
            fused_times.push(time(&fused));
        }
        let stats = |t: &mut Vec<f64>| {
            t.sort_by(f64::total_cmp);
            t.get(t.len() / 2)
                .map_or((f64::NAN, f64::NAN), |m| (*m, t[0]))
        };
        let (rows_median, rows_fastest) = stats(&mut rows_head);
        let (fused_median, fused_fastest) = stats(&mut fused_times);
        println!(
            "| {size} | {} / {} | {rows_median:.2} | {rows_fastest:.2} | {fused_median:.2} | {fused_fastest:.2} | {:.2} |",
            pixels[0].len(),
            pixels[1].len(),
            fused_median / rows_median,
        );
    }
}
