//! SE(3) synchronization: exact recovery, noise and outlier reduction, sparse graphs,
//! two views, missing pairs, typed errors, and agreement with the dense spectral method.

use anchorreg_geometry::metrics::pose_error;
use anchorreg_geometry::sync::reference::spectral_rotations;
use anchorreg_geometry::sync::{PairwisePose, SyncOptions, ViewGraph, synchronize};
use anchorreg_geometry::{GeometryError, Se3, So3};
use nalgebra::{Matrix3, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_pose(rng: &mut ChaCha8Rng, max_angle: f64, max_t: f64) -> Se3 {
    let axis = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize();
    let w = axis * rng.random_range(0.0..max_angle);
    let t = Vector3::from_fn(|_, _| rng.random_range(-max_t..max_t));
    Se3::new(So3::exp(&w), t)
}

/// A handheld-camera trajectory: each view moves 10-30 cm and turns 5-20 degrees from
/// the previous one (ScanNet clips sample frames about that far apart).
fn trajectory(rng: &mut ChaCha8Rng, n: usize) -> Vec<Se3> {
    let mut poses = vec![random_pose(rng, 3.0, 1.0)];
    for k in 1..n {
        let axis = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize();
        let angle = rng.random_range(5f64.to_radians()..20f64.to_radians());
        let dir = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize();
        let step = Se3::new(So3::exp(&(axis * angle)), dir * rng.random_range(0.1..0.3));
        let prev = poses[k - 1];
        poses.push(prev * step);
    }
    poses
}

fn dense_pairs(n: usize) -> Vec<(usize, usize)> {
    (0..n)
        .flat_map(|i| ((i + 1)..n).map(move |j| (i, j)))
        .collect()
}

/// Sequence neighbours: each view linked to the next `k`.
fn sequence_pairs(n: usize, k: usize) -> Vec<(usize, usize)> {
    (0..n)
        .flat_map(|i| ((i + 1)..(i + 1 + k).min(n)).map(move |j| (i, j)))
        .collect()
}

fn exact_edges(t_wc: &[Se3], pairs: &[(usize, usize)], rng: &mut ChaCha8Rng) -> Vec<PairwisePose> {
    pairs
        .iter()
        .map(|&(i, j)| PairwisePose {
            i,
            j,
            t_ij: Se3::relative(&t_wc[i], &t_wc[j]),
            confidence: rng.random_range(0.5..1.0),
        })
        .collect()
}

/// Ground truth in the gauge of view 0.
fn gauge0(t_wc: &[Se3]) -> Vec<Se3> {
    let inv0 = t_wc[0].inverse();
    t_wc.iter().map(|p| inv0 * *p).collect()
}

fn max_pose_diff(a: &[Se3], b: &[Se3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (p.to_matrix4() - q.to_matrix4()).norm())
        .fold(0.0, f64::max)
}

/// Mean rotation (deg) and translation (cm) errors of the relative poses of `pairs`
/// implied by absolute poses, against the ground truth.
fn relative_errors(est: &[Se3], gt: &[Se3], pairs: &[(usize, usize)]) -> (f64, f64) {
    let mut r = 0.0;
    let mut t = 0.0;
    for &(i, j) in pairs {
        let e = pose_error(
            &Se3::relative(&est[i], &est[j]),
            &Se3::relative(&gt[i], &gt[j]),
        )
        .unwrap();
        r += e.rotation_deg;
        t += e.translation_cm;
    }
    (r / pairs.len() as f64, t / pairs.len() as f64)
}

fn noisy(rng: &mut ChaCha8Rng, p: &Se3, rot_sigma: f64, t_sigma: f64) -> Se3 {
    let xi = Vector6::from_fn(|k, _| {
        let s = if k < 3 { t_sigma } else { rot_sigma };
        s * rng.random_range(-1.0..1.0) * 3f64.sqrt()
    });
    p.retract(&xi)
}

mod exact_recovery {
    use super::*;

    #[test]
    fn noiseless_dense_graph() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let gt = trajectory(&mut rng, 8);
        let edges = exact_edges(&gt, &dense_pairs(8), &mut rng);
        let sol = synchronize(8, &edges, &SyncOptions::default()).unwrap();
        assert!(sol.converged);
        assert!(max_pose_diff(&sol.poses, &gauge0(&gt)) < 1e-10);
    }

    #[test]
    fn noiseless_sparse_sequence_graph() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let gt = trajectory(&mut rng, 40);
        let edges = exact_edges(&gt, &sequence_pairs(40, 2), &mut rng);
        let sol = synchronize(40, &edges, &SyncOptions::default()).unwrap();
        assert!(sol.converged);
        assert!(max_pose_diff(&sol.poses, &gauge0(&gt)) < 1e-9);
    }

    #[test]
    fn ground_truth_is_a_fixed_point_of_one_step() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let gt = trajectory(&mut rng, 7);
        for pairs in [dense_pairs(7), sequence_pairs(7, 2)] {
            let graph = ViewGraph::new(
                7,
                &exact_edges(&gt, &pairs, &mut rng),
                &SyncOptions::default(),
            )
            .unwrap();
            // Warm start in an arbitrary gauge: the output is in view 0's.
            let step = graph.step(&gt).unwrap();
            assert!(max_pose_diff(&step, &gauge0(&gt)) < 1e-12);
        }
    }

    #[test]
    fn warm_started_iterations_converge_to_ground_truth() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for (n, pairs) in [(6, dense_pairs(6)), (10, sequence_pairs(10, 2))] {
            let gt = trajectory(&mut rng, n);
            let opts = SyncOptions {
                max_iterations: 3000,
                tolerance: 1e-12,
                ..SyncOptions::default()
            };
            let graph = ViewGraph::new(n, &exact_edges(&gt, &pairs, &mut rng), &opts).unwrap();
            let warm: Vec<Se3> = gt.iter().map(|p| noisy(&mut rng, p, 0.15, 0.1)).collect();
            let before = max_pose_diff(&gauge0(&warm), &gauge0(&gt));
            let sol = graph.solve(Some(&warm), &opts).unwrap();
            assert!(sol.converged, "n = {n}: {sol:?}");
            let after = max_pose_diff(&sol.poses, &gauge0(&gt));
            assert!(
                before > 0.05 && after < 1e-9,
                "n = {n}: {before} -> {after}"
            );
        }
    }

    #[test]
    fn one_view_is_the_identity() {
        let sol = synchronize(1, &[], &SyncOptions::default()).unwrap();
        assert_eq!(sol.poses, vec![Se3::identity()]);
    }
}

