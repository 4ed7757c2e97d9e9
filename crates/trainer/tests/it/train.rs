//! The training loop on tiny rendered clips: the loss falls, a resumed run takes the same
//! next step, non-finite steps are skipped and never checkpointed, and runs stop on
//! request.

use std::path::{Path, PathBuf};

use anchorreg::bridge::Tape;
use anchorreg::pipeline::clip::PreparedClip;
use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence};
use anchorreg_trainer::pipeline::forward;
use anchorreg_trainer::train::checkpoint;
use anchorreg_trainer::train::{Amendable, ClipSource, TrainRunOptions, Trainer, run};
use anchorreg_trainer::{TrainConfig, TrainerError};
use tch::{Device, Tensor};

use crate::common::{self, lock_generator};

fn tiny_config() -> TrainConfig {
    let mut config = common::tiny_config();
    config.pipeline.anchor_warmup_steps = 0;
    config.optim.steps = 2;
    config.optim.validate_every = 1;
    config.optim.checkpoint_every = 1;
    config
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("anchorreg-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn fixed_clip(config: &TrainConfig) -> PreparedClip {
    let size = 2 * config.data.image_size;
    let settings = RenderSettings::square(size).unwrap();
    let sequence = SyntheticSequence::generate(
        3,
        30,
        &settings,
        &SequenceConfig::for_image(size, size),
        None,
    )
    .unwrap();
    let clip = sequence.clip(&[0, 10, 20]).unwrap();
    PreparedClip::new(
        &clip,
        config.data.image_size,
        config.data.max_depth,
        Device::Cpu,
    )
    .unwrap()
}

fn snapshot(trainer: &Trainer) -> Vec<Tensor> {
    trainer.parameters().iter().map(|(_, t)| t.copy()).collect()
}

fn same(a: &[Tensor], b: &[Tensor]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.equal(y))
}

mod steps {
    use super::*;

