//! Weighted Kabsch forward and VJP for 500 and 5000 correspondences.

use std::hint::black_box;

use anchorreg_geometry::kabsch::{KabschGrad, kabsch};
use anchorreg_geometry::{PoseGrad, Se3, Twist};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{Matrix3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type Problem = (Vec<Point3<f64>>, Vec<Point3<f64>>, Vec<f64>);

fn problem(n: usize) -> Problem {
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
    let truth = Se3::exp(&Twist::new(0.2, -0.1, 0.3, 0.4, -0.2, 0.9));
    let src: Vec<_> = (0..n)
        .map(|_| {
            Point3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(0.5..4.0),
            )
        })
        .collect();
    let dst = src
        .iter()
        .map(|p| truth.transform_point(p) + Vector3::from_fn(|_, _| rng.random_range(-0.01..0.01)))
        .collect();
    let w = (0..n).map(|_| rng.random_range(0.0..1.0)).collect();
    (src, dst, w)
}

fn bench_kabsch(c: &mut Criterion) {
    let mut group = c.benchmark_group("kabsch");
    for &n in &[500usize, 5000] {
        let (src, dst, w) = problem(n);
        group.throughput(Throughput::Elements(n as u64));
        group.bench_with_input(BenchmarkId::new("forward", n), &n, |b, _| {
            b.iter(|| kabsch(black_box(&src), black_box(&dst), black_box(&w)).unwrap())
        });
        let sol = kabsch(&src, &dst, &w).unwrap();
        let g = PoseGrad {
            d_rotation: Matrix3::from_fn(|r, c| (r as f64) - (c as f64) * 0.5),
            d_translation: Vector3::new(0.3, -0.2, 0.1),
        };
        let mut out = KabschGrad::default();
        group.bench_with_input(BenchmarkId::new("vjp", n), &n, |b, _| {
            b.iter(|| {
                sol.vjp_into(
                    black_box(&src),
                    black_box(&dst),
                    black_box(&w),
                    &g,
                    &mut out,
                )
                .unwrap()
            })
        });
        group.bench_with_input(BenchmarkId::new("forward_and_vjp", n), &n, |b, _| {
            b.iter(|| {
                let s = kabsch(black_box(&src), black_box(&dst), black_box(&w)).unwrap();
                s.vjp_into(&src, &dst, &w, &g, &mut out).unwrap();
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_kabsch);
criterion_main!(benches);