mod noisy_input {
    use super::*;

    /// Pairwise poses with noise, `outliers` of them replaced by gross errors at
    /// confidence 0.01. Returns the edges and the inlier pairs.
    fn corrupted(
        rng: &mut ChaCha8Rng,
        gt: &[Se3],
        pairs: &[(usize, usize)],
        outliers: &[usize],
    ) -> Vec<PairwisePose> {
        pairs
            .iter()
            .enumerate()
            .map(|(e, &(i, j))| {
                let truth = Se3::relative(&gt[i], &gt[j]);
                if outliers.contains(&e) {
                    PairwisePose {
                        i,
                        j,
                        t_ij: truth * random_pose(rng, 2.5, 1.0),
                        confidence: 0.01,
                    }
                } else {
                    PairwisePose {
                        i,
                        j,
                        t_ij: noisy(rng, &truth, 3f64.to_radians(), 0.03),
                        confidence: 1.0,
                    }
                }
            })
            .collect()
    }

    fn input_errors(edges: &[PairwisePose], gt: &[Se3], skip: &[usize]) -> (f64, f64) {
        let mut r = 0.0;
        let mut t = 0.0;
        let mut n = 0.0;
        for (e, p) in edges.iter().enumerate().filter(|(e, _)| !skip.contains(e)) {
            let _ = e;
            let err = pose_error(&p.t_ij, &Se3::relative(&gt[p.i], &gt[p.j])).unwrap();
            r += err.rotation_deg;
            t += err.translation_cm;
            n += 1.0;
        }
        (r / n, t / n)
    }