    #[test]
    fn a_run_with_initial_weights_starts_from_them_with_any_attention_kernel() {
        let _generator = lock_generator();
        let dir = scratch("initial-weights");
        let mut source = tiny_config();
        source.optim.seed = 5;
        source.pipeline.attention = anchorreg_trainer::AttentionKernel::Linear;
        let saved = Trainer::new(&source, Device::Cpu)
            .unwrap()
            .save_checkpoint(&dir)
            .unwrap();
        let mut config = tiny_config();
        config.optim.initial_weights = Some(saved.to_string_lossy().into_owned());
        let warm = Trainer::new(&config, Device::Cpu).unwrap();
        let from = Trainer::new(&source, Device::Cpu).unwrap();
        assert!(
            same(&snapshot(&warm), &snapshot(&from)),
            "the weights are the saved ones"
        );
        let cold = Trainer::new(&tiny_config(), Device::Cpu).unwrap();
        assert!(!same(&snapshot(&warm), &snapshot(&cold)));
        // A missing file is an error naming it, not a silent fresh start.
        config.optim.initial_weights = Some(dir.join("missing").to_string_lossy().into_owned());
        let err = Trainer::new(&config, Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("missing"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The loss of `trainer`'s network on `clip` at a fixed seed and step.
    fn loss_on(trainer: &Trainer, clip: &PreparedClip) -> f64 {
        tch::manual_seed(7);
        let mut tape = Tape::new();
        let out = tch::no_grad(|| {
            forward(
                trainer.network(),
                trainer.config(),
                clip,
                0,
                true,
                &mut tape,
            )
            .unwrap()
        });
        out.loss.double_value(&[])
    }

    #[test]
    fn a_few_steps_on_a_fixed_clip_reduce_the_loss() {
        let _generator = lock_generator();
        let mut config = tiny_config();
        config.pipeline.cycle_probes = 0;
        config.optim.learning_rate = 1e-3;
        let clip = fixed_clip(&config);
        let mut trainer = Trainer::new(&config, Device::Cpu).unwrap();
        let before = loss_on(&trainer, &clip);
        for _ in 0..5 {
            let record = trainer.train_step(&clip).unwrap();
            assert!(record.skipped.is_none(), "{:?}", record.skipped);
            assert!(record.grad_norm.is_some_and(|n| n > 0.0));
        }
        let after = loss_on(&trainer, &clip);
        assert!(after < before, "loss {before} -> {after}");
        assert_eq!(trainer.step(), 5);
    }

    /// The backbone's variables (weights and batch-norm statistics), by name.
    fn backbone_of(trainer: &Trainer) -> Vec<(String, Tensor)> {
        let mut vars: Vec<(String, Tensor)> = trainer
            .network()
            .var_store()
            .variables()
            .into_iter()
            .filter(|(name, _)| name.starts_with("backbone."))
            .map(|(name, t)| (name, t.copy()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars
    }

    #[test]
    fn a_frozen_backbone_keeps_its_weights_and_statistics_while_the_rest_trains() {
        let _generator = lock_generator();
        let mut config = tiny_config();
        config.optim.learning_rate = 1e-3;
        let clip = fixed_clip(&config);
        // (weights frozen, statistics alone frozen)
        for (freeze, statistics) in [(true, false), (false, false), (false, true)] {
            config.optim.freeze_backbone = freeze;
            config.optim.freeze_batch_norm = statistics;
            let mut trainer = Trainer::new(&config, Device::Cpu).unwrap();
            let backbone = backbone_of(&trainer);
            assert!(backbone.iter().any(|(n, _)| n.ends_with("running_mean")));
            let rest = snapshot(&trainer);
            assert_eq!(
                trainer
                    .parameters()
                    .iter()
                    .any(|(n, _)| n.starts_with("backbone.")),
                !freeze
            );
            for _ in 0..2 {
                let record = trainer.train_step(&clip).unwrap();
                assert!(record.skipped.is_none(), "{:?}", record.skipped);
            }
            let changed: Vec<&str> = backbone
                .iter()
                .zip(backbone_of(&trainer))
                .filter(|((_, before), (_, after))| !before.equal(after))
                .map(|((name, _), _)| name.as_str())
                .collect();
            let statistics_changed = changed
                .iter()
                .any(|n| n.ends_with("running_mean") || n.ends_with("running_var"));
            if freeze {
                assert!(changed.is_empty(), "frozen but changed: {changed:?}");
                // The heads, attention and scalars still train.
                assert!(!same(&rest, &snapshot(&trainer)));
            } else {
                assert!(changed.iter().any(|n| n.ends_with("conv1.weight")));
                assert!(changed.iter().any(|n| n.ends_with("bn1.weight")));
                assert_eq!(statistics_changed, !statistics, "changed: {changed:?}");
            }
        }
    }

    #[test]
    fn gradients_are_clipped_to_the_configured_norm() {
        let _generator = lock_generator();
        let mut config = tiny_config();
        config.optim.grad_clip = 1e-6;
        let clip = fixed_clip(&config);
        let mut trainer = Trainer::new(&config, Device::Cpu).unwrap();
        let record = trainer.train_step(&clip).unwrap();
        assert!(record.clipped, "norm {:?}", record.grad_norm);
    }
}

mod resume {
    use super::*;

    #[test]
    fn a_resumed_run_takes_the_same_next_step_as_an_uninterrupted_one() {
        let _generator = lock_generator();
        let dir = scratch("resume");
        let config = tiny_config();
        let mut source = ClipSource::from_config(&config).unwrap();
        let mut clip_of = |step: usize| {
            let (_, _, clip) = source.clip(step).unwrap();
            PreparedClip::new(&clip, 64, config.data.max_depth, Device::Cpu).unwrap()
        };
        let clips: Vec<PreparedClip> = (0..3).map(&mut clip_of).collect();

        let mut uninterrupted = Trainer::new(&config, Device::Cpu).unwrap();
        for clip in &clips[..2] {
            uninterrupted.train_step(clip).unwrap();
        }
        let saved = uninterrupted.save_checkpoint(&dir).unwrap();
        let next = uninterrupted.train_step(&clips[2]).unwrap();
        assert!(next.skipped.is_none());

        let latest = checkpoint::latest(&dir).unwrap().unwrap();
        assert_eq!(latest, saved);
        let mut resumed = Trainer::from_checkpoint(&latest, &config, Device::Cpu).unwrap();
        assert_eq!(resumed.step(), 2);
        let again = resumed.train_step(&clips[2]).unwrap();
        assert_eq!(again.loss, next.loss);
        assert_eq!(again.grad_norm, next.grad_norm);
        assert!(same(&snapshot(&resumed), &snapshot(&uninterrupted)));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_clip_order_depends_on_the_seed_and_the_step_only() {
        let _generator = lock_generator();
        let config = tiny_config();
        let mut a = ClipSource::from_config(&config).unwrap();
        let mut b = ClipSource::from_config(&config).unwrap();
        let n = a.clips_per_epoch().unwrap();
        assert_eq!(n, 2 * (20 - 17 + 1));
        let first: Vec<_> = (0..2 * n).map(|s| a.clip_ref(s).unwrap()).collect();
        let reversed: Vec<_> = (0..2 * n).rev().map(|s| b.clip_ref(s).unwrap()).collect();
        assert!(first.iter().eq(reversed.iter().rev()));
        assert_ne!(first[..n], first[n..], "epochs are reshuffled");
        let mut other = config.clone();
        other.optim.seed = 1;
        let mut c = ClipSource::from_config(&other).unwrap();
        let shuffled: Vec<_> = (0..n).map(|s| c.clip_ref(s).unwrap()).collect();
        assert_ne!(first[..n], shuffled[..]);
    }

    #[test]
    fn a_checkpoint_of_another_configuration_is_refused_naming_the_field() {
        let _generator = lock_generator();
        let dir = scratch("mismatch");
        let config = tiny_config();
        let trainer = Trainer::new(&config, Device::Cpu).unwrap();
        let saved = trainer.save_checkpoint(&dir).unwrap();
        let mut other = config.clone();
        other.pipeline.window = 7;
        let err = Trainer::from_checkpoint(&saved, &other, Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("pipeline.window"), "{err}");
        // Only the step budget may change on resume.
        other = config.clone();
        other.optim.steps = 99;
        assert!(Trainer::from_checkpoint(&saved, &other, Device::Cpu).is_ok());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The run's `amendments.jsonl`, parsed.
    fn amendments(dir: &std::path::Path) -> Vec<anchorreg_trainer::train::run::Amendment> {
        let path = dir.join(anchorreg_trainer::train::run::AMENDMENTS_FILE);
        std::fs::read_to_string(path)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    #[test]
    fn an_amended_resume_goes_on_with_a_new_pipeline_table_and_records_it() {
        let _generator = lock_generator();
        let dir = scratch("amend");
        let config = tiny_config();
        let options = TrainRunOptions {
            steps: Some(1),
            validation_clips: 0,
            ..TrainRunOptions::default()
        };
        run(&config, &dir, &options).unwrap();
        let mut amended = config.clone();
        amended.pipeline.anchors.refine_poses = !config.pipeline.anchors.refine_poses;
        let resume = TrainRunOptions {
            resume: true,
            steps: Some(2),
            ..options
        };
        // Without the flag the change is refused, naming the field.
        let err = run(&amended, &dir, &resume).unwrap_err().to_string();
        assert!(err.contains("pipeline.anchors.refine_poses"), "{err}");
        let summary = run(
            &amended,
            &dir,
            &TrainRunOptions {
                amend: Amendable {
                    pipeline: true,
                    ..Amendable::default()
                },
                ..resume.clone()
            },
        )
        .unwrap();
        assert_eq!((summary.start_step, summary.end_step), (1, 2));
        let records = amendments(&dir);
        assert_eq!(records.len(), 1);
        assert_eq!(records[0].step, 1);
        assert_eq!(records[0].before, config.pipeline);
        assert_eq!(records[0].after, amended.pipeline);
        // The flag does not let anything outside `[pipeline]` change.
        let mut other = amended.clone();
        other.optim.learning_rate *= 2.0;
        let err = run(
            &other,
            &dir,
            &TrainRunOptions {
                amend: Amendable {
                    pipeline: true,
                    ..Amendable::default()
                },
                steps: Some(3),
                ..resume
            },
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("optim.learning_rate"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The tensors of a checkpoint file whose names start with `prefix`, by name.
    fn tensors_of(path: &Path, prefix: &str) -> Vec<(String, Tensor)> {
        let mut tensors: Vec<(String, Tensor)> = Tensor::read_safetensors(path)
            .unwrap()
            .into_iter()
            .filter(|(name, _)| name.starts_with(prefix))
            .collect();
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        tensors
    }

    fn same_named(a: &[(String, Tensor)], b: &[(String, Tensor)]) -> bool {
        a.len() == b.len()
            && a.iter()
                .zip(b)
                .all(|((na, ta), (nb, tb))| na == nb && ta.equal(tb))
    }

    #[test]
    fn an_amended_resume_may_freeze_the_backbone_and_replace_it_and_records_it() {
        let _generator = lock_generator();
        let dir = scratch("amend-backbone");
        let donor_dir = scratch("amend-backbone-donor");
        let config = tiny_config();
        let options = TrainRunOptions {
            steps: Some(1),
            validation_clips: 0,
            ..TrainRunOptions::default()
        };
        run(&config, &dir, &options).unwrap();
        let mut donor_config = config.clone();
        donor_config.optim.seed = 9;
        let donor = Trainer::new(&donor_config, Device::Cpu)
            .unwrap()
            .save_checkpoint(&donor_dir)
            .unwrap();
        let donor_weights = donor.join("network.safetensors");
        let mut amended = config.clone();
        amended.optim.freeze_backbone = true;
        amended.optim.backbone_weights = Some(donor.to_string_lossy().into_owned());
        let resume = TrainRunOptions {
            resume: true,
            steps: Some(2),
            ..options
        };
        // Without the flag the change is refused, naming the field.
        let err = run(&amended, &dir, &resume).unwrap_err().to_string();
        assert!(err.contains("optim.backbone_weights"), "{err}");
        let backbone_only = Amendable {
            backbone: true,
            ..Amendable::default()
        };
        let summary = run(
            &amended,
            &dir,
            &TrainRunOptions {
                amend: backbone_only,
                ..resume.clone()
            },
        )
        .unwrap();
        assert_eq!((summary.start_step, summary.end_step), (1, 2));
        let latest = checkpoint::latest(&dir).unwrap().unwrap();
        let weights = latest.join("network.safetensors");
        // The step trained the rest but not the donor's backbone, and Adam keeps no
        // moments for it.
        assert!(same_named(
            &tensors_of(&weights, "backbone."),
            &tensors_of(&donor_weights, "backbone.")
        ));
        assert!(!same_named(
            &tensors_of(&weights, "coarse_head."),
            &tensors_of(&donor_weights, "coarse_head.")
        ));
        let adam = latest.join("adam.safetensors");
        assert!(tensors_of(&adam, "m.backbone.").is_empty());
        assert!(!tensors_of(&adam, "m.coarse_head.").is_empty());
        let records = amendments(&dir);
        assert_eq!(records.len(), 1);
        assert_eq!(records[0].step, 1);
        let change = records[0].backbone.clone().unwrap();
        assert!(change.frozen);
        assert_eq!(change.weights, amended.optim.backbone_weights);
        // Going on with the same configuration needs no flag, records nothing and leaves
        // the backbone as it is.
        run(
            &amended,
            &dir,
            &TrainRunOptions {
                steps: Some(3),
                ..resume.clone()
            },
        )
        .unwrap();
        assert_eq!(amendments(&dir).len(), 1);
        let latest = checkpoint::latest(&dir).unwrap().unwrap();
        assert!(same_named(
            &tensors_of(&latest.join("network.safetensors"), "backbone."),
            &tensors_of(&donor_weights, "backbone.")
        ));
        // The backbone may train again with its statistics kept: its weights move, its
        // running statistics do not, and Adam keeps moments for it again.
        let mut thawed = amended.clone();
        thawed.optim.freeze_backbone = false;
        thawed.optim.freeze_batch_norm = true;
        run(
            &thawed,
            &dir,
            &TrainRunOptions {
                steps: Some(4),
                amend: backbone_only,
                ..resume
            },
        )
        .unwrap();
        let records = amendments(&dir);
        assert_eq!(records.len(), 2);
        let change = records[1].backbone.clone().unwrap();
        assert!(!change.frozen && change.statistics_frozen && change.weights.is_none());
        let latest = checkpoint::latest(&dir).unwrap().unwrap();
        let after = tensors_of(&latest.join("network.safetensors"), "backbone.");
        let before = tensors_of(&donor_weights, "backbone.");
        let moved = |name: &str| {
            let pick = |set: &[(String, Tensor)]| {
                set.iter()
                    .find(|(n, _)| n.as_str() == name)
                    .map(|(_, t)| t.shallow_clone())
                    .unwrap()
            };
            !pick(&after).equal(&pick(&before))
        };
        assert!(moved("backbone.conv1.weight"));
        assert!(!moved("backbone.bn1.running_mean") && !moved("backbone.bn1.running_var"));
        let adam = latest.join("adam.safetensors");
        assert!(!tensors_of(&adam, "m.backbone.").is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
        std::fs::remove_dir_all(&donor_dir).unwrap();
    }

    #[test]
    fn a_resume_may_add_a_learning_rate_decay_which_the_steps_follow_and_the_log_records() {
        use anchorreg_trainer::config::LearningRateDecay;
        let _generator = lock_generator();
        let dir = scratch("decay");
        let config = tiny_config();
        let options = TrainRunOptions {
            steps: Some(1),
            validation_clips: 0,
            ..TrainRunOptions::default()
        };
        run(&config, &dir, &options).unwrap();
        let mut decayed = config.clone();
        let decay = LearningRateDecay {
            start_step: 1,
            end_step: 3,
            final_learning_rate: config.optim.learning_rate / 10.0,
        };
        decayed.optim.learning_rate_decay = Some(decay);
        let summary = run(
            &decayed,
            &dir,
            &TrainRunOptions {
                resume: true,
                steps: Some(4),
                ..options
            },
        )
        .unwrap();
        assert_eq!((summary.start_step, summary.end_step), (1, 4));
        let rates: Vec<f64> = std::fs::read_to_string(dir.join("steps.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .map(|v| v["learning_rate"].as_f64().unwrap())
            .collect();
        let full = config.optim.learning_rate;
        let expected = [full, full, 0.55 * full, 0.1 * full];
        assert_eq!(rates.len(), expected.len());
        for (got, want) in rates.iter().zip(expected) {
            approx::assert_relative_eq!(*got, want, max_relative = 1e-12);
        }
        let records = amendments(&dir);
        assert_eq!(records.len(), 1);
        let change = records[0].learning_rate_decay.as_ref().unwrap();
        assert_eq!((change.before, change.after), (None, Some(decay)));
        assert_eq!(records[0].before, records[0].after);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_amended_resume_may_add_a_training_source_which_the_next_steps_draw_from() {
        use anchorreg_trainer::config::SourceConfig;
        let _generator = lock_generator();
        let dir = scratch("sources");
        let renders = |name: &str, frame_gap: usize, weight: f64| SourceConfig {
            name: name.into(),
            path: None,
            optional: None,
            frames: None,
            frame_gap,
            weight,
        };
        let mut config = tiny_config();
        config.data.sources = vec![renders("renders", config.data.frame_gap, 1.0)];
        let options = TrainRunOptions {
            steps: Some(1),
            validation_clips: 0,
            ..TrainRunOptions::default()
        };
        run(&config, &dir, &options).unwrap();
        // A second source that all but every later step draws from.
        let mut mixed = config.clone();
        mixed
            .data
            .sources
            .push(renders("renders-close", config.data.frame_gap / 2, 1e9));
        let resume = TrainRunOptions {
            resume: true,
            steps: Some(3),
            ..options
        };
        let err = run(&mixed, &dir, &resume).unwrap_err().to_string();
        assert!(err.contains("data.sources"), "{err}");
        let sources_only = Amendable {
            sources: true,
            ..Amendable::default()
        };
        let summary = run(
            &mixed,
            &dir,
            &TrainRunOptions {
                amend: sources_only,
                ..resume.clone()
            },
        )
        .unwrap();
        assert_eq!((summary.start_step, summary.end_step), (1, 3));
        let drawn: Vec<Option<String>> = std::fs::read_to_string(dir.join("steps.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .map(|v| v["source"].as_str().map(String::from))
            .collect();
        let close = Some("renders-close".to_string());
        assert_eq!(drawn, [None, close.clone(), close]);
        let records = amendments(&dir);
        assert_eq!(records.len(), 1);
        assert_eq!(records[0].step, 1);
        assert_eq!(records[0].before, records[0].after);
        let change = records[0].sources.as_ref().unwrap();
        assert_eq!(change.before, config.data.sources);
        assert_eq!(change.after, mixed.data.sources);
        // The flag does not let the rest of the data table change.
        let mut other = mixed.clone();
        other.data.views += 1;
        let err = run(
            &other,
            &dir,
            &TrainRunOptions {
                amend: sources_only,
                steps: Some(4),
                ..resume
            },
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("data.views"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

mod non_finite {
    use super::*;

    fn all_finite(path: &Path) -> bool {
        Tensor::read_safetensors(path)
            .unwrap()
            .iter()
            .all(|(_, t)| t.isfinite().all().int64_value(&[]) == 1)
    }

    #[test]
    fn a_step_with_a_nan_gradient_is_skipped_and_changes_nothing() {
        let _generator = lock_generator();
        let dir = scratch("nan");
        let config = tiny_config();
        let clip = fixed_clip(&config);
        let mut trainer = Trainer::new(&config, Device::Cpu).unwrap();
        let before = snapshot(&trainer);
        let record = trainer
            .train_step_with(&clip, |grads| {
                let _ = grads[0].fill_(f64::NAN);
            })
            .unwrap();
        let why = record.skipped.expect("the step is skipped");
        assert!(why.contains("gradient"), "{why}");
        assert!(record.grad_norm.is_none());
        assert!(same(&before, &snapshot(&trainer)));
        assert_eq!((trainer.step(), trainer.skipped()), (1, 1));

        // The next, healthy step trains as usual, and its checkpoint is finite.
        let record = trainer.train_step(&clip).unwrap();
        assert!(record.skipped.is_none());
        let saved = trainer.save_checkpoint(&dir).unwrap();
        assert!(all_finite(&saved.join("network.safetensors")));
        assert!(all_finite(&saved.join("adam.safetensors")));
        let state = checkpoint::read_state(&saved).unwrap();
        assert_eq!((state.step, state.skipped), (2, 1));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_step_in_which_every_pair_failed_is_skipped_not_trained_on_the_cycle_loss() {
        let _generator = lock_generator();
        let config = tiny_config();
        let mut clip = fixed_clip(&config);
        // Every fine pixel at one point: the anchors (from the coarse grids) still match,
        // but each pair's weighted Kabsch is degenerate, so no pair gives a pose.
        for grid in &mut clip.half {
            grid.points.iter_mut().for_each(|p| *p = [0.0, 0.0, 1.0]);
        }
        let mut trainer = Trainer::new(&config, Device::Cpu).unwrap();
        let before = snapshot(&trainer);
        let record = trainer.train_step(&clip).unwrap();
        let why = record.skipped.expect("the step is skipped");
        assert!(why.contains("every pair failed"), "{why}");
        assert!(!why.contains("\"pose_updates\":0"), "{why}");
        assert!(same(&before, &snapshot(&trainer)));
        assert_eq!((trainer.step(), trainer.skipped()), (1, 1));
    }

    #[test]
    fn a_step_without_anchors_trains_the_cycle_loss_and_says_so() {
        let _generator = lock_generator();
        let config = tiny_config();
        let mut clip = fixed_clip(&config);
        // Only view 0 keeps valid coarse cells: no anchor is seen with depth in two views.
        for grid in &mut clip.quarter[1..] {
            grid.valid.iter_mut().for_each(|v| *v = false);
        }
        let mut trainer = Trainer::new(&config, Device::Cpu).unwrap();
        let before = snapshot(&trainer);
        let record = trainer.train_step(&clip).unwrap();
        assert!(record.skipped.is_none(), "{:?}", record.skipped);
        assert_eq!(record.anchors, 0);
        assert_eq!(record.left_out.no_anchors, 1, "{:?}", record.left_out);
        assert_eq!(record.left_out.anchor_pairs, 3, "{:?}", record.left_out);
        assert!(
            !same(&before, &snapshot(&trainer)),
            "the cycle loss did not train"
        );
        let line = serde_json::to_string(&record).unwrap();
        assert!(line.contains("\"left_out\":{"), "{line}");

        // A healthy clip has anchors and leaves no pair unmatched.
        let record = trainer.train_step(&fixed_clip(&config)).unwrap();
        assert!(record.skipped.is_none(), "{:?}", record.skipped);
        assert_eq!(record.left_out.no_anchors, 0, "{:?}", record.left_out);
        assert_eq!(record.left_out.pairs_unmatched, 0, "{:?}", record.left_out);
    }

    #[test]
    fn a_non_finite_parameter_is_never_written_into_a_checkpoint() {
        let _generator = lock_generator();
        let dir = scratch("nan-checkpoint");
        let config = tiny_config();
        let trainer = Trainer::new(&config, Device::Cpu).unwrap();
        trainer.save_checkpoint(&dir).unwrap();
        tch::no_grad(|| {
            let _ = trainer.parameters()[3]
                .1
                .shallow_clone()
                .fill_(f64::INFINITY);
        });
        let err = trainer.save_checkpoint(&dir).unwrap_err();
        assert!(matches!(err, TrainerError::NonFinite { .. }), "{err}");
        // `latest` still names the healthy checkpoint.
        let latest = checkpoint::latest(&dir).unwrap().unwrap();
        assert!(all_finite(&latest.join("network.safetensors")));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

mod runs {
    use super::*;

    #[test]
    fn a_stop_file_ends_the_run_with_a_checkpoint_and_is_removed() {
        let _generator = lock_generator();
        let dir = scratch("stop");
        let config = tiny_config();
        std::fs::write(dir.join("STOP"), "").unwrap();
        let options = TrainRunOptions {
            validation_clips: 0,
            ..TrainRunOptions::default()
        };
        let summary = run(&config, &dir, &options).unwrap();
        assert!(summary.stopped);
        assert_eq!(summary.end_step, 0);
        assert!(!dir.join("STOP").exists());
        assert!(summary.checkpoint.join("state.json").exists());
        // The directory now holds a run: a fresh start there is refused.
        let err = run(&config, &dir, &options).unwrap_err().to_string();
        assert!(err.contains("resume"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
