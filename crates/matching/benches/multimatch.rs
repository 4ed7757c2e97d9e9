//! Cycle-consistent multi-matching at training sizes: `k = 6` frames of 1024 coarse
//! points (universe `d = 64` and `d = 256`, dense soft matchings sparsified inside the
//! timed call) and of 4096 points (`d = 64`, already sparse input: fifteen dense
//! 4096 x 4096 plans would take 2 GB).
//!
//! Inputs: 80% of each frame's points belong to a common universe of `0.8 * m` points
//! (each frame observes a random 80% of it), the rest are frame-private; every true
//! pairwise match is present with 10% pointing to a random point instead, plus three
//! low-mass entries per row (the spread of a soft plan).

#[path = "../tests/it/common/synthetic.rs"]
mod synthetic;

use std::hint::black_box;

use anchorreg_matching::multimatch::{
    DensePairwise, MultiMatchOptions, SparseBlock, Sparsify, multi_match, multi_match_dense,
};
use criterion::{Criterion, criterion_group, criterion_main};
use synthetic::{Synthetic, SyntheticSpec};

fn problem(m: usize, seed: u64) -> Synthetic {
    let universe = m; // observed at 0.8 -> 0.8 m shared points per frame
    synthetic::synthetic(SyntheticSpec {
        frames: 6,
        universe,
        observe: 0.8,
        outliers: m / 5,
        wrong: 0.1,
        missing: 0.0,
        spread: 3,
        seed,
    })
}

fn densify(s: &Synthetic) -> Vec<Vec<f64>> {
    s.pairs
        .iter()
        .map(|p| {
            let mut d = vec![0.0; p.block.rows * p.block.cols];
            for r in 0..p.block.rows {
                for (c, v) in p.block.row(r) {
                    d[r * p.block.cols + c] = v;
                }
            }
            d
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("multimatch");
    group.sample_size(10);

    let s = problem(1024, 1);
    let dense = densify(&s);
    let views: Vec<DensePairwise<'_>> = s
        .pairs
        .iter()
        .zip(&dense)
        .map(|(p, v)| DensePairwise {
            i: p.i,
            j: p.j,
            values: v,
        })
        .collect();
    // The sparsification alone, and the pipeline on the already sparse input.
    group.bench_function("sparsify_15x1024x1024", |b| {
        b.iter(|| {
            views
                .iter()
                .map(|v| {
                    let (m, n) = (s.frame_sizes[v.i], s.frame_sizes[v.j]);
                    SparseBlock::from_dense(black_box(v.values), m, n, Sparsify::default()).unwrap()
                })
                .collect::<Vec<_>>()
        })
    });
    let opts = MultiMatchOptions::new(64);
    group.bench_function(format!("6x{}_d64_sparse", s.frame_sizes[0]), |b| {
        b.iter(|| multi_match(black_box(&s.frame_sizes), black_box(&s.pairs), &opts).unwrap())
    });
    for d in [64, 256] {
        let opts = MultiMatchOptions::new(d);
        group.bench_function(format!("6x{}_d{d}_dense", s.frame_sizes[0]), |b| {
            b.iter(|| {
                multi_match_dense(
                    black_box(&s.frame_sizes),
                    black_box(&views),
                    Sparsify::default(),
                    &opts,
                )
                .unwrap()
            })
        });
    }

    let s = problem(4096, 2);
    let opts = MultiMatchOptions::new(64);
    group.bench_function(format!("6x{}_d64_sparse", s.frame_sizes[0]), |b| {
        b.iter(|| multi_match(black_box(&s.frame_sizes), black_box(&s.pairs), &opts).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
