//! A fixed seed makes the network deterministic. libtorch's generator is global and every
//! test of this binary that seeds or draws from it holds one lock (`common::lock_generator`).

use anchorreg_network::{FeatureNetwork, NetworkConfig};
use tch::Device;

use crate::common;

#[test]
fn same_seed_gives_identical_parameters_and_outputs() {
    let _lock = common::lock_generator();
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
    let _lock = common::lock_generator();
    use tch::nn::OptimizerConfig;
    let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 23).unwrap();
    let mut opt = tch::nn::Adam::default()
        .build(net.var_store(), 1e-3)
        .unwrap();
    tch::manual_seed(1);
    let before = common::loss(&net, 2);
    opt.backward_step(&before);
    tch::manual_seed(1);
    let after = common::loss(&net, 2);
    assert!(after.double_value(&[]) < before.double_value(&[]));
}
