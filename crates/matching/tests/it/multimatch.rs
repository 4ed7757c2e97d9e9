//! Multi-matching against ground-truth partial permutations.

use anchorreg_matching::MatchingError;
use anchorreg_matching::multimatch::{
    DensePairwise, MultiMatchOptions, PairwiseMatching, SparseBlock, Sparsify, multi_match,
    multi_match_dense,
};

use crate::common::synthetic::{SyntheticSpec, precision_recall, synthetic};

/// Six frames over a universe of 40 points; each frame misses 30% of them (partial
/// permutations) and holds 16 points of its own; `wrong` of the ground-truth pairwise
/// matches point to a random point instead.
fn spec(wrong: f64, seed: u64) -> SyntheticSpec {
    SyntheticSpec {
        frames: 6,
        universe: 40,
        observe: 0.7,
        outliers: 16,
        wrong,
        missing: 0.0,
        spread: 2,
        seed,
    }
}

#[test]
fn recovers_noisy_partial_matchings() {
    for seed in 0..3 {
        let s = synthetic(spec(0.2, seed));
        let mm = multi_match(&s.frame_sizes, &s.pairs, &MultiMatchOptions::new(40)).unwrap();
        let (precision, recall) = precision_recall(&s.truth, &mm.pairwise);
        assert!(
            precision >= 0.9 && recall >= 0.9,
            "seed {seed}: precision {precision}, recall {recall}"
        );
    }
}

#[test]
fn output_is_cycle_consistent() {
    let s = synthetic(spec(0.2, 5));
    let mm = multi_match(&s.frame_sizes, &s.pairs, &MultiMatchOptions::new(40)).unwrap();
    let k = s.frame_sizes.len();
    let as_map = |i: usize, j: usize| -> Vec<Option<usize>> {
        let mut m = vec![None; s.frame_sizes[i]];
        for (p, q) in mm.matches(i, j) {
            m[p] = Some(q);
        }
        m
    };
    let mut checked = 0;
    for a in 0..k {
        for b in 0..k {
            for c in 0..k {
                if a == b || b == c || a == c {
                    continue;
                }
                let (ab, bc, ac) = (as_map(a, b), as_map(b, c), as_map(a, c));
                for p in 0..s.frame_sizes[a] {
                    // Whenever a -> b -> c is defined it agrees with a -> c.
                    if let Some(q) = ab[p]
                        && let Some(r) = bc[q]
                    {
                        assert_eq!(ac[p], Some(r), "triplet ({a}, {b}, {c}) point {p}");
                        checked += 1;
                    }
                }
            }
        }
    }
    assert!(checked > 100);
    // The listed pairwise matches are the same as composing through the universe.
    for pm in &mm.pairwise {
        assert_eq!(pm.matches, mm.matches(pm.i, pm.j));
    }
}

#[test]
fn exact_input_is_recovered_exactly() {
    let mut sp = spec(0.0, 9);
    sp.spread = 0;
    let s = synthetic(sp);
    let mm = multi_match(&s.frame_sizes, &s.pairs, &MultiMatchOptions::new(40)).unwrap();
    let (precision, recall) = precision_recall(&s.truth, &mm.pairwise);
    assert_eq!((precision, recall), (1.0, 1.0));
    assert!(mm.cycle_error < 1e-12, "cycle error {}", mm.cycle_error);
    assert!(mm.residual < 0.5, "residual {}", mm.residual);
    // Anchors: universe points seen by every frame come first.
    let anchors = mm.anchors(6);
    assert_eq!(anchors, (0..anchors.len()).collect::<Vec<_>>());
    for &u in &anchors {
        assert!(mm.members(u).iter().all(Option::is_some));
    }
}

#[test]
fn two_frames_are_handled() {
    let mut sp = spec(0.1, 2);
    sp.frames = 2;
    let s = synthetic(sp);
    let mm = multi_match(&s.frame_sizes, &s.pairs, &MultiMatchOptions::new(40)).unwrap();
    assert_eq!(mm.pairwise.len(), 1);
    // With two frames no cycle can correct a match: the result should be the strong
    // input matches themselves.
    let block = &s.pairs[0].block;
    let strong: Vec<(usize, usize)> = (0..block.rows)
        .flat_map(|r| block.row(r).filter(|e| e.1 >= 0.5).map(move |e| (r, e.0)))
        .collect();
    let found = &mm.pairwise[0].matches;
    assert!(found.iter().all(|m| strong.contains(m)));
    assert!(
        found.len() as f64 >= 0.85 * strong.len() as f64,
        "{} of {}",
        found.len(),
        strong.len()
    );
    assert!(mm.frames_observed.iter().all(|&c| c == 2));
}