    #[test]
    fn dense_graph_beats_its_inlier_inputs() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        let n = 10;
        let gt = trajectory(&mut rng, n);
        let pairs = dense_pairs(n);
        let outliers = [3, 17, 30, 41];
        let edges = corrupted(&mut rng, &gt, &pairs, &outliers);
        let sol = synchronize(n, &edges, &SyncOptions::default()).unwrap();
        let (in_r, in_t) = input_errors(&edges, &gt, &outliers);
        let (out_r, out_t) = relative_errors(&sol.poses, &gt, &pairs);
        println!(
            "dense N={n}: inlier inputs {in_r:.3} deg {in_t:.3} cm -> synced {out_r:.3} deg {out_t:.3} cm"
        );
        assert!(out_r < 0.6 * in_r, "{out_r} vs {in_r}");
        assert!(out_t < 0.6 * in_t, "{out_t} vs {in_t}");
    }

    #[test]
    fn sparse_sequence_graph_beats_its_inlier_inputs() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 30;
        let gt = trajectory(&mut rng, n);
        let pairs = sequence_pairs(n, 4);
        let outliers = [5, 40, 77];
        let edges = corrupted(&mut rng, &gt, &pairs, &outliers);
        let opts = SyncOptions {
            max_iterations: 1000,
            ..SyncOptions::default()
        };
        let sol = synchronize(n, &edges, &opts).unwrap();
        let (in_r, in_t) = input_errors(&edges, &gt, &outliers);
        let (out_r, out_t) = relative_errors(&sol.poses, &gt, &pairs);
        println!(
            "sparse N={n}: inlier inputs {in_r:.3} deg {in_t:.3} cm -> synced {out_r:.3} deg {out_t:.3} cm"
        );
        assert!(out_r < 0.8 * in_r, "{out_r} vs {in_r}");
        assert!(out_t < 0.8 * in_t, "{out_t} vs {in_t}");
    }

    #[test]
    fn one_warm_started_step_reduces_the_error_of_the_warm_start() {
        // The trainer's use: one step from the pairwise chaining.
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let n = 6;
        let gt = trajectory(&mut rng, n);
        let pairs = dense_pairs(n);
        let edges = corrupted(&mut rng, &gt, &pairs, &[]);
        let graph = ViewGraph::new(n, &edges, &SyncOptions::default()).unwrap();
        let warm = graph.spanning_tree_poses();
        let stepped = graph.step(&warm).unwrap();
        let (w_r, w_t) = relative_errors(&warm, &gt, &pairs);
        let (s_r, s_t) = relative_errors(&stepped, &gt, &pairs);
        assert!(s_r < w_r && s_t < w_t, "{w_r} {w_t} -> {s_r} {s_t}");
    }

    #[test]
    fn power_iteration_agrees_with_the_dense_spectral_rotations() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let n = 9;
        let gt = trajectory(&mut rng, n);
        let pairs = dense_pairs(n);
        let exact = ViewGraph::new(
            n,
            &exact_edges(&gt, &pairs, &mut rng),
            &SyncOptions::default(),
        )
        .unwrap();
        let spectral = spectral_rotations(&exact).unwrap();
        for (s, g) in spectral.iter().zip(gauge0(&gt)) {
            assert!((s.matrix() - g.rotation.matrix()).norm() < 1e-9);
        }
        let edges = corrupted(&mut rng, &gt, &pairs, &[]);
        let graph = ViewGraph::new(n, &edges, &SyncOptions::default()).unwrap();
        let spectral = spectral_rotations(&graph).unwrap();
        let power = graph.solve(None, &SyncOptions::default()).unwrap();
        for (k, (s, p)) in spectral.iter().zip(&power.poses).enumerate() {
            let deg = anchorreg_geometry::metrics::rotation_error_deg(s, &p.rotation).unwrap();
            assert!(deg < 0.5, "view {k}: {deg} deg apart");
        }
    }
}

mod graph_shapes {
    use super::*;

    #[test]
    fn two_views_fall_back_to_the_pairwise_pose() {
        let mut rng = ChaCha8Rng::seed_from_u64(20);
        let gt = trajectory(&mut rng, 2);
        let g0 = gauge0(&gt);
        for (i, j) in [(0, 1), (1, 0)] {
            let edges = [PairwisePose {
                i,
                j,
                t_ij: Se3::relative(&gt[i], &gt[j]),
                confidence: 0.3,
            }];
            let graph = ViewGraph::new(2, &edges, &SyncOptions::default()).unwrap();
            let sol = graph.solve(None, &SyncOptions::default()).unwrap();
            assert!(max_pose_diff(&sol.poses, &g0) < 1e-12);
            // A warm start does not change the two-view answer.
            let warm = [
                random_pose(&mut rng, 3.0, 1.0),
                random_pose(&mut rng, 3.0, 1.0),
            ];
            assert!(max_pose_diff(&graph.step(&warm).unwrap(), &g0) < 1e-12);
        }
    }

