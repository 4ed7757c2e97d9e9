//! A fixed seed makes the network deterministic. libtorch's generator is global, so every
//! test of this file holds one lock (the other test binaries run in their own processes).

mod common;

use std::sync::Mutex;

use anchorreg_network::{
    FeatureNetwork, NetworkConfig, POSE_INPUT_DIM, PoseObservation, gru::pose_input,
};
use tch::{Device, Kind, Tensor};

static GENERATOR: Mutex<()> = Mutex::new(());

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

#[test]
fn same_seed_gives_identical_parameters_and_outputs() {
    let _lock = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    let config = NetworkConfig::default();
    let run = |seed: u64| {
        let net = FeatureNetwork::with_seed(&config, Device::Cpu, seed).unwrap();
        tch::manual_seed(99);
        let images = common::images(2, 64);
        let geometry = common::geometry(2, 64, 5);
        let out = tch::no_grad(|| net.forward_t(&images, Some(&geometry.view()), true)).unwrap();
        (net, out.fine)
    };
    let (a, za) = run(5);
    let (b, zb) = run(5);
    let (c, zc) = run(6);
    let va = a.var_store().variables();
    let vb = b.var_store().variables();
    let vc = c.var_store().variables();
    for (name, ta) in &va {
        assert!(
            common::bit_equal(ta, &vb[name]),
            "{name} differs under the same seed"
        );
    }
    assert!(common::bit_equal(&za, &zb));
    let w = "backbone.conv1.weight";
    assert!(
        !common::bit_equal(&va[w], &vc[w]),
        "different seeds gave the same {w}"
    );
    assert!(!common::bit_equal(&za, &zc));
    assert_eq!(a.initialization().seed, Some(5));
}

#[test]
fn an_adam_step_lowers_the_loss() {
    let _lock = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    use tch::nn::OptimizerConfig;
    let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 23).unwrap();
    let mut opt = tch::nn::Adam::default()
        .build(net.var_store(), 1e-3)
        .unwrap();
    tch::manual_seed(1);
    let before = loss(&net, 2);
    opt.backward_step(&before);
    tch::manual_seed(1);
    let after = loss(&net, 2);
    assert!(after.double_value(&[]) < before.double_value(&[]));
}
