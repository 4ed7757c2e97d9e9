//! `anchorreg eval` end to end on a tiny rendered set (the layout `anchorreg render`
//! writes, several scenes): the training-time path of a SyncMatch checkpoint read from its
//! run directory, merged summaries, and clear errors for a model of unknown configuration.

use std::path::PathBuf;

use anchorreg_trainer::ablate::ensure_rendered;
use anchorreg_trainer::eval::{EvalSummary, PairRecord, read_summaries};
use anchorreg_trainer::train::Trainer;
use anchorreg_trainer::{Method, TrainConfig};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("anchorreg-eval-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn eval(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_anchorreg"))
        .arg("eval")
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn a_syncmatch_run_evaluates_by_its_training_path_on_a_rendered_set() {
    let dir = scratch("syncm");
    let set = dir.join("set");
    ensure_rendered(&set, 5, 2, 9, 128).unwrap();
    let mut config = TrainConfig::cpu();
    config.method = Method::SyncMatch;
    config.components.distance_embedding = false;
    config.data.image_size = 64;
    let run = dir.join("run");
    // A checkpoint at step 0 carries the configuration like any other.
    std::fs::create_dir_all(&run).unwrap();
    Trainer::new(&config, tch::Device::Cpu)
        .unwrap()
        .save_checkpoint(&run)
        .unwrap();
    let out = dir.join("out");
    let (s, r, o) = (
        set.to_str().unwrap(),
        run.to_str().unwrap(),
        out.to_str().unwrap(),
    );
    let first = eval(&[
        "--dataset",
        s,
        "--gap",
        "8",
        "--checkpoint",
        r,
        "--pipeline",
        "training",
        "--out",
        o,
    ]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let summaries = read_summaries(&out).unwrap();
    assert_eq!(
        summaries
            .iter()
            .map(|s| (s.method.as_str(), s.pairs))
            .collect::<Vec<_>>(),
        [("sync-match", 2), ("identity", 2)]
    );
    let records: Vec<PairRecord> =
        serde_json::from_str(&std::fs::read_to_string(out.join("pairs.json")).unwrap()).unwrap();
    let scenes: Vec<_> = records
        .iter()
        .map(|r| r.sequence.clone().unwrap())
        .collect();
    assert_eq!(scenes, ["scene-0000", "scene-0001"]);
    assert!(records.iter().all(|r| r.error.rotation_deg.is_finite()));

    // The summary merges into another evaluation's tables as extra rows.
    let renamed: Vec<EvalSummary> = summaries
        .into_iter()
        .map(|mut s| {
            s.method = format!("{}-earlier", s.method);
            s
        })
        .collect();
    let earlier = dir.join("earlier.json");
    std::fs::write(&earlier, serde_json::to_string(&renamed).unwrap()).unwrap();
    let second = eval(&[
        "--dataset",
        s,
        "--gap",
        "8",
        "--size",
        "64",
        "--out",
        o,
        "--peers",
        earlier.to_str().unwrap(),
    ]);
    assert!(
        second.status.success(),
        "{}",
        String::from_utf8_lossy(&second.stderr)
    );
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    for row in ["| untrained |", "| identity |", "| sync-match-earlier |"] {
        assert!(md.contains(row), "{row} missing from\n{md}");
    }

    // A pair list picks the pairs by scene and dataset frame id; a scene the dataset
    // lacks is skipped, a frame it lacks is an error naming the line.
    let list = dir.join("pairs.txt");
    std::fs::write(&list, "# scene id_i id_j\nscene-0001 2 7\nscene-0009 0 1\n").unwrap();
    let listed = dir.join("listed");
    let third = eval(&[
        "--dataset",
        s,
        "--size",
        "64",
        "--pairs",
        list.to_str().unwrap(),
        "--out",
        listed.to_str().unwrap(),
    ]);
    assert!(
        third.status.success(),
        "{}",
        String::from_utf8_lossy(&third.stderr)
    );
    let records: Vec<PairRecord> =
        serde_json::from_str(&std::fs::read_to_string(listed.join("pairs.json")).unwrap()).unwrap();
    let picked: Vec<_> = records
        .iter()
        .map(|r| (r.sequence.clone().unwrap(), r.i, r.j))
        .collect();
    assert_eq!(picked, [("scene-0001".to_string(), 2, 7)]);
    std::fs::write(&list, "scene-0000 0 99\n").unwrap();
    let missing = eval(&[
        "--dataset",
        s,
        "--pairs",
        list.to_str().unwrap(),
        "--out",
        o,
    ]);
    assert!(!missing.status.success());
    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert!(
        stderr.contains("pairs.txt") && stderr.contains("99"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_weights_file_without_its_training_configuration_serves_the_test_time_path_only() {
    let dir = scratch("unknown");
    let set = dir.join("set");
    ensure_rendered(&set, 6, 1, 9, 128).unwrap();
    let run = dir.join("run");
    let config = TrainConfig::cpu();
    let saved = Trainer::new(&config, tch::Device::Cpu)
        .unwrap()
        .save_checkpoint(&run)
        .unwrap();
    let bare = dir.join("bare");
    std::fs::create_dir_all(&bare).unwrap();
    for f in ["network.safetensors", "network.json"] {
        std::fs::copy(saved.join(f), bare.join(f)).unwrap();
    }
    let o = dir.join("out");
    let common = [
        "--dataset",
        set.to_str().unwrap(),
        "--gap",
        "8",
        "--size",
        "64",
        "--out",
        o.to_str().unwrap(),
        "--checkpoint",
    ];
    let weights = bare.join("network.safetensors");
    let test_time = eval(&[&common[..], &[weights.to_str().unwrap()]].concat());
    assert!(
        test_time.status.success(),
        "{}",
        String::from_utf8_lossy(&test_time.stderr)
    );
    let out = eval(
        &[
            &common[..],
            &[bare.to_str().unwrap(), "--pipeline", "training"],
        ]
        .concat(),
    );
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("train-config.toml"), "{stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A 4x4 pose file read by hand (row-major, camera-to-world), independent of the loaders.
fn pose_file(path: &std::path::Path) -> nalgebra::Matrix4<f64> {
    let values: Vec<f64> = std::fs::read_to_string(path)
        .unwrap()
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    nalgebra::Matrix4::from_row_slice(&values[..16])
}

#[test]
fn the_default_model_on_the_sun3d_sample_scores_what_the_pose_files_say() {
    use anchorreg_rgbd::samples::{SUN3D_OFFICE_FRAGMENT, sample_dir};
    let dir = scratch("sun3d");
    let dataset = sample_dir(SUN3D_OFFICE_FRAGMENT);
    let out = dir.join("out");
    let run = eval(&[
        "--dataset",
        dataset.to_str().unwrap(),
        "--gap",
        "20",
        "--sliding",
        "--checkpoint",
        "default",
        "--size",
        "128",
        "--device",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let summaries = read_summaries(&out).unwrap();
    let records: Vec<PairRecord> =
        serde_json::from_str(&std::fs::read_to_string(out.join("pairs.json")).unwrap()).unwrap();
    let ours = &summaries[0];
    let identity = summaries.iter().find(|s| s.method == "identity").unwrap();
    assert_eq!(ours.pairs, records.len());
    assert!(records.len() >= 20, "{} pairs", records.len());

    // The identity's errors are the ground-truth motions, computed here from the pose
    // files themselves: T_ij = inv(T_wc_j) T_wc_i.
    let mut frames: Vec<PathBuf> = std::fs::read_dir(&dataset)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".pose.txt"))
        .collect();
    frames.sort();
    let mut motion_deg: Vec<f64> = records
        .iter()
        .map(|r| {
            let (wi, wj) = (pose_file(&frames[r.i]), pose_file(&frames[r.j]));
            let t_ij = wj.try_inverse().unwrap() * wi;
            let trace = t_ij.fixed_view::<3, 3>(0, 0).trace();
            ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
        })
        .collect();
    motion_deg.sort_by(f64::total_cmp);
    let median = if motion_deg.len() % 2 == 1 {
        motion_deg[motion_deg.len() / 2]
    } else {
        (motion_deg[motion_deg.len() / 2 - 1] + motion_deg[motion_deg.len() / 2]) / 2.0
    };
    // (To 1e-4 deg: the loader projects the stored matrices onto rotations.)
    approx::assert_abs_diff_eq!(identity.pose.rotation_deg.median, median, epsilon = 1e-3);

    // The summary's accuracies are the fractions of the listed pairs.
    for accuracy in &ours.pose.rotation_deg.accuracy {
        let within = records
            .iter()
            .filter(|r| r.error.rotation_deg <= accuracy.threshold)
            .count();
        approx::assert_relative_eq!(
            accuracy.percent,
            100.0 * within as f64 / records.len() as f64,
            max_relative = 1e-9
        );
    }
    // And the model registers these real frames: measured R@5 100 %, medians 1.49 deg /
    // 5.55 cm against the identity's 3.86 deg / 29.5 cm (a pose or a ground truth read in
    // the wrong convention would have the identity's errors or worse).
    let r5 = ours
        .pose
        .rotation_deg
        .accuracy
        .iter()
        .find(|a| a.threshold == 5.0)
        .unwrap()
        .percent;
    eprintln!(
        "ours: R@5 {r5}, R med {}, t med {}; identity R med {}, t med {}",
        ours.pose.rotation_deg.median,
        ours.pose.translation_cm.median,
        identity.pose.rotation_deg.median,
        identity.pose.translation_cm.median
    );
    assert!(r5 >= 90.0, "R@5 {r5}");
    assert!(ours.pose.rotation_deg.median < 0.5 * identity.pose.rotation_deg.median);
    assert!(ours.pose.translation_cm.median < 0.5 * identity.pose.translation_cm.median);
    assert_eq!(ours.failures, 0);
    std::fs::remove_dir_all(&dir).unwrap();
}
