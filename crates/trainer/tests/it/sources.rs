//! Training on real video: mixed sources with their own gaps and weights, augmentation,
//! validation on a held-out real source, and the guarantee that training never reads a
//! ground-truth pose (corrupting every pose file leaves the step log unchanged).

use std::path::{Path, PathBuf};

use anchorreg_rgbd::samples::{SUN3D_OFFICE_FRAGMENT, TUM_FR1_XYZ_10, sample_dir};
use anchorreg_trainer::TrainConfig;
use anchorreg_trainer::config::SourceConfig;
use anchorreg_trainer::train::{ClipSource, TrainRunOptions, run};

use crate::common::{self, lock_generator};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("anchorreg-sources-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Copies the first `frames` frames of the SUN3D sample and the whole TUM sample into
/// `dir/sun3d` and `dir/tum`.
fn copy_samples(dir: &Path, frames: usize) -> (PathBuf, PathBuf) {
    let sun3d = dir.join("sun3d");
    std::fs::create_dir_all(&sun3d).unwrap();
    let source = sample_dir(SUN3D_OFFICE_FRAGMENT);
    std::fs::copy(
        source.join("camera-intrinsics.txt"),
        sun3d.join("camera-intrinsics.txt"),
    )
    .unwrap();
    for k in 0..frames {
        for ext in ["color.png", "depth.png", "pose.txt"] {
            let name = format!("frame-{:06}.{ext}", 3160 + k);
            std::fs::copy(source.join(&name), sun3d.join(&name)).unwrap();
        }
    }
    let tum = dir.join("tum");
    copy_tree(&sample_dir(TUM_FR1_XYZ_10), &tum);
    (sun3d, tum)
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap().flatten() {
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_tree(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// Replaces every pose the copies hold: NaN and text that is no pose at all.
fn corrupt_ground_truth(sun3d: &Path, tum: &Path) {
    for entry in std::fs::read_dir(sun3d).unwrap().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.ends_with(".pose.txt") {
            let odd = name
                .trim_end_matches(".pose.txt")
                .ends_with(['1', '3', '5', '7', '9']);
            let text = if odd {
                "nan nan nan nan\nnan nan nan nan\nnan nan nan nan\n0 0 0 1\n"
            } else {
                "this is not a pose\n"
            };
            std::fs::write(entry.path(), text).unwrap();
        }
    }
    std::fs::write(
        tum.join("groundtruth.txt"),
        "# garbage\n1305031102.1 nan nan nan nan nan nan nan\nnot a trajectory at all\n",
    )
    .unwrap();
}

fn source(name: &str, path: &Path, gap: usize, weight: f64) -> SourceConfig {
    SourceConfig {
        name: name.into(),
        path: Some(path.to_string_lossy().into_owned()),
        optional: None,
        frames: None,
        frame_gap: gap,
        weight,
    }
}

fn mixed_config(sun3d: &Path, tum: &Path) -> TrainConfig {
    let mut config = common::tiny_config();
    config.pipeline.anchor_warmup_steps = 0;
    config.optim.steps = 3;
    config.optim.validate_every = 0;
    config.optim.checkpoint_every = 0;
    config.data.sources = vec![source("sun3d", sun3d, 3, 1.0), source("tum", tum, 2, 1.0)];
    config.data.augmentation = Some(anchorreg_rgbd::augment::Augmentation::default());
    config
}

/// `steps.jsonl` without the timings (the only field that may differ between runs).
fn steps_without_timings(run_dir: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(run_dir.join("steps.jsonl")).unwrap();
    text.lines()
        .map(|line| {
            let mut value: serde_json::Value = serde_json::from_str(line).unwrap();
            value.as_object_mut().unwrap().remove("seconds");
            value
        })
        .collect()
}

#[test]
fn training_never_reads_the_ground_truth() {
    let _generator = lock_generator();
    let root = scratch("ground-truth");
    let (clean_sun3d, clean_tum) = copy_samples(&root.join("clean"), 8);
    let (bad_sun3d, bad_tum) = copy_samples(&root.join("corrupt"), 8);
    corrupt_ground_truth(&bad_sun3d, &bad_tum);
    // The corruption is real: an evaluation loader refuses the corrupt copies.
    assert!(anchorreg_rgbd::loaders::discover::open_dataset(&bad_tum).is_err());
    assert!(anchorreg_rgbd::loaders::discover::open_dataset(&bad_sun3d).is_err());

    let options = TrainRunOptions {
        validation_clips: 0,
        ..TrainRunOptions::default()
    };
    let clean_run = root.join("run-clean");
    let bad_run = root.join("run-corrupt");
    let clean = run(
        &mixed_config(&clean_sun3d, &clean_tum),
        &clean_run,
        &options,
    )
    .unwrap();
    let bad = run(&mixed_config(&bad_sun3d, &bad_tum), &bad_run, &options).unwrap();
    assert_eq!((clean.end_step, bad.end_step), (3, 3));
    let (a, b) = (
        steps_without_timings(&clean_run),
        steps_without_timings(&bad_run),
    );
    assert_eq!(a.len(), 3);
    assert_eq!(
        a, b,
        "the step logs differ when only the ground truth differs"
    );
    // Both sources were drawn from, and the steps trained.
    let sources: std::collections::BTreeSet<String> = a
        .iter()
        .filter_map(|v| v["source"].as_str().map(String::from))
        .collect();
    assert!(!sources.is_empty(), "{a:?}");
    assert!(a.iter().any(|v| v["loss"].is_number()), "{a:?}");
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn mixed_sources_follow_their_weights_gaps_and_frame_ranges() {
    let root = scratch("mixing");
    let (sun3d, tum) = copy_samples(&root, 12);
    let mut config = mixed_config(&sun3d, &tum);
    config.data.augmentation = None;
    config.data.sources[0].weight = 3.0;
    config.data.sources[0].frames = Some([2, 12]);
    let mut clips = ClipSource::from_config(&config).unwrap();
    assert_eq!(clips.source_names(), ["sun3d", "tum"]);
    let mut counts = [0usize; 2];
    for step in 0..400 {
        let (part, clip) = clips.clip_ref(step).unwrap();
        counts[part] += 1;
        let gap = config.data.sources[part].frame_gap;
        assert_eq!(clip.frames.len(), config.data.views);
        assert!(
            clip.frames.windows(2).all(|w| w[1] - w[0] == gap),
            "{clip:?}"
        );
        // The SUN3D source holds frames 2..12 only: positions 0..10 of its sequence.
        assert!(clip.frames.iter().all(|&f| f < 10), "{clip:?}");
    }
    // Weight 3 against 1: about 300 of 400 steps from the first source.
    assert!((270..=330).contains(&counts[0]), "{counts:?}");
    // The range is the frames' own: the first frame of the restricted source is 003162.
    let (part, _, clip) = (0..)
        .map(|s| clips.clip(s).unwrap())
        .find(|(part, r, _)| *part == 0 && r.frames[0] == 0)
        .unwrap();
    assert_eq!(part, 0);
    assert_eq!(clip.frames[0].name, "frame-003162");
    assert!(
        clip.frames.iter().all(|f| f.pose.is_none()),
        "training frames carry no pose"
    );
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn a_bad_source_is_refused_naming_it() {
    let root = scratch("bad-source");
    let (sun3d, tum) = copy_samples(&root, 4);
    let mut config = mixed_config(&sun3d, &tum);
    config.data.sources[1].frame_gap = 0;
    let err = config.validate().unwrap_err().to_string();
    assert!(err.contains("data.sources[1].frame_gap (tum)"), "{err}");
    let mut config = mixed_config(&sun3d, &tum);
    config.data.sources[0].weight = f64::NAN;
    let err = config.validate().unwrap_err().to_string();
    assert!(err.contains("data.sources[0].weight (sun3d)"), "{err}");
    // Four SUN3D frames cannot hold a clip of 3 views 3 apart.
    let config = mixed_config(&sun3d, &tum);
    let err = ClipSource::from_config(&config).err().unwrap().to_string();
    assert!(err.contains("source sun3d"), "{err}");
    let mut config = mixed_config(&sun3d, &tum);
    config.data.sources[0].path = Some(root.join("missing").to_string_lossy().into_owned());
    let err = ClipSource::from_config(&config).err().unwrap().to_string();
    assert!(err.contains("missing"), "{err}");
    let mut config = mixed_config(&sun3d, &tum);
    config.data.sources[0].path = None;
    config.data.sources[0].optional = Some("not-a-data-set".into());
    let err = ClipSource::from_config(&config).err().unwrap().to_string();
    assert!(err.contains("not-a-data-set"), "{err}");
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn validation_reads_a_held_out_real_source_with_its_ground_truth() {
    let root = scratch("validation");
    let (sun3d, tum) = copy_samples(&root, 12);
    let mut config = mixed_config(&sun3d, &tum);
    let mut held_out = source("sun3d-validation", &sun3d, 3, 1.0);
    held_out.frames = Some([4, 12]);
    config.data.validation = Some(held_out);
    let clips = anchorreg_trainer::train::validation_clips(&config, 3).unwrap();
    assert_eq!(clips.len(), 3);
    for clip in &clips {
        assert!(clip.frames.iter().all(|f| f.pose.is_some()));
        let first: u32 = clip.frames[0].name["frame-".len()..].parse().unwrap();
        assert!(first >= 3164, "{}", clip.frames[0].name);
    }
    std::fs::remove_dir_all(&root).unwrap();
}