#[test]
fn larger_problem_uses_the_subspace_solver() {
    let s = synthetic(SyntheticSpec {
        frames: 6,
        universe: 120,
        observe: 0.7,
        outliers: 40,
        wrong: 0.2,
        missing: 0.0,
        spread: 3,
        seed: 4,
    });
    let mm = multi_match(&s.frame_sizes, &s.pairs, &MultiMatchOptions::new(120)).unwrap();
    assert!(mm.stats.eigen_iterations > 0);
    let (precision, recall) = precision_recall(&s.truth, &mm.pairwise);
    assert!(precision >= 0.9 && recall >= 0.9, "{precision} {recall}");
}

#[test]
fn dense_entry_point_sparsifies() {
    let s = synthetic(spec(0.2, 1));
    let dense: Vec<Vec<f64>> = s
        .pairs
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
        .collect();
    let views: Vec<DensePairwise<'_>> = s
        .pairs
        .iter()
        .zip(&dense)
        .map(|(p, d)| DensePairwise {
            i: p.i,
            j: p.j,
            values: d,
        })
        .collect();
    let opts = MultiMatchOptions::new(40);
    let a = multi_match_dense(&s.frame_sizes, &views, Sparsify::default(), &opts).unwrap();
    let b = multi_match(&s.frame_sizes, &s.pairs, &opts).unwrap();
    assert_eq!(a.pairwise, b.pairwise);
}

#[test]
fn bad_input_is_rejected() {
    let block = SparseBlock::from_triplets(2, 2, &[(0, 0, 1.0)]).unwrap();
    let pair = |i, j, block: &SparseBlock| PairwiseMatching {
        i,
        j,
        block: block.clone(),
    };
    let o = MultiMatchOptions::new(2);
    assert!(matches!(
        multi_match(&[], &[], &o),
        Err(MatchingError::Empty { .. })
    ));
    assert_eq!(
        multi_match(&[2, 0], &[], &o),
        Err(MatchingError::EmptyFrame { frame: 1 })
    );
    assert_eq!(
        multi_match(&[2, 2], &[pair(0, 1, &block)], &MultiMatchOptions::new(3)),
        Err(MatchingError::InvalidUniverse {
            universe: 3,
            largest_frame: 2
        })
    );
    assert!(matches!(
        multi_match(&[2, 3], &[pair(0, 1, &block)], &o),
        Err(MatchingError::ShapeMismatch { .. })
    ));
    assert!(matches!(
        multi_match(&[2, 2], &[pair(1, 0, &block)], &o),
        Err(MatchingError::ShapeMismatch { .. })
    ));
    assert!(matches!(
        multi_match(&[2, 2], &[pair(0, 2, &block)], &o),
        Err(MatchingError::IndexOutOfRange { .. })
    ));
    assert!(matches!(
        multi_match(&[2, 2], &[pair(0, 1, &block), pair(0, 1, &block)], &o),
        Err(MatchingError::ShapeMismatch { .. })
    ));
    let mut nan = block.clone();
    nan.values[0] = f64::NAN;
    assert!(matches!(
        multi_match(&[2, 2], &[pair(0, 1, &nan)], &o),
        Err(MatchingError::NonFinite { .. })
    ));
    let mut broken = block.clone();
    broken.row_ptr = vec![0, 1, 0];
    assert!(matches!(
        multi_match(&[2, 2], &[pair(0, 1, &broken)], &o),
        Err(MatchingError::ShapeMismatch { .. })
    ));
    let mut neg = block.clone();
    neg.values[0] = -1.0;
    assert!(matches!(
        multi_match(&[2, 2], &[pair(0, 1, &neg)], &o),
        Err(MatchingError::InvalidParameter { .. })
    ));
    assert!(matches!(
        SparseBlock::from_dense(&[1.0, f64::INFINITY], 1, 2, Sparsify::default()),
        Err(MatchingError::NonFinite { index: 1, .. })
    ));
}
