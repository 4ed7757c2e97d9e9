//! One forward and backward pass of the paper's method on a rendered clip.

use crate::common::rendered_clip;
use anchorreg::bridge::Tape;
use anchorreg::pipeline::clip::PreparedClip;
use anchorreg_network::{FeatureNetwork, NetworkConfig};
use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence};
use anchorreg_trainer::TrainConfig;
use anchorreg_trainer::pipeline::forward;
use anchorreg_trainer::train::step::network_config;
use tch::{Device, Kind, Tensor};

/// The shared tiny configuration with frames 10 apart and no anchor warm-up, so that every
/// step runs the whole pipeline.
fn tiny_config() -> TrainConfig {
    let mut config = crate::common::tiny_config();
    config.data.frame_gap = 10;
    config.pipeline.anchor_warmup_steps = 0;
    config
}

fn network(config: &NetworkConfig) -> FeatureNetwork {
    FeatureNetwork::with_seed(config, Device::Cpu, 0).unwrap()
}

#[test]
fn one_step_gives_gradients_to_the_gru_the_attention_and_every_learned_scalar() {
    let _generator = crate::common::lock_generator();
    let config = tiny_config();
    let clip = rendered_clip(&config);
    let net = network(&NetworkConfig::default());
    let mut tape = Tape::new();
    let out = forward(&net, &config, &clip, 0, true, &mut tape).unwrap();
    assert!(out.anchors >= 3, "only {} anchors", out.anchors);
    assert!(out.registration_loss > 0.0 && out.registration_loss.is_finite());
    assert_eq!(out.relative.len(), 3);

    let named: Vec<(String, Tensor)> = net.var_store().variables().into_iter().collect();
    let params: Vec<Tensor> = named.iter().map(|(_, t)| t.shallow_clone()).collect();
    let grads = tape.backward(&out.loss, &params).unwrap();
    let reached = |prefix: &str| {
        named
            .iter()
            .zip(&grads)
            .filter(|((name, _), _)| name.contains(prefix))
            .any(|(_, g)| g.abs().sum(Kind::Double).double_value(&[]) > 0.0)
    };
    for part in [
        "pose_gru",
        "attention",
        "conv1",
        "coarse_dustbin",
        "fine_dustbin",
        "sigma_spatial",
        "temperature",
    ] {
        assert!(
            reached(part),
            "no gradient reaches {part}; variables: {:?}",
            named.iter().map(|(n, _)| n).collect::<Vec<_>>()
        );
    }
}

/// The network a training configuration asks for (`train::step::network_config`, the
/// distance-embedding switch), with every variable it shares with `like` copied from it:
/// the two networks then differ by the distance embedding alone.
fn network_for(config: &TrainConfig, like: &FeatureNetwork) -> FeatureNetwork {
    let net = network(&network_config(config));
    let source = like.var_store().variables();
    tch::no_grad(|| {
        for (name, mut var) in net.var_store().variables() {
            var.copy_(&source[&name]);
        }
    });
    net
}

/// Relative change of `value` against `reference`.
fn relative_change(value: f64, reference: f64) -> f64 {
    (value - reference).abs() / reference.abs().max(1e-12)
}

#[test]
fn switching_off_a_component_changes_the_computation() {
    let _generator = crate::common::lock_generator();
    let config = tiny_config();
    let clip = rendered_clip(&config);
    let net = network_for(&config, &network(&NetworkConfig::default()));
    assert!(net.attention().uses_distance_embedding());
    let run = |net: &FeatureNetwork, config: &TrainConfig| {
        let mut tape = Tape::new();
        tch::manual_seed(0);
        forward(net, config, &clip, 0, false, &mut tape)
            .unwrap()
            .registration_loss
    };
    let full = run(&net, &config);
    // The forward pass is deterministic: the same configuration gives the same loss, so
    // any floor above zero separates a component's effect from a no-op.
    assert_eq!(run(&net, &config), full);
    let mut changes = Vec::new();
    for switch in 0..4 {
        let mut ablated = config.clone();
        let name = match switch {
            0 => {
                ablated.components.spatial_coherence = false;
                "spatial coherence"
            }
            1 => {
                ablated.components.geometric_cost = false;
                "geometric cost"
            }
            2 => {
                ablated.components.pose_block = false;
                "pose block"
            }
            _ => {
                ablated.components.distance_embedding = false;
                "distance embedding"
            }
        };
        let ablated_net = network_for(&ablated, &net);
        assert_eq!(
            ablated_net.attention().uses_distance_embedding(),
            ablated.components.distance_embedding,
            "{name}: the network does not follow the distance-embedding switch"
        );
        let value = run(&ablated_net, &ablated);
        changes.push((name, value, relative_change(value, full)));
    }
    // The pose block's GRU, apart from its synchronization step: a network whose GRU head
    // predicts no update changes the loss with the pose block on, and nothing without it.
    let still = network_for(&config, &net);
    tch::no_grad(|| {
        for (name, mut var) in still.var_store().variables() {
            if name.starts_with("pose_gru.head.1.") {
                let _ = var.zero_();
            }
        }
    });
    let gru_change = relative_change(run(&still, &config), full);
    // Measured 7.5e-5 (the untrained head is initialized small, std 1e-3); the floor is a
    // tenth of it, and a no-op changes nothing (the pass is deterministic, see above).
    assert!(
        gru_change >= 7e-6,
        "the GRU's update changed the loss by {gru_change:.2e} relative, under the floor 7e-6"
    );
    let mut kabsch_only = config.clone();
    kabsch_only.components.pose_block = false;
    assert_eq!(
        run(&still, &kabsch_only),
        run(&net, &kabsch_only),
        "without the pose block the GRU still changes the loss"
    );
    eprintln!(
        "full {full}; ablated (name, loss, relative change) {changes:?}; GRU update {gru_change:.2e}"
    );
    // Measured relative changes of the registration loss (0.178 with everything on):
    // spatial coherence 0.186, geometric cost 0.353, pose block 1.97e-3 (mostly its
    // synchronization step; the GRU's own share is checked above), distance embedding
    // 8.6e-3. The floors are about a tenth of that.
    let floors = [0.02, 0.035, 2e-4, 8e-4];
    for ((name, value, change), floor) in changes.into_iter().zip(floors) {
        assert!(
            change >= floor,
            "switching off the {name} changed the loss by {change:.2e} relative ({value} vs \
             {full}), under the floor {floor}"
        );
    }
}

