//! SE(3) synchronization of N = 6, 64, 256, 1024 views on dense (all pairs) and sparse
//! (each view linked to its 4 sequence neighbours, 2 on each side) view graphs:
//!
//! - `step`: one warm-started projected power-iteration step (the trainer's use);
//! - `step_vjp`: its vector-Jacobian product;
//! - `solve`: spanning-tree cold start plus steps to convergence (at most 100);
//! - `solve_spectral`: the sparse shift-invert spectral solver (sparse graphs, and dense
//!   ones up to N = 256 where the factorization fills in);
//! - `dense_eigen`: the baseline, faer's dense self-adjoint eigendecomposition of the same
//!   `3N x 3N` rotation block matrix (assembly included), skipped at N = 1024 where one
//!   decomposition of the 3072 x 3072 matrix takes seconds.

use std::hint::black_box;

use anchorreg_geometry::metrics::rotation_error_deg;
use anchorreg_geometry::sync::reference::{rotation_block_matrix, spectral_rotations};
use anchorreg_geometry::sync::{PairwisePose, SyncOptions, ViewGraph};
use anchorreg_geometry::{PoseGrad, Se3, So3};
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use faer::Side;
use nalgebra::{Matrix3, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SIZES: [usize; 4] = [6, 64, 256, 1024];

/// The largest N for which the dense eigendecomposition baseline runs.
const DENSE_EIGEN_MAX_N: usize = 256;

fn trajectory(rng: &mut ChaCha8Rng, n: usize) -> Vec<Se3> {
    let mut poses = vec![Se3::identity()];
    for k in 1..n {
        let axis = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize();
        let angle = rng.random_range(0.1..0.35);
        let dir = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize();
        let step = Se3::new(So3::exp(&(axis * angle)), dir * rng.random_range(0.1..0.3));
        let prev = poses[k - 1];
        poses.push(prev * step);
    }
    poses
}

fn pairs(n: usize, dense: bool) -> Vec<(usize, usize)> {
    let reach = if dense { n } else { 2 };
    (0..n)
        .flat_map(|i| ((i + 1)..(i + 1 + reach).min(n)).map(move |j| (i, j)))
        .collect()
}

/// A graph with 2 degree / 2 cm noise on every pairwise pose, and a warm start with the
/// same noise on every absolute pose.
fn problem(n: usize, dense: bool) -> (ViewGraph, Vec<Se3>, Vec<Se3>) {
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64 + dense as u64);
    let gt = trajectory(&mut rng, n);
    let noise = |rng: &mut ChaCha8Rng| {
        Vector6::from_fn(|k, _| {
            let s = if k < 3 { 0.02 } else { 2f64.to_radians() };
            s * rng.random_range(-1.0..1.0)
        })
    };
    let edges: Vec<PairwisePose> = pairs(n, dense)
        .into_iter()
        .map(|(i, j)| PairwisePose {
            i,
            j,
            t_ij: Se3::relative(&gt[i], &gt[j]).retract(&noise(&mut rng)),
            confidence: rng.random_range(0.5..1.0),
        })
        .collect();
    let warm = gt.iter().map(|p| p.retract(&noise(&mut rng))).collect();
    let graph = ViewGraph::new(n, &edges, &SyncOptions::default()).unwrap();
    (graph, warm, gt)
}

/// Mean rotation error in degrees of camera-to-world rotations against the ground truth
/// (view 0 at the identity in both).
fn mean_rotation_error(est: &[So3], gt: &[Se3]) -> f64 {
    est.iter()
        .zip(gt)
        .map(|(e, g)| rotation_error_deg(e, &g.rotation).unwrap())
        .sum::<f64>()
        / est.len() as f64
}

fn bench_sync(c: &mut Criterion) {
    for dense in [false, true] {
        let name = if dense { "sync_dense" } else { "sync_sparse4" };
        let mut group = c.benchmark_group(name);
        group.sample_size(10);
        for &n in &SIZES {
            let (graph, warm, gt) = problem(n, dense);
            group.bench_with_input(BenchmarkId::new("step", n), &n, |b, _| {
                b.iter(|| graph.step(black_box(&warm)).unwrap())
            });
            let grads: Vec<PoseGrad> = (0..n)
                .map(|k| PoseGrad {
                    d_rotation: Matrix3::from_fn(|r, c| (r + k) as f64 * 0.1 - c as f64 * 0.2),
                    d_translation: Vector3::new(0.3, -0.2, 0.1 * k as f64),
                })
                .collect();
            group.bench_with_input(BenchmarkId::new("step_vjp", n), &n, |b, _| {
                b.iter(|| graph.step_vjp(black_box(&warm), black_box(&grads)).unwrap())
            });
            let opts = SyncOptions::default();
            let sol = graph.solve(None, &opts).unwrap();
            let tree: Vec<So3> = graph
                .spanning_tree_poses()
                .iter()
                .map(|p| p.rotation)
                .collect();
            let power: Vec<So3> = sol.poses.iter().map(|p| p.rotation).collect();
            eprintln!(
                "{name} N={n}: solve ran {} steps, converged {}, last change {:.2e}; \
                 mean rotation error: spanning tree {:.3} deg, solve {:.3} deg",
                sol.iterations,
                sol.converged,
                sol.last_change,
                mean_rotation_error(&tree, &gt),
                mean_rotation_error(&power, &gt),
            );
            group.bench_with_input(BenchmarkId::new("solve", n), &n, |b, _| {
                b.iter(|| graph.solve(None, black_box(&opts)).unwrap())
            });
            if !dense || n <= DENSE_EIGEN_MAX_N {
                let spec = graph.solve_spectral(&opts).unwrap();
                let spec_rot: Vec<So3> = spec.poses.iter().map(|p| p.rotation).collect();
                eprintln!(
                    "{name} N={n}: solve_spectral ran {} iterations, converged {}, \
                     last change {:.2e}; mean rotation error {:.3} deg",
                    spec.iterations,
                    spec.converged,
                    spec.last_change,
                    mean_rotation_error(&spec_rot, &gt),
                );
                group.bench_with_input(BenchmarkId::new("solve_spectral", n), &n, |b, _| {
                    b.iter(|| graph.solve_spectral(black_box(&opts)).unwrap())
                });
            }
            if n <= DENSE_EIGEN_MAX_N {
                group.bench_with_input(BenchmarkId::new("dense_eigen", n), &n, |b, _| {
                    b.iter(|| {
                        let s = rotation_block_matrix(black_box(&graph));
                        s.self_adjoint_eigen(Side::Lower).unwrap()
                    })
                });
                // Not timed: the baseline and the power iteration agree.
                let spectral = spectral_rotations(&graph).unwrap();
                let worst = spectral
                    .iter()
                    .zip(&sol.poses)
                    .map(|(s, p)| (s.matrix() - p.rotation.matrix()).norm())
                    .fold(0.0, f64::max);
                eprintln!(
                    "{name} N={n}: max |R_spectral - R_power|_F = {worst:.2e}; \
                     spectral mean rotation error {:.3} deg",
                    mean_rotation_error(&spectral, &gt)
                );
            }
        }
        group.finish();
    }
}

criterion_group!(benches, bench_sync);
criterion_main!(benches);
