//! The VJP of one synchronization step against central finite differences, over graphs
//! whose relative and absolute rotations include near-identity and near-pi angles.

use anchorreg_geometry::numdiff::gradient;
use anchorreg_geometry::sync::{PairwisePose, SyncOptions, ViewGraph};
use anchorreg_geometry::{GeometryError, PoseGrad, Se3, So3};
use nalgebra::{Matrix3, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const PI: f64 = std::f64::consts::PI;

/// A loss `L = sum_j <G_j, R_wc_j> + <g_j, t_wc_j>` with fixed random weights.
struct Loss {
    weights: Vec<PoseGrad>,
}

impl Loss {
    fn new(rng: &mut ChaCha8Rng, n: usize) -> Self {
        let weights = (0..n)
            .map(|_| PoseGrad {
                d_rotation: Matrix3::from_fn(|_, _| rng.random_range(-1.0..1.0)),
                d_translation: Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)),
            })
            .collect();
        Self { weights }
    }

    fn eval(&self, poses: &[Se3]) -> f64 {
        poses
            .iter()
            .zip(&self.weights)
            .map(|(p, w)| {
                p.rotation.matrix().component_mul(&w.d_rotation).sum()
                    + p.translation.dot(&w.d_translation)
            })
            .sum()
    }
}

/// A test case: edges, warm start.
struct Case {
    n: usize,
    edges: Vec<PairwisePose>,
    warm: Vec<Se3>,
}

fn rot(axis: Vector3<f64>, angle: f64) -> So3 {
    So3::exp(&(axis.normalize() * angle))
}

/// Views whose consecutive relative rotations are near pi, near identity and generic,
/// with noisy pairwise poses (so the step is not at a fixed point) and a noisy warm start.
fn case(rng: &mut ChaCha8Rng, n: usize, pairs: &[(usize, usize)], near_pi_warm: bool) -> Case {
    let steps = [PI - 1e-3, 1e-4, 1.3, PI - 1e-2, 0.6, 2.9];
    let mut gt = vec![Se3::identity()];
    for k in 1..n {
        let axis = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0));
        let t = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0));
        let prev = gt[k - 1];
        gt.push(prev * Se3::new(rot(axis, steps[(k - 1) % steps.len()]), t));
    }
    let perturb = |rng: &mut ChaCha8Rng, p: &Se3, s: f64| {
        p.retract(&Vector6::from_fn(|_, _| s * rng.random_range(-1.0..1.0)))
    };
    let edges = pairs
        .iter()
        .map(|&(i, j)| PairwisePose {
            i,
            j,
            t_ij: perturb(rng, &Se3::relative(&gt[i], &gt[j]), 0.05),
            confidence: rng.random_range(0.2..1.0),
        })
        .collect();
    let mut warm: Vec<Se3> = gt.iter().map(|p| perturb(rng, p, 0.05)).collect();
    if near_pi_warm {
        // Warm-start rotations themselves near pi (a gauge change keeps the problem).
        let g = Se3::new(
            rot(Vector3::new(0.2, 1.0, -0.4), PI - 1e-3),
            Vector3::zeros(),
        );
        warm = warm.iter().map(|p| g * *p).collect();
    }
    Case { n, edges, warm }
}

/// Parameters flattened: per edge 9 rotation entries (column-major) + 3 translation, then
/// per edge the confidence, then per view 9 + 3 for the warm start.
fn flatten(c: &Case) -> Vec<f64> {
    let mut x = Vec::new();
    for e in &c.edges {
        x.extend(e.t_ij.rotation.matrix().iter());
        x.extend(e.t_ij.translation.iter());
    }
    x.extend(c.edges.iter().map(|e| e.confidence));
    for p in &c.warm {
        x.extend(p.rotation.matrix().iter());
        x.extend(p.translation.iter());
    }
    x
}

fn pose_from(x: &[f64]) -> Se3 {
    Se3::new(
        So3::from_matrix_unchecked(Matrix3::from_column_slice(&x[..9])),
        Vector3::from_column_slice(&x[9..12]),
    )
}

fn unflatten(c: &Case, x: &[f64]) -> (Vec<PairwisePose>, Vec<Se3>) {
    let m = c.edges.len();
    let edges = c
        .edges
        .iter()
        .enumerate()
        .map(|(e, p)| PairwisePose {
            t_ij: pose_from(&x[12 * e..]),
            confidence: x[12 * m + e],
            ..*p
        })
        .collect();
    let off = 13 * m;
    let warm = (0..c.n).map(|k| pose_from(&x[off + 12 * k..])).collect();
    (edges, warm)
}

fn flatten_grads(g: &anchorreg_geometry::sync::StepGradients) -> Vec<f64> {
    let mut x = Vec::new();
    for p in &g.d_pairwise {
        x.extend(p.d_rotation.iter());
        x.extend(p.d_translation.iter());
    }
    x.extend(g.d_confidence.iter());
    for p in &g.d_warm_start {
        x.extend(p.d_rotation.iter());
        x.extend(p.d_translation.iter());
    }
    x
}

