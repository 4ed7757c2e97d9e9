//! Multi-matching against ground-truth partial permutations.

use anchorreg_matching::MatchingError;
use anchorreg_matching::multimatch::{
    DensePairwise, MultiMatchOptions, MultiMatching, PairMatches, PairwiseMatching, SparseBlock,
    Sparsify, multi_match, multi_match_dense,
};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::common::synthetic::{Synthetic, SyntheticSpec, precision_recall, synthetic};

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
fn cycle_inconsistent_input_gives_a_cycle_consistent_output_with_the_true_labels() {
    for seed in [5, 6, 7] {
        let s = swapped(spec(0.0, seed), 0.2);
        // The input is one-to-one in every pair but breaks many cycles.
        let k = s.frame_sizes.len();
        let input = input_maps(&s);
        assert!(all_injective(&s.frame_sizes, &input));
        let (checked_in, violated_in) = cycle_violations(&s.frame_sizes, &input);
        assert!(
            violated_in as f64 > 0.2 * checked_in as f64,
            "seed {seed}: input violates only {violated_in} of {checked_in} triplet points"
        );

        let mm = multi_match(&s.frame_sizes, &s.pairs, &MultiMatchOptions::new(40)).unwrap();
        // The output's listed pairwise matches are partial permutations that compose:
        // a -> b -> c agrees with a -> c wherever two of the three are defined.
        let output = maps_from_matches(
            &s.frame_sizes,
            mm.pairwise
                .iter()
                .map(|pm| (pm.i, pm.j, pm.matches.clone())),
        );
        assert!(
            all_injective(&s.frame_sizes, &output),
            "seed {seed}: an output pairwise matching is not one-to-one"
        );
        let (checked, violated) = cycle_violations(&s.frame_sizes, &output);
        assert_eq!(
            violated, 0,
            "seed {seed}: the output breaks {violated} of {checked} triplet points"
        );
        let shared = true_triplet_points(&s.truth);
        assert!(
            checked as f64 >= 0.8 * shared as f64,
            "seed {seed}: only {checked} triplet points of {shared} in the truth"
        );
        for pm in &mm.pairwise {
            assert_eq!(pm.matches, mm.matches(pm.i, pm.j));
        }

        // And it undoes most of the corruption: the true labels up to renaming, and the
        // true pairwise matches.
        let (label_precision, label_recall) = label_recovery(&s.truth, &mm);
        let (precision, recall) = precision_recall(&s.truth, &mm.pairwise);
        let input_matches: Vec<PairMatches> = s
            .pairs
            .iter()
            .map(|p| PairMatches {
                i: p.i,
                j: p.j,
                matches: (0..p.block.rows)
                    .filter_map(|r| input[p.i * k + p.j][r].map(|q| (r, q)))
                    .collect(),
            })
            .collect();
        let (input_precision, input_recall) = precision_recall(&s.truth, &input_matches);
        eprintln!(
            "seed {seed}: input {violated_in}/{checked_in} triplet points broken, \
             pairs {input_precision:.3}/{input_recall:.3}; output {checked} triplet points \
             of {shared}, labels {label_precision:.3}/{label_recall:.3}, pairs \
             {precision:.3}/{recall:.3}"
        );
        // Measured (seeds 5, 6, 7): labels 0.943/0.898, 0.994/0.917, 0.953/0.835; pairs
        // 0.915/0.873, 0.993/0.926, 0.898/0.793 against the input's 0.80 precision.
        assert!(
            label_precision >= 0.88 && label_recall >= 0.75,
            "seed {seed}: label precision {label_precision}, recall {label_recall}"
        );
        assert!(
            precision >= 0.85 && recall >= 0.70,
            "seed {seed}: pairwise precision {precision}, recall {recall}"
        );
        assert!(
            precision >= input_precision + 0.05,
            "seed {seed}: precision {precision}, no better than the input's {input_precision}"
        );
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

/// Per pair `(i, j)` at `i * k + j`, frame `i`'s point `p` to its match in `j`.
type Maps = Vec<Vec<Option<usize>>>;

/// Hard maps `p -> q` of frame `i`'s points into frame `j`, per pair `i < j` (indexed by
/// `pair_index`), from `(p, q)` match lists.
fn maps_from_matches(
    frame_sizes: &[usize],
    lists: impl Iterator<Item = (usize, usize, Vec<(usize, usize)>)>,
) -> Maps {
    let k = frame_sizes.len();
    let mut maps = vec![Vec::new(); k * k];
    for (i, j, matches) in lists {
        let mut m = vec![None; frame_sizes[i]];
        for (p, q) in matches {
            assert!(m[p].is_none(), "({i}, {j}): point {p} matched twice");
            m[p] = Some(q);
        }
        maps[i * k + j] = m;
    }
    maps
}

/// The strong entries (mass >= 0.5, at most one per row here) of the input blocks.
fn input_maps(s: &Synthetic) -> Maps {
    maps_from_matches(
        &s.frame_sizes,
        s.pairs.iter().map(|p| {
            let strong = (0..p.block.rows)
                .flat_map(|r| p.block.row(r).filter(|e| e.1 >= 0.5).map(move |e| (r, e.0)))
                .collect();
            (p.i, p.j, strong)
        }),
    )
}

/// Over all triplets `a < b < c` and points `p` of `a`: `(checked, violated)`, where a
/// triplet point is checked when `a -> b -> c` or both `a -> b` and `a -> c` are defined,
/// and violated when the third map disagrees (`a -> c != b -> c (a -> b)`).
fn cycle_violations(frame_sizes: &[usize], maps: &Maps) -> (usize, usize) {
    let k = frame_sizes.len();
    let (mut checked, mut violated) = (0, 0);
    for a in 0..k {
        for b in a + 1..k {
            for c in b + 1..k {
                let (ab, bc, ac) = (&maps[a * k + b], &maps[b * k + c], &maps[a * k + c]);
                for p in 0..frame_sizes[a] {
                    let Some(q) = ab[p] else { continue };
                    if bc[q].is_some() || ac[p].is_some() {
                        checked += 1;
                        if bc[q] != ac[p] {
                            violated += 1;
                        }
                    }
                }
            }
        }
    }
    (checked, violated)
}

/// Whether every map is injective (a partial permutation, not only a partial function).
fn all_injective(frame_sizes: &[usize], maps: &Maps) -> bool {
    let k = frame_sizes.len();
    (0..k).all(|i| {
        (i + 1..k).all(|j| {
            let mut seen = vec![false; frame_sizes[j]];
            maps[i * k + j]
                .iter()
                .flatten()
                .all(|&q| !std::mem::replace(&mut seen[q], true))
        })
    })
}

/// Exact pairwise partial permutations (plus low-mass spread) in which a fraction `swap`
/// of each pair's true matches have their targets exchanged two by two: every input
/// block stays one-to-one, but `i -> j` no longer agrees with `i -> k -> j` there.
fn swapped(spec: SyntheticSpec, swap: f64) -> Synthetic {
    let mut s = synthetic(SyntheticSpec { wrong: 0.0, ..spec });
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0x5eed);
    for pair in &mut s.pairs {
        let block = &pair.block;
        let mut triplets: Vec<(usize, usize, f64)> = (0..block.rows)
            .flat_map(|r| block.row(r).map(move |(c, v)| (r, c, v)))
            .collect();
        let mut strong: Vec<usize> = (0..triplets.len())
            .filter(|&t| triplets[t].2 >= 0.5)
            .collect();
        strong.shuffle(&mut rng);
        let swaps = ((swap * strong.len() as f64) / 2.0).round() as usize;
        for two in strong.chunks_exact(2).take(swaps) {
            let (x, y) = (two[0], two[1]);
            let (cx, cy) = (triplets[x].1, triplets[y].1);
            triplets[x].1 = cy;
            triplets[y].1 = cx;
        }
        pair.block = SparseBlock::from_triplets(block.rows, block.cols, &triplets).unwrap();
    }
    s
}

/// Recovery of the true universe labels up to renaming: predicted ids are paired one to
/// one with true ids, greedily by the number of points they share; returns
/// `(label precision, label recall)` = shared points over the points the output labels,
/// and over the points whose true id is seen in at least two frames.
fn label_recovery(truth: &[Vec<Option<usize>>], mm: &MultiMatching) -> (f64, f64) {
    let mut shared = std::collections::HashMap::<(usize, usize), usize>::new();
    let mut labelled = 0usize;
    for (frame_truth, frame_labels) in truth.iter().zip(&mm.assignments) {
        for (t, u) in frame_truth.iter().zip(frame_labels) {
            if let Some(u) = *u {
                labelled += 1;
                if let Some(t) = *t {
                    *shared.entry((u, t)).or_default() += 1;
                }
            }
        }
    }
    let mut pairs: Vec<((usize, usize), usize)> = shared.into_iter().collect();
    pairs.sort_by_key(|&((u, t), n)| (std::cmp::Reverse(n), u, t));
    let (mut used_u, mut used_t) = (
        std::collections::HashSet::new(),
        std::collections::HashSet::new(),
    );
    let mut correct = 0usize;
    for ((u, t), n) in pairs {
        if !used_u.contains(&u) && !used_t.contains(&t) {
            used_u.insert(u);
            used_t.insert(t);
            correct += n;
        }
    }
    let mut seen_in = std::collections::HashMap::<usize, usize>::new();
    for frame in truth {
        for t in frame.iter().flatten() {
            *seen_in.entry(*t).or_default() += 1;
        }
    }
    let matchable: usize = seen_in.values().filter(|&&n| n >= 2).sum();
    (
        correct as f64 / labelled.max(1) as f64,
        correct as f64 / matchable.max(1) as f64,
    )
}

/// Triplet points of the ground truth: `(a < b < c, p)` with `p`'s universe id seen in
/// all three frames.
fn true_triplet_points(truth: &[Vec<Option<usize>>]) -> usize {
    let k = truth.len();
    let seen = |f: usize, u: usize| truth[f].contains(&Some(u));
    let mut n = 0;
    for a in 0..k {
        for b in a + 1..k {
            for c in b + 1..k {
                n += truth[a]
                    .iter()
                    .flatten()
                    .filter(|&&u| seen(b, u) && seen(c, u))
                    .count();
            }
        }
    }
    n
}