    #[test]
    fn zero_confidence_edges_are_ignored() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let n = 7;
        let gt = trajectory(&mut rng, n);
        // A sparse graph with pairs missing, then the same graph plus garbage edges at
        // confidence zero on some of the missing pairs.
        let pairs = sequence_pairs(n, 2);
        let base: Vec<PairwisePose> = exact_edges(&gt, &pairs, &mut rng)
            .into_iter()
            .map(|mut p| {
                p.t_ij = noisy(&mut rng, &p.t_ij, 0.05, 0.05);
                p
            })
            .collect();
        let mut extended = base.clone();
        for (i, j) in [(0, 5), (1, 6), (2, 6)] {
            extended.push(PairwisePose {
                i,
                j,
                t_ij: random_pose(&mut rng, 3.0, 5.0),
                confidence: 0.0,
            });
        }
        let opts = SyncOptions::default();
        let a = synchronize(n, &base, &opts).unwrap();
        let b = synchronize(n, &extended, &opts).unwrap();
        assert!(max_pose_diff(&a.poses, &b.poses) < 1e-12);
    }

    #[test]
    fn edge_direction_does_not_matter() {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let n = 6;
        let gt = trajectory(&mut rng, n);
        let edges: Vec<PairwisePose> = exact_edges(&gt, &dense_pairs(n), &mut rng)
            .into_iter()
            .map(|mut p| {
                p.t_ij = noisy(&mut rng, &p.t_ij, 0.05, 0.05);
                p
            })
            .collect();
        let flipped: Vec<PairwisePose> = edges
            .iter()
            .enumerate()
            .map(|(e, p)| {
                if e % 2 == 0 {
                    PairwisePose {
                        i: p.j,
                        j: p.i,
                        t_ij: p.t_ij.inverse(),
                        confidence: p.confidence,
                    }
                } else {
                    *p
                }
            })
            .collect();
        let opts = SyncOptions::default();
        let a = synchronize(n, &edges, &opts).unwrap();
        let b = synchronize(n, &flipped, &opts).unwrap();
        assert!(max_pose_diff(&a.poses, &b.poses) < 1e-10);
    }
}

mod typed_errors {
    use super::*;

    fn edge(i: usize, j: usize, c: f64) -> PairwisePose {
        PairwisePose {
            i,
            j,
            t_ij: Se3::new(So3::identity(), Vector3::new(0.1, 0.0, 0.0)),
            confidence: c,
        }
    }

    fn build(n: usize, edges: &[PairwisePose]) -> Result<ViewGraph, GeometryError> {
        ViewGraph::new(n, edges, &SyncOptions::default())
    }

    #[test]
    fn disconnected_graphs_name_the_isolated_views() {
        let edges = [edge(0, 1, 1.0), edge(1, 2, 1.0), edge(3, 4, 1.0)];
        assert_eq!(
            build(6, &edges).unwrap_err(),
            GeometryError::DisconnectedViews {
                isolated: vec![3, 4, 5]
            }
        );
        // A zero-confidence edge does not connect.
        let edges = [edge(0, 1, 1.0), edge(1, 2, 0.0)];
        assert_eq!(
            build(3, &edges).unwrap_err(),
            GeometryError::DisconnectedViews { isolated: vec![2] }
        );
    }

    #[test]
    fn non_finite_and_invalid_edges_are_rejected() {
        let mut bad = edge(1, 2, 1.0);
        bad.t_ij.translation.y = f64::NAN;
        assert_eq!(
            build(3, &[edge(0, 1, 1.0), bad]).unwrap_err(),
            GeometryError::NonFiniteAt {
                what: "pairwise pose",
                index: 1
            }
        );
        let mut bad = edge(0, 1, 1.0);
        bad.t_ij.rotation = So3::from_matrix_unchecked(Matrix3::from_element(f64::INFINITY));
        assert!(matches!(
            build(2, &[bad]),
            Err(GeometryError::NonFiniteAt { index: 0, .. })
        ));
        assert!(matches!(
            build(2, &[edge(0, 1, f64::NAN)]),
            Err(GeometryError::NonFiniteAt {
                what: "pairwise confidence",
                index: 0
            })
        ));
        assert!(matches!(
            build(2, &[edge(0, 1, -1.0)]),
            Err(GeometryError::InvalidValue { .. })
        ));
        assert!(matches!(
            build(2, &[edge(0, 2, 1.0)]),
            Err(GeometryError::InvalidEdge { edge: 0, .. })
        ));
        assert!(matches!(
            build(2, &[edge(1, 1, 1.0)]),
            Err(GeometryError::InvalidEdge { .. })
        ));
        assert_eq!(
            build(3, &[edge(0, 1, 1.0), edge(1, 2, 1.0), edge(1, 0, 1.0)]).unwrap_err(),
            GeometryError::DuplicateEdge {
                first: 0,
                second: 2,
                i: 1,
                j: 0
            }
        );
        assert!(matches!(
            build(0, &[]),
            Err(GeometryError::EmptyInput { .. })
        ));
        let opts = SyncOptions {
            self_weight: -0.1,
            ..SyncOptions::default()
        };
        assert!(matches!(
            ViewGraph::new(2, &[edge(0, 1, 1.0)], &opts),
            Err(GeometryError::InvalidValue { .. })
        ));
    }

