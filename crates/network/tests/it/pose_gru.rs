//! The GRU pose block computes the equations its documentation states (crates/network/src/gru.rs),
//! checked against a hand computation in `f64` from the network's own variables:
//!
//! ```text
//! u  = relu(W_u x + b_u)
//! z  = sigmoid(W_z [h; u] + b_z),   r = sigmoid(W_r [h; u] + b_r)
//! h~ = tanh(W_h [r * h; u] + b_h),  h' = (1 - z) * h + z * h~
//! delta = s * (W_2 relu(W_1 h' + b_1) + b_2)
//! ```
//!
//! (This replaces a smoke test of libtorch itself; that libtorch runs and differentiates
//! on the CPU is what every other test of this binary already needs, `gradients` in
//! particular.)

use anchorreg_network::{FeatureNetwork, NetworkConfig, POSE_INPUT_DIM};
use tch::{Device, Kind, Tensor};

use crate::common;

/// A linear layer's weight (`out x in`, row-major) and bias, in `f64`.
struct Linear {
    weight: Vec<f64>,
    bias: Vec<f64>,
    inputs: usize,
}

impl Linear {
    fn load(net: &FeatureNetwork, name: &str) -> Self {
        let vars = net.var_store().variables();
        let values = |suffix: &str| -> (Vec<f64>, Vec<i64>) {
            let t = &vars[&format!("pose_gru.{name}.{suffix}")];
            let v = Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap();
            (v, t.size())
        };
        let (weight, shape) = values("weight");
        let (bias, _) = values("bias");
        Self {
            weight,
            bias,
            inputs: shape[1] as usize,
        }
    }

    fn apply(&self, x: &[f64]) -> Vec<f64> {
        assert_eq!(x.len(), self.inputs);
        self.weight
            .chunks_exact(self.inputs)
            .zip(&self.bias)
            .map(|(row, b)| row.iter().zip(x).map(|(w, x)| w * x).sum::<f64>() + b)
            .collect()
    }
}

fn sigmoid(v: f64) -> f64 {
    1.0 / (1.0 + (-v).exp())
}

fn rows(t: &Tensor) -> Vec<Vec<f64>> {
    Vec::<Vec<f64>>::try_from(t.to_kind(Kind::Double)).unwrap()
}

#[test]
fn a_gru_step_computes_the_documented_update_and_twist() {
    let _generator = common::lock_generator();
    let mut config = NetworkConfig::default();
    // A head initialized large enough that the twist is not a rounding error of zero.
    config.pose_gru.head_init_std = 0.2;
    config.pose_gru.update_scale = 0.3;
    let net = FeatureNetwork::with_seed(&config, Device::Cpu, 31).unwrap();
    let gru = net.pose_gru();
    let hidden_dim = gru.hidden_dim();
    assert_eq!(hidden_dim, config.pose_gru.hidden_dim);

    tch::manual_seed(32);
    let opts = (Kind::Float, Device::Cpu);
    let batch = 4;
    // A non-zero hidden state, so that the reset and update gates both matter.
    let hidden = Tensor::randn([batch, hidden_dim], opts).tanh();
    let input = Tensor::randn([batch, POSE_INPUT_DIM], opts);
    let out = tch::no_grad(|| gru.step(&hidden, &input)).unwrap();
    assert_eq!(out.hidden.size(), vec![batch, hidden_dim]);
    assert_eq!(out.twist.size(), vec![batch, 6]);

    let encoder = Linear::load(&net, "encoder");
    let update = Linear::load(&net, "update_gate");
    let reset = Linear::load(&net, "reset_gate");
    let candidate = Linear::load(&net, "candidate");
    let head_hidden = Linear::load(&net, "head.0");
    let head_out = Linear::load(&net, "head.1");
    let scale = config.pose_gru.update_scale;

    let (got_hidden, got_twist) = (rows(&out.hidden), rows(&out.twist));
    let mut largest_twist = 0.0f64;
    for (b, (h, x)) in rows(&hidden).iter().zip(rows(&input)).enumerate() {
        let u: Vec<f64> = encoder.apply(&x).into_iter().map(|v| v.max(0.0)).collect();
        let hu: Vec<f64> = h.iter().chain(&u).copied().collect();
        let z: Vec<f64> = update.apply(&hu).into_iter().map(sigmoid).collect();
        let r: Vec<f64> = reset.apply(&hu).into_iter().map(sigmoid).collect();
        let rhu: Vec<f64> = h
            .iter()
            .zip(&r)
            .map(|(h, r)| r * h)
            .chain(u.iter().copied())
            .collect();
        let c: Vec<f64> = candidate.apply(&rhu).into_iter().map(f64::tanh).collect();
        let next: Vec<f64> = (0..h.len())
            .map(|n| (1.0 - z[n]) * h[n] + z[n] * c[n])
            .collect();
        let inner: Vec<f64> = head_hidden
            .apply(&next)
            .into_iter()
            .map(|v| v.max(0.0))
            .collect();
        let twist: Vec<f64> = head_out.apply(&inner).iter().map(|v| scale * v).collect();

        for (n, (want, got)) in next.iter().zip(&got_hidden[b]).enumerate() {
            assert!(
                (want - got).abs() < 1e-5,
                "pair {b}, hidden {n}: libtorch {got}, by hand {want}"
            );
        }
        for (n, (want, got)) in twist.iter().zip(&got_twist[b]).enumerate() {
            assert!(
                (want - got).abs() < 1e-5 + 1e-4 * want.abs(),
                "pair {b}, twist {n}: libtorch {got}, by hand {want}"
            );
            largest_twist = largest_twist.max(want.abs());
        }
    }
    // The comparison means something: the twist is far above the tolerance.
    assert!(largest_twist > 1e-2, "largest twist {largest_twist}");
}