/// The synchronized poses of three-view rendered clips, with the default model: the
/// relative estimates close every cycle (`T_12 T_01 = T_02`, up to f32 rounding) and agree
/// with the rendered motion far better than the identity pose does.
#[test]
fn the_synchronized_poses_of_rendered_clips_are_consistent_and_close_to_the_truth() {
    let _generator = crate::common::lock_generator();
    use anchorreg_geometry::Se3;
    use anchorreg_geometry::metrics::pose_error;

    let config = anchorreg_trainer::default_model::train_config().unwrap();
    let net = anchorreg::default_model::network().unwrap();
    // Rendered at twice the network's input size, as the training clips are.
    let render_size = 2 * config.data.image_size;
    let settings = RenderSettings::square(render_size).unwrap();
    let (mut errors, mut motions) = (Vec::new(), Vec::new());
    // Seeds 900.. lie outside the training and validation scenes.
    for seed in 900..906 {
        let sequence = SyntheticSequence::generate(
            seed,
            50,
            &settings,
            &SequenceConfig::for_image(render_size, render_size),
            None,
        )
        .unwrap();
        let clip = sequence.clip(&[0, 20, 40]).unwrap();
        let clip = PreparedClip::new(
            &clip,
            config.data.image_size,
            config.data.max_depth,
            Device::Cpu,
        )
        .unwrap();
        let truth = clip.gt_poses.clone().unwrap();
        let mut tape = Tape::new();
        tch::manual_seed(0);
        let out = tch::no_grad(|| {
            forward(
                &net,
                &config,
                &clip,
                config.pipeline.anchor_warmup_steps,
                false,
                &mut tape,
            )
        })
        .unwrap();
        let find = |i: usize, j: usize| {
            out.relative
                .iter()
                .find(|(a, b, _)| (*a, *b) == (i, j))
                .map(|(_, _, t)| *t)
                .unwrap()
        };
        let closure = pose_error(&(find(1, 2) * find(0, 1)), &find(0, 2)).unwrap();
        // Not exact: each relative pose is formed from the synchronization step's rotation
        // blocks (f32, not exactly orthonormal) and projected onto SO(3) on its own.
        assert!(
            closure.rotation_deg < 0.1 && closure.translation_cm < 0.1,
            "seed {seed}: {closure:?}"
        );
        for (i, j, t_ij) in &out.relative {
            let motion = Se3::relative(&truth[*i], &truth[*j]);
            errors.push(pose_error(t_ij, &motion).unwrap());
            motions.push(pose_error(&Se3::identity(), &motion).unwrap());
        }
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let rotation = median(errors.iter().map(|e| e.rotation_deg).collect());
    let translation = median(errors.iter().map(|e| e.translation_cm).collect());
    let identity_rotation = median(motions.iter().map(|e| e.rotation_deg).collect());
    let identity_translation = median(motions.iter().map(|e| e.translation_cm).collect());
    eprintln!(
        "median error {rotation:.2} deg / {translation:.1} cm; identity {identity_rotation:.2} \
         deg / {identity_translation:.1} cm"
    );
    // Measured with the default model: 1.38 deg / 7.0 cm against the identity's 5.26 deg /
    // 15.3 cm over these 18 pairs (one of the six clips fails: 4-10 deg, 20-50 cm).
    assert!(rotation < 0.5 * identity_rotation && rotation < 3.0);
    assert!(translation < 0.6 * identity_translation && translation < 10.0);
}
