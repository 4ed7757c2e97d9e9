//! The SyncMatch-style baseline modes on a rendered clip: forward and backward, the
//! ground-truth anchors, clips without ground truth, and that the modes differ.

use anchorreg_geometry::Se3;
use anchorreg_matching::ratio::ratio_matches;

use crate::common::rendered_clip;
use anchorreg::bridge::Tape;
use anchorreg_network::{FeatureNetwork, NetworkConfig};
use anchorreg_trainer::baselines::gt_anchors::sample_gt_anchors;
use anchorreg_trainer::baselines::ratio::ratio_top_k;
use anchorreg_trainer::baselines::{self, GT_DEPTH_TOLERANCE};
use anchorreg_trainer::{Method, TrainConfig, TrainerError};
use approx::assert_relative_eq;
use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

/// Below the measured relative change the Sampson term makes to the SyncMatch-GC loss:
/// 0.108 on an AMD EPYC, 0.0064 on an Intel Xeon (libtorch's kernels differ by CPU). A term
/// that did nothing would change it by exactly 0.
const GEOMETRY_FLOOR: f64 = 0.002;

fn tiny_config(method: Method) -> TrainConfig {
    let mut config = TrainConfig::cpu();
    config.method = method;
    config.data.image_size = 64;
    config.data.views = 3;
    config.data.frame_gap = 10;
    config.pipeline.inner_iterations = 2;
    config.pipeline.fine_sinkhorn_iterations = 10;
    config.pipeline.max_anchors = 20;
    config
}

fn network() -> FeatureNetwork {
    FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 0).unwrap()
}

/// Runs one forward and backward pass and checks the loss and that every named part
/// receives a finite, non-zero gradient.
fn forward_backward(method: Method, parts: &[&str]) {
    let config = tiny_config(method);
    let clip = rendered_clip(&config);
    let net = network();
    let mut tape = Tape::new();
    let out = baselines::forward(&net, &config, &clip, 0, true, &mut tape).unwrap();
    assert!(
        out.registration_loss > 0.0 && out.registration_loss.is_finite(),
        "{method:?}: loss {}",
        out.registration_loss
    );
    assert_eq!(out.poses_wc.len(), 3);
    assert_eq!(out.relative.len(), 3);

    let named: Vec<(String, Tensor)> = net.var_store().variables().into_iter().collect();
    let params: Vec<Tensor> = named.iter().map(|(_, t)| t.shallow_clone()).collect();
    let grads = tape.backward(&out.loss, &params).unwrap();
    for ((name, _), g) in named.iter().zip(&grads) {
        assert!(
            g.isfinite().all().int64_value(&[]) == 1,
            "{method:?}: non-finite gradient on {name}"
        );
    }
    for part in parts {
        let reached = named
            .iter()
            .zip(&grads)
            .filter(|((name, _), _)| name.contains(part))
            .any(|(_, g)| g.abs().sum(Kind::Double).double_value(&[]) > 0.0);
        assert!(reached, "{method:?}: no gradient reaches {part}");
    }
}

mod forward_and_backward {
    use super::*;

    #[test]
    fn syncmatch_trains_the_backbone_and_the_attention_through_the_ratio_weights() {
        let _generator = crate::common::lock_generator();
        forward_backward(Method::SyncMatch, &["conv1", "attention"]);
    }

    #[test]
    fn syncmatch_pe_also_trains_the_pose_gru() {
        let _generator = crate::common::lock_generator();
        forward_backward(Method::SyncMatchPe, &["conv1", "attention", "pose_gru"]);
    }

    #[test]
    fn syncmatch_gc_trains_the_backbone() {
        let _generator = crate::common::lock_generator();
        forward_backward(Method::SyncMatchGc, &["conv1", "attention"]);
    }

    #[test]
    fn syncmatch_de_sc_trains_the_embedding_and_the_matching_scalars() {
        let _generator = crate::common::lock_generator();
        forward_backward(
            Method::SyncMatchDeSc,
            &[
                "conv1",
                "attention",
                "sigma_spatial",
                "fine_dustbin",
                "temperature",
            ],
        );
    }

    #[test]
    fn the_paper_method_goes_through_the_same_entry_point() {
        let _generator = crate::common::lock_generator();
        let mut config = tiny_config(Method::Ours);
        config.pipeline.anchor_warmup_steps = 1000;
        let clip = rendered_clip(&config);
        let mut tape = Tape::new();
        let out = baselines::forward(&network(), &config, &clip, 0, false, &mut tape).unwrap();
        // During the warm-up the paper's method learns anchors only.
        assert_eq!(out.registration_loss, 0.0);
        assert!(out.cycle_loss > 0.0);
    }
}

mod ground_truth_anchors {
    use super::*;