    #[test]
    fn bad_warm_starts_are_rejected() {
        let graph = build(3, &[edge(0, 1, 1.0), edge(1, 2, 1.0)]).unwrap();
        assert!(matches!(
            graph.step(&[Se3::identity(); 2]),
            Err(GeometryError::LengthMismatch { .. })
        ));
        let mut warm = [Se3::identity(); 3];
        warm[2].translation.x = f64::NAN;
        assert!(matches!(
            graph.step(&warm),
            Err(GeometryError::NonFiniteAt { index: 2, .. })
        ));
        assert!(matches!(
            graph.solve(Some(&warm), &SyncOptions::default()),
            Err(GeometryError::NonFiniteAt { index: 2, .. })
        ));
    }
}

mod sparse_spectral {
    use super::*;

    #[test]
    fn noiseless_sequence_is_recovered_exactly() {
        let mut rng = ChaCha8Rng::seed_from_u64(30);
        let n = 60;
        let gt = trajectory(&mut rng, n);
        let graph = ViewGraph::new(
            n,
            &exact_edges(&gt, &sequence_pairs(n, 2), &mut rng),
            &SyncOptions::default(),
        )
        .unwrap();
        let sol = graph.solve_spectral(&SyncOptions::default()).unwrap();
        assert!(sol.converged, "{sol:?}");
        assert!(max_pose_diff(&sol.poses, &gauge0(&gt)) < 1e-8);
    }

    #[test]
    fn matches_the_dense_eigensolution_where_power_iteration_has_not_converged() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let n = 120;
        let gt = trajectory(&mut rng, n);
        let pairs = sequence_pairs(n, 2);
        let edges: Vec<PairwisePose> = pairs
            .iter()
            .map(|&(i, j)| PairwisePose {
                i,
                j,
                t_ij: noisy(&mut rng, &Se3::relative(&gt[i], &gt[j]), 0.03, 0.02),
                confidence: rng.random_range(0.5..1.0),
            })
            .collect();
        let opts = SyncOptions::default();
        let graph = ViewGraph::new(n, &edges, &opts).unwrap();
        let sol = graph.solve_spectral(&opts).unwrap();
        assert!(sol.converged, "{sol:?}");
        let dense = spectral_rotations(&graph).unwrap();
        let dist = |poses: &[Se3]| {
            poses
                .iter()
                .zip(&dense)
                .map(|(p, d)| (p.rotation.matrix() - d.matrix()).norm())
                .fold(0.0, f64::max)
        };
        let power = graph.solve(None, &opts).unwrap();
        let (d_spec, d_pow) = (dist(&sol.poses), dist(&power.poses));
        println!(
            "N={n} chain: max distance to the eigensolution: sparse spectral {d_spec:.2e}, power (100 steps) {d_pow:.2e}"
        );
        assert!(d_spec < 1e-6, "{d_spec}");
        assert!(!power.converged && d_pow > 1e-3, "{d_pow}");
    }

    #[test]
    fn translations_are_the_least_squares_solution() {
        // Exact rotations, noisy translations: the residual gradient at the answer vanishes.
        let mut rng = ChaCha8Rng::seed_from_u64(32);
        let n = 8;
        let gt = trajectory(&mut rng, n);
        let pairs = sequence_pairs(n, 3);
        let edges: Vec<PairwisePose> = pairs
            .iter()
            .map(|&(i, j)| {
                let mut t = Se3::relative(&gt[i], &gt[j]);
                t.translation += Vector3::from_fn(|_, _| rng.random_range(-0.05..0.05));
                PairwisePose {
                    i,
                    j,
                    t_ij: t,
                    confidence: rng.random_range(0.5..1.0),
                }
            })
            .collect();
        let graph = ViewGraph::new(n, &edges, &SyncOptions::default()).unwrap();
        let sol = graph.solve_spectral(&SyncOptions::default()).unwrap();
        // X_k = inv(T_wc_k); gradient of sum c |t_j - R_j R_i^T t_i - t_ij|^2 w.r.t. t_k.
        let x: Vec<Se3> = sol.poses.iter().map(|p| p.inverse()).collect();
        let mut grad = vec![Vector3::zeros(); n];
        for p in &edges {
            let rel = *x[p.j].rotation.matrix() * x[p.i].rotation.matrix().transpose();
            let r = x[p.j].translation - rel * x[p.i].translation - p.t_ij.translation;
            grad[p.j] += p.confidence * r;
            grad[p.i] -= p.confidence * rel.transpose() * r;
        }
        for g in &grad[1..] {
            assert!(g.norm() < 1e-10, "{g}");
        }
    }
}