fn check(c: &Case, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let loss = Loss::new(&mut rng, c.n);
    let opts = SyncOptions::default();
    let graph = ViewGraph::new(c.n, &c.edges, &opts).unwrap();
    let analytic = flatten_grads(&graph.step_vjp(&c.warm, &loss.weights).unwrap());
    let f = |x: &[f64]| {
        let (edges, warm) = unflatten(c, x);
        let g = ViewGraph::new(c.n, &edges, &opts).unwrap();
        loss.eval(&g.step(&warm).unwrap())
    };
    let numeric = gradient(f, &flatten(c), 1e-6);
    assert_eq!(analytic.len(), numeric.len());
    for (k, (a, b)) in analytic.iter().zip(&numeric).enumerate() {
        assert!(
            (a - b).abs() <= 1e-6 * (1.0 + b.abs()),
            "parameter {k}: analytic {a}, numeric {b}"
        );
    }
}

fn dense(n: usize) -> Vec<(usize, usize)> {
    (0..n)
        .flat_map(|i| ((i + 1)..n).map(move |j| (i, j)))
        .collect()
}

#[test]
fn dense_graph_matches_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(100);
    let c = case(&mut rng, 4, &dense(4), false);
    check(&c, 1);
}

#[test]
fn sparse_graph_with_missing_pairs_and_reversed_edges() {
    let mut rng = ChaCha8Rng::seed_from_u64(101);
    // Views 0..5, pairs (0,2), (1,4), (3,4)... missing; some edges stored backwards.
    let pairs = [(0, 1), (2, 1), (2, 3), (3, 4), (4, 0), (1, 3)];
    let c = case(&mut rng, 5, &pairs, false);
    check(&c, 2);
}

#[test]
fn near_pi_warm_start_rotations() {
    let mut rng = ChaCha8Rng::seed_from_u64(102);
    let c = case(&mut rng, 4, &[(0, 1), (1, 2), (2, 3), (0, 2), (1, 3)], true);
    check(&c, 3);
}

#[test]
fn two_views_match_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(103);
    for pairs in [[(0, 1)], [(1, 0)]] {
        let c = case(&mut rng, 2, &pairs, false);
        check(&c, 4);
    }
}

#[test]
fn tangent_gradients_match_twist_perturbations() {
    // The trainer perturbs poses on the manifold: d/dxi L(step(T_e Exp(xi))) at xi = 0
    // must equal the Euclidean gradient mapped by PoseGrad::right_tangent.
    let mut rng = ChaCha8Rng::seed_from_u64(104);
    let c = case(&mut rng, 5, &dense(5), false);
    let loss = Loss::new(&mut rng, c.n);
    let opts = SyncOptions::default();
    let graph = ViewGraph::new(c.n, &c.edges, &opts).unwrap();
    let grads = graph.step_vjp(&c.warm, &loss.weights).unwrap();
    for (e, p) in c.edges.iter().enumerate() {
        let f = |xi: &[f64]| {
            let mut edges = c.edges.clone();
            edges[e].t_ij = p.t_ij.retract(&Vector6::from_column_slice(xi));
            let g = ViewGraph::new(c.n, &edges, &opts).unwrap();
            loss.eval(&g.step(&c.warm).unwrap())
        };
        let numeric = gradient(f, &[0.0; 6], 1e-6);
        let analytic = grads.d_pairwise[e].right_tangent(&p.t_ij);
        for k in 0..6 {
            assert!(
                (analytic[k] - numeric[k]).abs() <= 1e-6 * (1.0 + numeric[k].abs()),
                "edge {e} component {k}: {} vs {}",
                analytic[k],
                numeric[k]
            );
        }
    }
}

#[test]
fn zero_confidence_edges_get_a_one_sided_gradient() {
    let mut rng = ChaCha8Rng::seed_from_u64(105);
    let mut c = case(&mut rng, 4, &dense(4), false);
    c.edges[2].confidence = 0.0;
    let loss = Loss::new(&mut rng, c.n);
    let opts = SyncOptions::default();
    let graph = ViewGraph::new(c.n, &c.edges, &opts).unwrap();
    let grads = graph.step_vjp(&c.warm, &loss.weights).unwrap();
    let at = |conf: f64| {
        let mut edges = c.edges.clone();
        edges[2].confidence = conf;
        loss.eval(
            &ViewGraph::new(c.n, &edges, &opts)
                .unwrap()
                .step(&c.warm)
                .unwrap(),
        )
    };
    let h = 1e-6;
    let numeric = (-3.0 * at(0.0) + 4.0 * at(h) - at(2.0 * h)) / (2.0 * h);
    assert!((grads.d_confidence[2] - numeric).abs() < 1e-5 * (1.0 + numeric.abs()));
    // Its pose has no influence at zero confidence.
    assert_eq!(grads.d_pairwise[2], PoseGrad::zeros());
}

#[test]
fn bad_gradients_are_rejected() {
    let mut rng = ChaCha8Rng::seed_from_u64(106);
    let c = case(&mut rng, 3, &dense(3), false);
    let graph = ViewGraph::new(3, &c.edges, &SyncOptions::default()).unwrap();
    assert!(matches!(
        graph.step_vjp(&c.warm, &[PoseGrad::zeros(); 2]),
        Err(GeometryError::LengthMismatch { .. })
    ));
    let mut g = [PoseGrad::zeros(); 3];
    g[1].d_translation.x = f64::NAN;
    assert!(matches!(
        graph.step_vjp(&c.warm, &g),
        Err(GeometryError::NonFiniteAt { index: 1, .. })
    ));
}
