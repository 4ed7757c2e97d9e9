//! Seeded tests of the multi-matching pipeline.

use approx::assert_relative_eq;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::sparse::{SparseBlock, Sparsify};
use super::*;

fn random_block(rng: &mut ChaCha8Rng, rows: usize, cols: usize, density: f64) -> SparseBlock {
    let mut t = Vec::new();
    for r in 0..rows {
        for c in 0..cols {
            if rng.random_bool(density) {
                t.push((r, c, rng.random_range(0.0..1.0)));
            }
        }
    }
    SparseBlock::from_triplets(rows, cols, &t).unwrap()
}

fn to_dense(b: &SparseBlock) -> Vec<f64> {
    let mut d = vec![0.0; b.rows * b.cols];
    for r in 0..b.rows {
        for (c, v) in b.row(r) {
            d[r * b.cols + c] = v;
        }
    }
    d
}

#[test]
fn sparsify_keeps_top_k_above_threshold() {
    let dense = [0.5, 0.005, 0.9, 0.2, /* row 1 */ 0.0, 0.0, 0.0, 0.3];
    let b = SparseBlock::from_dense(
        &dense,
        2,
        4,
        Sparsify {
            top_k: 2,
            threshold: 0.01,
        },
    )
    .unwrap();
    assert_eq!(b.row(0).collect::<Vec<_>>(), vec![(0, 0.5), (2, 0.9)]);
    assert_eq!(b.row(1).collect::<Vec<_>>(), vec![(3, 0.3)]);
    assert_eq!(b.get(0, 1), 0.0);
}

#[test]
fn transpose_and_product_match_dense() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let b = random_block(&mut rng, 13, 7, 0.3);
    let t = b.transpose();
    let (db, dt) = (to_dense(&b), to_dense(&t));
    for r in 0..13 {
        for c in 0..7 {
            assert_eq!(db[r * 7 + c], dt[c * 13 + r]);
        }
    }
    let p = 3;
    let x: Vec<f64> = (0..7 * p).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut out = vec![0.0; 13 * p];
    b.mul_dense(&x, p, &mut out);
    for r in 0..13 {
        for q in 0..p {
            let want: f64 = (0..7).map(|c| db[r * 7 + c] * x[c * p + q]).sum();
            // The product reads x in f32 (see `mul_dense`).
            assert_relative_eq!(out[r * p + q], want, epsilon = 1e-6);
        }
    }
}

#[test]
fn assembled_matrix_is_symmetric_with_identity_diagonal() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let sizes = [4, 6, 5];
    let pairs = vec![
        PairwiseMatching {
            i: 0,
            j: 1,
            block: random_block(&mut rng, 4, 6, 0.4),
        },
        PairwiseMatching {
            i: 1,
            j: 2,
            block: random_block(&mut rng, 6, 5, 0.4),
        },
    ];
    let (w, offsets) = assemble(&sizes, &pairs);
    assert_eq!(offsets, vec![0, 4, 10, 15]);
    let d = to_dense(&w);
    let n = 15;
    for r in 0..n {
        assert_eq!(d[r * n + r], 1.0);
        let cols: Vec<usize> = w.row(r).map(|e| e.0).collect();
        assert!(cols.windows(2).all(|c| c[0] < c[1]), "sorted columns");
        for c in 0..n {
            assert_eq!(d[r * n + c], d[c * n + r]);
        }
    }
    assert_eq!(d[4 + 2], pairs[0].block.get(0, 2));
    // Frames 0 and 2 share no pair: their blocks are empty.
    for r in 0..4 {
        for c in 10..15 {
            assert_eq!(d[r * n + c], 0.0);
        }
    }
}

#[test]
fn subspace_iteration_matches_dense_eigenvalues() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    // Block structure with a clear gap: 5 frames x 100 points, 30 consistent groups.
    let sizes = [100usize; 5];
    let group: Vec<Vec<Option<usize>>> = (0..5)
        .map(|_| {
            (0..100)
                .map(|p| if p < 30 { Some(p) } else { None })
                .collect()
        })
        .collect();
    let mut pairs = Vec::new();
    for i in 0..5 {
        for j in i + 1..5 {
            let mut t = Vec::new();
            for p in 0..100 {
                if let Some(u) = group[i][p] {
                    t.push((p, u, rng.random_range(0.6..1.0)));
                }
                t.push((p, rng.random_range(0..100), rng.random_range(0.0..0.1)));
            }
            pairs.push(PairwiseMatching {
                i,
                j,
                block: SparseBlock::from_triplets(100, 100, &t).unwrap(),
            });
        }
    }
    let _ = &sizes;
    let (w, _) = assemble(&sizes, &pairs);
    let d = 30;
    let sub = eigen::top_eigenpairs(&w, d, 8, 200, 1e-10, 7).unwrap();
    assert!(sub.iterations > 0);
    let dense = {
        let n = w.rows;
        let mut m = faer::Mat::<f64>::zeros(n, n);
        for r in 0..n {
            for (c, v) in w.row(r) {
                m[(r, c)] = v;
            }
        }
        m.self_adjoint_eigenvalues(faer::Side::Lower).unwrap()
    };
    let n = w.rows;
    for t in 0..d {
        assert_relative_eq!(sub.values[t], dense[n - 1 - t], max_relative = 1e-6);
    }
    // Ritz vectors are orthonormal eigenvectors: |W v - theta v| small.
    let mut wv = vec![0.0; n * d];
    w.mul_dense(&sub.vectors, d, &mut wv);
    for t in 0..d {
        let res: f64 = (0..n)
            .map(|r| (wv[r * d + t] - sub.values[t] * sub.vectors[r * d + t]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(res < 1e-3, "residual {res} of pair {t}");
    }
}

#[test]
fn factorization_keeps_rows_non_negative_and_sub_stochastic() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let sizes = [20usize, 20];
    let pairs = vec![PairwiseMatching {
        i: 0,
        j: 1,
        block: random_block(&mut rng, 20, 20, 0.2),
    }];
    let (w, _) = assemble(&sizes, &pairs);
    let d = 5;
    let mut u: Vec<f64> = (0..40 * d).map(|_| rng.random_range(0.0..1.0)).collect();
    nmf::factorize(&w, &mut u, d, 30, 0.0);
    for row in u.chunks_exact(d) {
        assert!(row.iter().all(|&v| v >= 0.0));
        assert!(row.iter().sum::<f64>() <= 1.0 + 1e-12);
    }
}
