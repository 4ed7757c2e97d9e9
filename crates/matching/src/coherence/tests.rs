//! Seeded tests of the spatial-coherence cost and its VJP.

use approx::assert_relative_eq;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::MatchingError;

fn random_points(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| {
            [
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(1.0..3.0),
            ]
        })
        .collect()
}

/// Rodrigues rotation of angle `|w|` about `w / |w|`, then translation.
fn rigid(w: [f64; 3], t: [f64; 3]) -> impl Fn(&[f64; 3]) -> [f64; 3] {
    let th = norm(w);
    let k = if th > 0.0 {
        [w[0] / th, w[1] / th, w[2] / th]
    } else {
        [1.0, 0.0, 0.0]
    };
    move |p: &[f64; 3]| {
        let (s, c) = th.sin_cos();
        let kxp = [
            k[1] * p[2] - k[2] * p[1],
            k[2] * p[0] - k[0] * p[2],
            k[0] * p[1] - k[1] * p[0],
        ];
        let kdp = k[0] * p[0] + k[1] * p[1] + k[2] * p[2];
        let mut out = [0.0; 3];
        for i in 0..3 {
            out[i] = p[i] * c + kxp[i] * s + k[i] * kdp * (1.0 - c) + t[i];
        }
        out
    }
}

/// Rotation examples: identity, near-identity, generic, near-pi.
fn motions() -> Vec<([f64; 3], [f64; 3])> {
    vec![
        ([0.0; 3], [0.0; 3]),
        ([1e-7, -2e-7, 3e-8], [0.01, 0.0, -0.02]),
        ([0.3, -0.5, 0.2], [0.5, 1.0, -2.0]),
        ([std::f64::consts::PI - 1e-6, 0.0, 0.0], [-1.0, 0.2, 0.3]),
        ([0.0, 2.0, 2.2], [3.0, -1.0, 0.5]),
    ]
}

#[test]
fn invariant_to_rigid_motion_of_one_frame() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let pi = random_points(&mut rng, 12);
    let pj = random_points(&mut rng, 9);
    let ai = random_points(&mut rng, 6);
    let aj: Vec<_> = ai
        .iter()
        .map(|a| [a[0] + 0.01, a[1], a[2] - 0.02])
        .collect();
    let blocks = [CoherenceBlock::full(12, 9)];
    let input = CoherenceInput {
        points_i: &pi,
        points_j: &pj,
        anchors_i: &ai,
        anchors_j: &aj,
    };
    let base = coherence_cost(&input, 0.7, &blocks).unwrap();
    for (w, t) in motions() {
        let f = rigid(w, t);
        let pj_m: Vec<_> = pj.iter().map(&f).collect();
        let aj_m: Vec<_> = aj.iter().map(&f).collect();
        let moved = CoherenceInput {
            points_j: &pj_m,
            anchors_j: &aj_m,
            ..input
        };
        let c = coherence_cost(&moved, 0.7, &blocks).unwrap();
        for (x, y) in base.eta[0].iter().zip(&c.eta[0]) {
            assert_relative_eq!(x, y, epsilon = 1e-10);
        }
    }
}

#[test]
fn true_correspondences_are_fully_coherent() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let pi = random_points(&mut rng, 10);
    let ai = random_points(&mut rng, 5);
    let f = rigid([0.4, 0.1, -0.3], [0.2, -0.1, 1.0]);
    let pj: Vec<_> = pi.iter().map(&f).collect();
    let aj: Vec<_> = ai.iter().map(&f).collect();
    let input = CoherenceInput {
        points_i: &pi,
        points_j: &pj,
        anchors_i: &ai,
        anchors_j: &aj,
    };
    let c = coherence_cost(&input, 0.5, &[CoherenceBlock::full(10, 10)]).unwrap();
    for r in 0..10 {
        assert_relative_eq!(c.eta[0][r * 10 + r], -1.0, epsilon = 1e-12);
        for s in 0..10 {
            assert!(c.eta[0][r * 10 + s] >= c.eta[0][r * 10 + r]);
        }
    }
}

#[test]
fn batched_blocks_agree_with_gathered_full_block() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let pi = random_points(&mut rng, 20);
    let pj = random_points(&mut rng, 25);
    let ai = random_points(&mut rng, 4);
    let aj = random_points(&mut rng, 4);
    let input = CoherenceInput {
        points_i: &pi,
        points_j: &pj,
        anchors_i: &ai,
        anchors_j: &aj,
    };
    let full = coherence_cost(&input, 1.3, &[CoherenceBlock::full(20, 25)]).unwrap();
    let blocks = vec![
        CoherenceBlock {
            rows: vec![3, 4, 5],
            cols: vec![0, 7, 24, 1],
        },
        CoherenceBlock {
            rows: vec![19, 4],
            cols: vec![2],
        },
        CoherenceBlock::default(),
    ];
    let batch = coherence_cost(&input, 1.3, &blocks).unwrap();
    for (b, eta) in blocks.iter().zip(&batch.eta) {
        assert_eq!(eta.len(), b.rows.len() * b.cols.len());
        for (ri, &r) in b.rows.iter().enumerate() {
            for (ci, &c) in b.cols.iter().enumerate() {
                assert_eq!(eta[ri * b.cols.len() + ci], full.eta[0][r * 25 + c]);
            }
        }
    }
}