    #[test]
    fn every_anchor_is_seen_in_every_frame_and_agrees_with_the_gt_pose() {
        let _generator = crate::common::lock_generator();
        let config = tiny_config(Method::SyncMatchDeSc);
        let clip = rendered_clip(&config);
        let gt = clip.gt_poses.clone().unwrap();
        let anchors = sample_gt_anchors(&clip, 50, GT_DEPTH_TOLERANCE, 7).unwrap();
        assert!(anchors.len() >= 20, "only {} anchors", anchors.len());
        assert!(anchors.len() <= 50);
        for a in 0..anchors.len() {
            let x0 = Point3::from(anchors.points[a][0].unwrap());
            for k in 1..clip.views() {
                let xk = Point3::from(anchors.points[a][k].expect("seen in every frame"));
                let moved = Se3::relative(&gt[0], &gt[k]).transform_point(&x0);
                assert!(
                    (moved - xk).norm() <= GT_DEPTH_TOLERANCE + 1e-6,
                    "anchor {a} frame {k}: {moved} vs {xk}"
                );
                let pixel = anchors.pixels[a][k].unwrap();
                let grid = &clip.half[k];
                assert!(pixel.x >= 0.0 && pixel.x < grid.width as f64);
                assert!(pixel.y >= 0.0 && pixel.y < grid.height as f64);
            }
        }
    }

    #[test]
    fn a_wrong_pose_finds_fewer_consistent_anchors() {
        let _generator = crate::common::lock_generator();
        let config = tiny_config(Method::SyncMatchDeSc);
        let mut clip = rendered_clip(&config);
        let right = sample_gt_anchors(&clip, 10_000, GT_DEPTH_TOLERANCE, 1)
            .unwrap()
            .len();
        let gt = clip.gt_poses.as_mut().unwrap();
        gt[2] = gt[2].retract(&anchorreg_geometry::Twist::new(
            0.3, 0.0, 0.2, 0.0, 0.2, 0.0,
        ));
        let wrong = sample_gt_anchors(&clip, 10_000, GT_DEPTH_TOLERANCE, 1)
            .unwrap()
            .len();
        assert!(wrong * 2 < right, "wrong pose {wrong} vs right {right}");
    }
}

mod without_ground_truth {
    use super::*;

    #[test]
    fn syncmatch_runs_and_de_sc_names_itself_in_the_error() {
        let _generator = crate::common::lock_generator();
        let config = tiny_config(Method::SyncMatch);
        let mut clip = rendered_clip(&config);
        clip.gt_poses = None;
        let net = network();
        let mut tape = Tape::new();
        let out = baselines::forward(&net, &config, &clip, 0, false, &mut tape).unwrap();
        assert!(out.registration_loss.is_finite());

        let config = tiny_config(Method::SyncMatchDeSc);
        let mut tape = Tape::new();
        let err = baselines::forward(&net, &config, &clip, 0, false, &mut tape)
            .err()
            .expect("no ground truth");
        assert!(
            matches!(&err, TrainerError::GroundTruthRequired { method } if method == "sync-match-de-sc"),
            "{err}"
        );
        assert!(err.to_string().contains("sync-match-de-sc"));
    }
}

mod networks {
    use super::*;

    #[test]
    fn syncmatch_runs_on_a_network_without_the_embedding_and_de_sc_refuses_it() {
        let _generator = crate::common::lock_generator();
        let config = tiny_config(Method::SyncMatch);
        let clip = rendered_clip(&config);
        let net =
            FeatureNetwork::with_seed(&NetworkConfig::without_distance_embedding(), Device::Cpu, 0)
                .unwrap();
        let mut tape = Tape::new();
        let out = baselines::forward(&net, &config, &clip, 0, false, &mut tape).unwrap();
        assert!(out.registration_loss > 0.0 && out.registration_loss.is_finite());

        let config = tiny_config(Method::SyncMatchDeSc);
        let mut tape = Tape::new();
        let err = baselines::forward(&net, &config, &clip, 0, false, &mut tape)
            .err()
            .expect("no distance embedding");
        assert!(
            matches!(&err, TrainerError::Config { reason } if reason.contains("distance embedding")),
            "{err}"
        );
    }
}

mod modes {
    use super::*;

    /// A network without the distance embedding whose every variable is copied from
    /// `like`: the two differ by the embedding alone.
    fn without_embedding_like(like: &FeatureNetwork) -> FeatureNetwork {
        let net =
            FeatureNetwork::with_seed(&NetworkConfig::without_distance_embedding(), Device::Cpu, 0)
                .unwrap();
        let source = like.var_store().variables();
        tch::no_grad(|| {
            for (name, mut var) in net.var_store().variables() {
                var.copy_(&source[&name]);
            }
        });
        net
    }

