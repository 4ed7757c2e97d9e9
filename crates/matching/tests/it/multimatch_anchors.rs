//! The registration use of the multi-matching: a universe much smaller than the set of
//! points the frames share (`d = 32` or `64` against about 200 shared points per
//! frame). The universe points observed in every frame are the anchors.

use anchorreg_matching::multimatch::{MultiMatchOptions, multi_match};

use crate::common::synthetic::{SyntheticSpec, precision_recall, synthetic};

#[test]
fn anchors_from_a_small_universe_are_pure() {
    let s = synthetic(SyntheticSpec {
        frames: 6,
        universe: 256,
        observe: 0.8,
        outliers: 51,
        wrong: 0.1,
        missing: 0.0,
        spread: 3,
        seed: 3,
    });
    for d in [32, 64] {
        let mm = multi_match(&s.frame_sizes, &s.pairs, &MultiMatchOptions::new(d)).unwrap();
        assert!(mm.stats.eigen_iterations > 0, "subspace solver used");
        let anchors = mm.anchors(6);
        assert!(
            anchors.len() >= d * 3 / 4,
            "d {d}: {} anchors",
            anchors.len()
        );
        // An anchor is pure when all six members are the same ground-truth point.
        let pure = anchors
            .iter()
            .filter(|&&u| {
                let labels: Vec<_> = mm
                    .members(u)
                    .iter()
                    .enumerate()
                    .map(|(f, p)| p.and_then(|p| s.truth[f][p]))
                    .collect();
                labels[0].is_some() && labels.iter().all(|l| *l == labels[0])
            })
            .count();
        assert!(
            pure as f64 >= 0.85 * anchors.len() as f64,
            "d {d}: {pure} of {} anchors pure",
            anchors.len()
        );
        let (precision, _) = precision_recall(&s.truth, &mm.pairwise);
        assert!(precision >= 0.9, "d {d}: precision {precision}");
    }
}
