//! The ablation end to end on a tiny budget: two variants (one of the paper's method, one
//! SyncMatch baseline) train two steps each at 64x64, are evaluated on a rendered held-out
//! set, and a second run resumes without training or evaluating again.

use std::path::PathBuf;

use crate::common::tiny_config;

use anchorreg_trainer::ablate::{AblationOptions, HeldoutSpec, run_ablation, variant};
use anchorreg_trainer::train::log::read_steps;
use anchorreg_trainer::{Method, TrainConfig};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("anchorreg-ablate-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn two_variants_train_evaluate_and_resume() {
    let _generator = crate::common::lock_generator();
    let out = scratch("e2e");
    let missing = out.join("no-such-peers/summary.json");
    let options = AblationOptions {
        base: tiny_config(),
        out: out.clone(),
        steps: 2,
        // Both steps of Ours-GC learn anchors only (the full step is tested in train.rs);
        // its evaluation runs the whole pipeline all the same.
        warmup: 2,
        variants: vec![variant("ours-gc").unwrap(), variant("syncm").unwrap()],
        heldout: HeldoutSpec {
            scenes: 1,
            frames: 17,
            gap: 8,
        },
        heldout_references: vec![missing.clone()],
        extra: Vec::new(),
        test_time: true,
        device: tch::Device::Cpu,
        seeds: Vec::new(),
        equal_time: false,
    };
    let report = run_ablation(&options).unwrap();
    assert!(out.join("heldout/manifest.json").is_file());
    assert_eq!(report.training.len(), 2);
    for run in &report.training {
        assert_eq!(run.trained.steps, 2, "{}", run.variant);
        assert_eq!(run.seed, 0);
        assert!(run.trained.train_seconds > 0.0, "{}", run.variant);
    }
    let table = &report.tables[0];
    assert_eq!(table.pairs, 2);
    let rows: Vec<(&str, &str)> = table
        .rows
        .iter()
        .map(|r| (r.variant.as_str(), r.path.as_str()))
        .collect();
    assert_eq!(
        rows,
        [
            ("Ours-GC", "training"),
            ("SyncM", "training"),
            ("Ours-GC", "test-time"),
            ("identity", "reference"),
        ]
    );
    for row in &table.rows {
        assert_eq!(row.summary.pairs, 2);
        assert!(row.summary.pose.rotation_deg.mean.is_finite());
    }
    assert!(table.notes.iter().any(|n| n.contains("not found")));
    let md = std::fs::read_to_string(out.join("ablation.md")).unwrap();
    assert!(md.contains("| SyncM | training |"), "{md}");
    assert!(md.contains("R 45°") && md.contains("t 25 cm"), "{md}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("ablation.json")).unwrap()).unwrap();
    assert_eq!(json["schema"], "anchorreg-ablation/2");
    // The SyncMatch run trained the baseline, not the paper's method.
    let syncm = out.join("seed-0/syncm/config.toml");
    let config = TrainConfig::from_toml_file(&syncm).unwrap();
    assert_eq!(config.method, Method::SyncMatch);
    assert!(!config.components.distance_embedding);

    // At the budget: nothing is trained again, and the cached evaluations give the same table.
    let steps_before = read_steps(&out.join("seed-0/ours-gc/steps.jsonl"))
        .unwrap()
        .len();
    let again = run_ablation(&options).unwrap();
    assert_eq!(
        read_steps(&out.join("seed-0/ours-gc/steps.jsonl"))
            .unwrap()
            .len(),
        steps_before
    );
    let means = |r: &anchorreg_trainer::ablate::AblationReport| {
        r.tables[0]
            .rows
            .iter()
            .map(|row| row.summary.pose.translation_cm.mean)
            .collect::<Vec<_>>()
    };
    for (a, b) in means(&again).iter().zip(means(&report)) {
        // Read back from the JSON cache: equal up to the last bit of the decimal text.
        approx::assert_relative_eq!(*a, b, max_relative = 1e-12);
    }

    // A larger budget resumes the runs from their checkpoints.
    let resumed = run_ablation(&AblationOptions {
        steps: 3,
        variants: vec![variant("syncm").unwrap()],
        ..options
    })
    .unwrap();
    assert_eq!(resumed.training[0].trained.steps, 3);
    let steps = read_steps(&out.join("seed-0/syncm/steps.jsonl")).unwrap();
    assert_eq!(steps.iter().map(|s| s.step).collect::<Vec<_>>(), [0, 1, 2]);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn seeds_spread_the_table_and_a_recorded_run_needs_no_checkpoint() {
    let _generator = crate::common::lock_generator();
    let out = scratch("seeds");
    let options = AblationOptions {
        base: tiny_config(),
        out: out.clone(),
        steps: 2,
        warmup: 2,
        variants: vec![variant("ours").unwrap(), variant("syncm").unwrap()],
        heldout: HeldoutSpec {
            scenes: 1,
            frames: 17,
            gap: 8,
        },
        heldout_references: Vec::new(),
        extra: Vec::new(),
        test_time: false,
        device: tch::Device::Cpu,
        seeds: vec![0, 1],
        equal_time: true,
    };
    let report = run_ablation(&options).unwrap();
    let runs: Vec<(&str, u64)> = report
        .training
        .iter()
        .map(|r| (r.variant.as_str(), r.seed))
        .collect();
    assert_eq!(
        runs,
        [
            ("Ours", 0),
            ("SyncM", 0),
            ("SyncM (equal time)", 0),
            ("Ours", 1),
            ("SyncM", 1),
            ("SyncM (equal time)", 1),
        ]
    );
    // The equal-time budget is Ours' seconds over SyncM's median step, and is kept.
    for seed in [0, 1] {
        let dir = out.join(format!("seed-{seed}/syncm-equal-time"));
        let budget: anchorreg_trainer::ablate::EqualTimeBudget =
            serde_json::from_str(&std::fs::read_to_string(dir.join("budget.json")).unwrap())
                .unwrap();
        let trained = &report.training[3 * seed as usize + 2].trained;
        assert_eq!(trained.steps, budget.steps);
        assert!(budget.steps >= 2);
        let expected = (budget.ours_seconds / budget.syncm_seconds_per_step).ceil() as usize;
        assert_eq!(budget.steps, expected.max(2));
    }
    // The seeds trained different networks on the same held-out pairs.
    let losses = |seed: u64| {
        read_steps(&out.join(format!("seed-{seed}/ours/steps.jsonl")))
            .unwrap()
            .iter()
            .map(|s| s.loss)
            .collect::<Vec<_>>()
    };
    assert_ne!(losses(0), losses(1));
    let table = &report.tables[0];
    let rows = anchorreg_trainer::ablate::table::aggregate(table);
    let names: Vec<(&str, usize)> = rows
        .iter()
        .map(|r| (r.variant.as_str(), r.seeds.len()))
        .collect();
    assert_eq!(
        names,
        [
            ("Ours", 2),
            ("SyncM", 2),
            ("SyncM (equal time)", 2),
            ("identity", 0)
        ]
    );
    let md = std::fs::read_to_string(out.join("ablation.md")).unwrap();
    assert!(md.contains("| Ours | training | 2 | "), "{md}");
    assert!(
        md.contains("| Ours (training) | SyncM (equal time) (training) |"),
        "{md}"
    );
    assert!(md.contains("seeds 0, 1"), "{md}");

    // Without its checkpoints a run is a recorded run: nothing trains, the table is the same.
    for seed in [0, 1] {
        for slug in ["ours", "syncm", "syncm-equal-time"] {
            let dir = out.join(format!("seed-{seed}/{slug}/checkpoints"));
            std::fs::remove_dir_all(&dir).unwrap();
        }
    }
    let again = run_ablation(&options).unwrap();
    assert_eq!(losses(0).len(), 2);
    assert!(
        again
            .training
            .iter()
            .all(|r| r.trained.checkpoint.is_none())
    );
    assert_eq!(
        anchorreg_trainer::ablate::markdown(&again),
        anchorreg_trainer::ablate::markdown(&report)
    );
    std::fs::remove_dir_all(&out).unwrap();
}
