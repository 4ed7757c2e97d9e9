//! Precision and recall of the multi-matching over noise levels 0..40% of wrong
//! pairwise matches (run with `--nocapture` to print the table recorded in
//! docs/method.md).

use anchorreg_matching::multimatch::{MultiMatchOptions, multi_match};

use crate::common::synthetic::{SyntheticSpec, precision_recall, synthetic};

/// Mean precision and recall over three seeds.
fn curve_point(wrong: f64, missing: f64) -> (f64, f64) {
    let seeds = 3;
    let mut acc = (0.0, 0.0);
    for seed in 0..seeds {
        let s = synthetic(SyntheticSpec {
            frames: 6,
            universe: 40,
            observe: 0.7,
            outliers: 16,
            wrong,
            missing,
            spread: 2,
            seed: 100 + seed,
        });
        let mm = multi_match(&s.frame_sizes, &s.pairs, &MultiMatchOptions::new(40)).unwrap();
        let (p, r) = precision_recall(&s.truth, &mm.pairwise);
        acc.0 += p;
        acc.1 += r;
    }
    (acc.0 / seeds as f64, acc.1 / seeds as f64)
}

#[test]
fn precision_recall_over_noise_levels() {
    println!(
        "| wrong matches | precision | recall | precision (30% of matches dropped) | recall (30% dropped) |"
    );
    println!("|---|---|---|---|---|");
    let mut rows = Vec::new();
    for wrong in [0.0, 0.1, 0.2, 0.3, 0.4] {
        let (p, r) = curve_point(wrong, 0.0);
        let (pd, rd) = curve_point(wrong, 0.3);
        println!(
            "| {:.0}% | {p:.3} | {r:.3} | {pd:.3} | {rd:.3} |",
            wrong * 100.0
        );
        rows.push((wrong, p, r));
    }
    for &(wrong, p, r) in &rows {
        if wrong <= 0.2 + 1e-12 {
            assert!(p >= 0.9 && r >= 0.9, "{wrong}: {p} {r}");
        }
    }
    // Clean input is recovered exactly.
    assert!(rows[0].1 > 0.999 && rows[0].2 > 0.999, "{:?}", rows[0]);
}