    #[test]
    fn the_geometric_cost_and_the_pose_block_change_the_loss_and_the_embedding_does_not() {
        let _generator = crate::common::lock_generator();
        let clip = rendered_clip(&tiny_config(Method::SyncMatch));
        let net = network();
        let run = |net: &FeatureNetwork, method: Method| {
            let mut tape = Tape::new();
            baselines::forward(net, &tiny_config(method), &clip, 0, false, &mut tape)
                .unwrap()
                .registration_loss
        };
        let plain = run(&net, Method::SyncMatch);
        // Deterministic: a mode that changes nothing gives the same loss exactly.
        assert_eq!(run(&net, Method::SyncMatch), plain);
        let relative = |value: f64| (value - plain).abs() / plain.abs().max(1e-12);
        let changes = [
            ("SyncMatchGc", relative(run(&net, Method::SyncMatchGc))),
            ("SyncMatchPe", relative(run(&net, Method::SyncMatchPe))),
        ];
        eprintln!("SyncMatch loss {plain}; relative changes {changes:?}");
        // Measured relative changes against SyncMatch: geometric cost 0.120 on an AMD EPYC
        // (loss 0.0478) and 0.0069 on an Intel Xeon (loss 0.0484: libtorch's kernels differ
        // by CPU and the second round of matching amplifies it), pose block 0.80 on both. A
        // mode that changes nothing changes it by exactly 0 (asserted above); the floors lie
        // well below the smallest measurement.
        for ((name, change), floor) in changes.into_iter().zip([0.002, 0.08]) {
            assert!(
                change >= floor,
                "{name} changes the SyncMatch loss by {change:.2e} relative, under the floor \
                 {floor}"
            );
        }
        // The geometric term itself, apart from the second round of matching it rides on:
        // the same SyncMatch-GC with the Sampson error scaled to nothing
        // (`geometric_scale_px` 1e6) must give another loss.
        let gc_loss = |scale: f64| {
            let mut config = tiny_config(Method::SyncMatchGc);
            config.pipeline.geometric_scale_px = scale;
            let mut tape = Tape::new();
            baselines::forward(&net, &config, &clip, 0, false, &mut tape)
                .unwrap()
                .registration_loss
        };
        let with_geometry = gc_loss(tiny_config(Method::SyncMatchGc).pipeline.geometric_scale_px);
        let geometry_change = (with_geometry - gc_loss(1e6)).abs() / with_geometry.abs();
        eprintln!("the Sampson term changes the SyncMatch-GC loss by {geometry_change:.2e}");
        assert!(
            geometry_change >= GEOMETRY_FLOOR,
            "the Sampson term changes the SyncMatch-GC loss by {geometry_change:.2e} \
             relative, under the floor {GEOMETRY_FLOOR}"
        );
        // SyncMatch matches descriptors with the distance embedding off
        // (`plain_descriptors_at`): the same weights without the embedding give the same
        // loss (measured: exactly the same).
        let plain_net = without_embedding_like(&net);
        assert!(net.attention().uses_distance_embedding());
        assert!(!plain_net.attention().uses_distance_embedding());
        let without = relative(run(&plain_net, Method::SyncMatch));
        assert!(
            without < 1e-6,
            "SyncMatch depends on the distance embedding: {without:.2e} relative change"
        );
    }
}

mod ratio {
    use super::*;

    #[test]
    fn the_libtorch_weights_agree_with_the_matching_crate() {
        let _generator = crate::common::lock_generator();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (n, m, d) = (40, 30, 8);
        let mut unit = |rows: usize| {
            let v: Vec<f64> = (0..rows * d).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut out = v.clone();
            for row in out.chunks_exact_mut(d) {
                let norm = row.iter().map(|x| x * x).sum::<f64>().sqrt();
                row.iter_mut().for_each(|x| *x /= norm);
            }
            out
        };
        let (q, t) = (unit(n), unit(m));
        let reference = ratio_matches(&q, &t, d, Some(10)).unwrap();
        let qt = Tensor::from_slice(&q).view([n as i64, d as i64]);
        let tt = Tensor::from_slice(&t).view([m as i64, d as i64]);
        let ours = ratio_top_k(&qt.matmul(&tt.transpose(0, 1)), 10).unwrap();
        let query = Vec::<i64>::try_from(&ours.query).unwrap();
        let target = Vec::<i64>::try_from(&ours.target).unwrap();
        let weights = Vec::<f64>::try_from(ours.weights.to_kind(Kind::Double)).unwrap();
        assert_eq!(query.len(), 10);
        for (k, r) in reference.iter().enumerate() {
            assert_eq!(query[k] as usize, r.query);
            assert_eq!(target[k] as usize, r.target);
            assert_relative_eq!(weights[k], r.weight, epsilon = 1e-5);
        }
    }

    #[test]
    fn the_weights_carry_the_gradient_of_the_scores() {
        let _generator = crate::common::lock_generator();
        let scores = Tensor::from_slice(&[0.9f32, 0.1, 0.5, 0.2, 0.8, 0.7])
            .view([2, 3])
            .set_requires_grad(true);
        let matches = ratio_top_k(&scores, 2).unwrap();
        matches.weights.sum(Kind::Float).backward();
        let grad = scores.grad();
        // Only the best two scores of each row move the weights.
        assert!(grad.double_value(&[0, 0]) != 0.0 && grad.double_value(&[0, 2]) != 0.0);
        assert_eq!(grad.double_value(&[0, 1]), 0.0);
        assert!(grad.double_value(&[1, 1]) != 0.0);
        assert_eq!(grad.double_value(&[1, 0]), 0.0);
    }
}
