//! Gradients reach every trainable parameter.

use anchorreg_network::{AttentionMode, FeatureNetwork, NetworkConfig};
use tch::Device;

use crate::common;

fn assert_every_parameter_gets_a_gradient(config: &NetworkConfig) {
    let net = FeatureNetwork::with_seed(config, Device::Cpu, 21).unwrap();
    common::loss(&net, 2).backward();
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
    let _generator = common::lock_generator();
    let mut config = NetworkConfig::default();
    config.attention.mode = AttentionMode::Softmax;
    assert_every_parameter_gets_a_gradient(&config);
}

#[test]
fn every_parameter_gets_a_gradient_with_linear_attention_and_learned_sigma_d() {
    let _generator = common::lock_generator();
    let mut config = NetworkConfig::default();
    config.attention.mode = AttentionMode::Linear;
    config.attention.learn_sigma_d = true;
    assert_every_parameter_gets_a_gradient(&config);
}

#[test]
fn every_parameter_gets_a_gradient_without_distance_embedding() {
    let _generator = common::lock_generator();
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
