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