/// `L = sum_b <W_b, eta_b>` for fixed random weights.
fn loss(input: &CoherenceInput<'_>, sigma: f64, blocks: &[CoherenceBlock], w: &[Vec<f64>]) -> f64 {
    let c = coherence_cost(input, sigma, blocks).unwrap();
    c.eta
        .iter()
        .zip(w)
        .map(|(e, w)| e.iter().zip(w).map(|(a, b)| a * b).sum::<f64>())
        .sum()
}

#[test]
fn vjp_matches_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for sigma in [0.4, 1.5, 4.0] {
        let pi = random_points(&mut rng, 7);
        let pj = random_points(&mut rng, 6);
        let ai = random_points(&mut rng, 3);
        let aj = random_points(&mut rng, 3);
        // Overlapping blocks, as overlapping windows produce.
        let blocks = vec![
            CoherenceBlock {
                rows: vec![0, 1, 2, 3],
                cols: vec![0, 1, 2],
            },
            CoherenceBlock {
                rows: vec![2, 3, 4, 5, 6],
                cols: vec![1, 3, 4, 5],
            },
        ];
        let w: Vec<Vec<f64>> = blocks
            .iter()
            .map(|b| {
                (0..b.rows.len() * b.cols.len())
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect()
            })
            .collect();
        let input = CoherenceInput {
            points_i: &pi,
            points_j: &pj,
            anchors_i: &ai,
            anchors_j: &aj,
        };
        let cost = coherence_cost(&input, sigma, &blocks).unwrap();
        let g = coherence_vjp(&input, sigma, &blocks, &cost, &w).unwrap();
        let h = 1e-6;
        let fd_sigma = (loss(&input, sigma + h, &blocks, &w)
            - loss(&input, sigma - h, &blocks, &w))
            / (2.0 * h);
        assert_relative_eq!(g.sigma, fd_sigma, epsilon = 1e-6, max_relative = 1e-5);

        type Pts = Vec<[f64; 3]>;
        let sets: [(&Pts, &Pts); 4] = [
            (&pi, &g.points_i),
            (&pj, &g.points_j),
            (&ai, &g.anchors_i),
            (&aj, &g.anchors_j),
        ];
        for (which, (base, grad)) in sets.into_iter().enumerate() {
            for p in 0..base.len() {
                for c in 0..3 {
                    let eval = |delta: f64| {
                        let mut moved = base.clone();
                        moved[p][c] += delta;
                        let inp = match which {
                            0 => CoherenceInput {
                                points_i: &moved,
                                ..input
                            },
                            1 => CoherenceInput {
                                points_j: &moved,
                                ..input
                            },
                            2 => CoherenceInput {
                                anchors_i: &moved,
                                ..input
                            },
                            _ => CoherenceInput {
                                anchors_j: &moved,
                                ..input
                            },
                        };
                        loss(&inp, sigma, &blocks, &w)
                    };
                    let fd = (eval(h) - eval(-h)) / (2.0 * h);
                    assert_relative_eq!(grad[p][c], fd, epsilon = 1e-6, max_relative = 1e-5);
                }
            }
        }
    }
}

#[test]
fn bad_input_is_rejected() {
    let p = [[0.0, 0.0, 1.0]];
    let a = [[1.0, 0.0, 1.0]];
    let ok = CoherenceInput {
        points_i: &p,
        points_j: &p,
        anchors_i: &a,
        anchors_j: &a,
    };
    let full = [CoherenceBlock::full(1, 1)];
    let nan = [[f64::NAN, 0.0, 1.0]];
    assert_eq!(
        coherence_cost(
            &CoherenceInput {
                points_j: &nan,
                ..ok
            },
            1.0,
            &full
        ),
        Err(MatchingError::NonFinite {
            what: "coherence points_j",
            index: 0
        })
    );
    assert!(matches!(
        coherence_cost(
            &CoherenceInput {
                anchors_j: &[],
                ..ok
            },
            1.0,
            &full
        ),
        Err(MatchingError::ShapeMismatch { .. })
    ));
    assert!(matches!(
        coherence_cost(
            &CoherenceInput {
                anchors_i: &[],
                anchors_j: &[],
                ..ok
            },
            1.0,
            &full
        ),
        Err(MatchingError::Empty { .. })
    ));
    assert!(matches!(
        coherence_cost(&ok, 0.0, &full),
        Err(MatchingError::InvalidParameter { .. })
    ));
    assert!(matches!(
        coherence_cost(&ok, 1.0, &[CoherenceBlock::full(2, 1)]),
        Err(MatchingError::IndexOutOfRange { index: 1, .. })
    ));
    let cost = coherence_cost(&ok, 1.0, &full).unwrap();
    assert!(matches!(
        coherence_vjp(&ok, 1.0, &full, &cost, &[vec![1.0, 2.0]]),
        Err(MatchingError::ShapeMismatch { .. })
    ));
}
