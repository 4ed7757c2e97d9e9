//! Gradients reach every trainable parameter.

mod common;

use anchorreg_network::{
    AttentionMode, FeatureNetwork, NetworkConfig, POSE_INPUT_DIM, PoseObservation, gru::pose_input,
};
use tch::{Device, Kind, Tensor};

/// A loss touching every output: descriptors, a GRU step fed by pose statistics, the scalars.
fn loss(net: &FeatureNetwork, frames: i64) -> Tensor {
    let images = common::images(frames, 64);
    let geometry = common::geometry(frames, 64, 6);
    let out = net
        .forward_t(&images, Some(&geometry.view()), true)
        .unwrap();
    let coarse = (&out.coarse_descriptors * out.coarse_descriptors.randn_like()).sum(Kind::Float);
    let fine = (&out.fine_descriptors * out.fine_descriptors.randn_like()).sum(Kind::Float);

    let opts = (Kind::Float, Device::Cpu);
    let source = Tensor::randn([2, 20, 3], opts);
    let target = &source + Tensor::randn([2, 20, 3], opts) * 0.05;
    // Weights from the descriptors, so that the pose loss reaches the features too.
    let weights = out
        .fine_descriptors
        .narrow(0, 0, 2)
        .flatten(1, -1)
        .narrow(1, 0, 20)
        .sigmoid();
    let rotation = Tensor::eye(3, opts).unsqueeze(0).repeat([2, 1, 1]);
    let translation = Tensor::zeros([2, 3], opts);
    let twist = Tensor::zeros([2, 6], opts);
    let obs = PoseObservation {
        source: &source,
        target: &target,
        weights: &weights,
        rotation: &rotation,
        translation: &translation,
        current_twist: &twist,
        kabsch_delta: &twist,
    };
    let input = pose_input(&obs).unwrap();
    assert_eq!(input.size(), vec![2, POSE_INPUT_DIM]);
    let gru = net.pose_gru();
    let step1 = gru.step(&gru.initial_hidden(2), &input).unwrap();
    let step2 = gru.step(&step1.hidden, &input).unwrap();
    let pose = (step2.twist * 100.0).square().sum(Kind::Float);

    let s = net.scalars();
    let scalars = s.coarse_dustbin() + s.fine_dustbin() + s.sigma_spatial() + s.temperature();
    coarse + fine + pose + scalars
}

fn assert_every_parameter_gets_a_gradient(config: &NetworkConfig) {
    let net = FeatureNetwork::with_seed(config, Device::Cpu, 21).unwrap();
    loss(&net, 2).backward();
    let vars = net.var_store().variables();
    let mut trainable = 0;
    for (name, var) in vars {
        if !var.requires_grad() {
            assert!(
                name.ends_with("running_mean") || name.ends_with("running_var"),
                "{name}"
            );
            continue;
        }
        trainable += 1;
        let grad = var.grad();
        assert!(grad.defined(), "no gradient for {name}");
        assert_eq!(
            grad.isfinite().all().int64_value(&[]),
            1,
            "non-finite gradient for {name}"
        );
        let largest = grad.abs().max().double_value(&[]);
        assert!(largest > 0.0, "zero gradient for {name}");
    }
    assert_eq!(trainable, net.trainable_variables().len());
}

#[test]
fn every_parameter_gets_a_gradient_with_softmax_attention() {
    let mut config = NetworkConfig::default();
    config.attention.mode = AttentionMode::Softmax;
    assert_every_parameter_gets_a_gradient(&config);
}

#[test]
fn every_parameter_gets_a_gradient_with_linear_attention_and_learned_sigma_d() {
    let mut config = NetworkConfig::default();
    config.attention.mode = AttentionMode::Linear;
    config.attention.learn_sigma_d = true;
    assert_every_parameter_gets_a_gradient(&config);
}

#[test]
fn every_parameter_gets_a_gradient_without_distance_embedding() {
    let config = NetworkConfig::without_distance_embedding();
    let net = FeatureNetwork::with_seed(&config, Device::Cpu, 22).unwrap();
    assert!(
        net.var_store()
            .variables()
            .keys()
            .all(|n| !n.starts_with("attention.distance"))
    );
    assert_every_parameter_gets_a_gradient(&config);
}
