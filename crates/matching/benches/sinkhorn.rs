//! Sinkhorn with slack on `n x n` score matrices: the fast forward (100 iterations and to
//! tolerance, f64 and f32), the log-domain reference at the smallest size, and the implicit
//! backward pass.
//!
//! Score matrices: a planted partial permutation (three quarters of the rows have one
//! column scoring +4), uniform noise in `[-1, 1]` elsewhere, dustbin score 1. Sinkhorn
//! converges on these (tolerance 1e-6 is reached in well under 100 iterations).

use std::hint::black_box;

use anchorreg_matching::hard_match::mutual_best_augmented;
use anchorreg_matching::sinkhorn::{
    BackwardOptions, PlanGradient, SinkhornOptions, SinkhornProblem, sinkhorn, sinkhorn_backward,
    sinkhorn_into, sinkhorn_into_with_mutual_best, sinkhorn_log,
};
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SIZES: [usize; 3] = [256, 1024, 4096];
const DUSTBIN: f64 = 1.0;

fn scores(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut s: Vec<f64> = (0..n * n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut perm: Vec<usize> = (0..n).collect();
    perm.shuffle(&mut rng);
    for i in 0..(3 * n / 4) {
        s[i * n + perm[i]] += 4.0;
    }
    s
}

fn forward(c: &mut Criterion) {
    let mut group = c.benchmark_group("sinkhorn_forward");
    for &n in &SIZES {
        group.sample_size(if n >= 4096 { 10 } else { 20 });
        let s = scores(n, 1);
        let s32: Vec<f32> = s.iter().map(|x| *x as f32).collect();
        let p64 = SinkhornProblem::new(&s, n, n, DUSTBIN);
        let p32 = SinkhornProblem::new(&s32, n, n, DUSTBIN as f32);
        let fixed = SinkhornOptions::fixed(100);
        let tol = SinkhornOptions::to_tolerance(1e-6, 1000);
        let used = sinkhorn(&p64, &tol).map(|o| o.iterations).unwrap_or(0);
        println!("n = {n}: tolerance 1e-6 reached after {used} iterations (f64)");
        group.bench_with_input(BenchmarkId::new("f64_100_iterations", n), &n, |b, _| {
            b.iter(|| black_box(sinkhorn(&p64, &fixed).unwrap()))
        });
        group.bench_with_input(BenchmarkId::new("f64_to_1e-6", n), &n, |b, _| {
            b.iter(|| black_box(sinkhorn(&p64, &tol).unwrap()))
        });
        group.bench_with_input(BenchmarkId::new("f32_100_iterations", n), &n, |b, _| {
            b.iter(|| black_box(sinkhorn(&p32, &fixed).unwrap()))
        });
        // The registrar's coarse matching: 3 iterations in f32 into a reused plan buffer,
        // where the log-domain set-up dominates.
        let three = SinkhornOptions::to_tolerance(1e-5, 3);
        let mut buffer = Vec::new();
        group.bench_with_input(
            BenchmarkId::new("f32_3_iterations_reused", n),
            &n,
            |b, _| {
                b.iter(|| {
                    let out = sinkhorn_into(&p32, &three, std::mem::take(&mut buffer)).unwrap();
                    buffer = black_box(out.plan);
                })
            },
        );
        // The same, then its mutual best matches: by a second pass over the plan, and
        // found in the pass that writes it.
        group.bench_with_input(
            BenchmarkId::new("f32_3_iterations_then_mutual_scan", n),
            &n,
            |b, _| {
                b.iter(|| {
                    let out = sinkhorn_into(&p32, &three, std::mem::take(&mut buffer)).unwrap();
                    black_box(mutual_best_augmented(&out.plan, n, n, 0.0));
                    buffer = black_box(out.plan);
                })
            },
        );
        group.bench_with_input(
            BenchmarkId::new("f32_3_iterations_with_mutual_best", n),
            &n,
            |b, _| {
                b.iter(|| {
                    let (out, matches) = sinkhorn_into_with_mutual_best(
                        &p32,
                        &three,
                        std::mem::take(&mut buffer),
                        0.0,
                    )
                    .unwrap();
                    black_box(matches);
                    buffer = black_box(out.plan);
                })
            },
        );
        if n <= 256 {
            group.bench_with_input(BenchmarkId::new("f64_log_reference_100", n), &n, |b, _| {
                b.iter(|| black_box(sinkhorn_log(&p64, &fixed).unwrap()))
            });
        }
    }
    group.finish();
}

fn backward(c: &mut Criterion) {
    let mut group = c.benchmark_group("sinkhorn_backward");
    for &n in &SIZES {
        group.sample_size(if n >= 4096 { 10 } else { 20 });
        let s = scores(n, 1);
        let fwd = sinkhorn(
            &SinkhornProblem::new(&s, n, n, DUSTBIN),
            &SinkhornOptions::fixed(100),
        )
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let w: Vec<f64> = (0..fwd.plan.len())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let opts = BackwardOptions::default();
        let g = sinkhorn_backward(&fwd, PlanGradient::Augmented(&w), &opts).unwrap();
        println!(
            "n = {n}: backward solver iterations {}, residual {:.1e}",
            g.solver_iterations, g.residual
        );
        group.bench_with_input(BenchmarkId::new("f64", n), &n, |b, _| {
            b.iter(|| {
                black_box(sinkhorn_backward(&fwd, PlanGradient::Augmented(&w), &opts).unwrap())
            })
        });
    }
    group.finish();
}

criterion_group!(benches, forward, backward);
criterion_main!(benches);
