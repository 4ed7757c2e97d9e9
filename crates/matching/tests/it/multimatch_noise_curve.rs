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
    // Floors about 0.03 under the values measured (and quoted in docs/method.md), per
    // noise level: (precision, recall, precision 30% dropped, recall 30% dropped).
    // Measured: 0%: 1.000 1.000 1.000 0.945; 10%: 0.980 0.972 0.938 0.856; 20%: 0.950
    // 0.928 0.801 0.684; 30%: 0.791 0.795 0.518 0.433; 40%: 0.658 0.677 0.350 0.300.
    let floors = [
        (0.0, [0.999, 0.999, 0.97, 0.92]),
        (0.1, [0.95, 0.94, 0.91, 0.83]),
        (0.2, [0.92, 0.90, 0.77, 0.65]),
        (0.3, [0.76, 0.76, 0.49, 0.40]),
        (0.4, [0.63, 0.64, 0.32, 0.27]),
    ];
    let mut failures = Vec::new();
    for (wrong, floor) in floors {
        let (p, r) = curve_point(wrong, 0.0);
        let (pd, rd) = curve_point(wrong, 0.3);
        println!(
            "| {:.0}% | {p:.3} | {r:.3} | {pd:.3} | {rd:.3} |",
            wrong * 100.0
        );
        let names = [
            "precision",
            "recall",
            "precision (30% dropped)",
            "recall (30% dropped)",
        ];
        for ((name, value), floor) in names.iter().zip([p, r, pd, rd]).zip(floor) {
            if value < floor {
                failures.push(format!(
                    "{:.0}% wrong: {name} {value:.3} < {floor}",
                    wrong * 100.0
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("; "));
}
