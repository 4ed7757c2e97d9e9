//! The GRU pose update block (paper, Iterative Pose Refinement, after DROID-SLAM).
//!
//! A GRU cell with linear gates keeps a hidden state `h` per frame pair. Each inner iteration
//! feeds it a fixed-size summary [`pose_input`] of the current soft correspondences and their
//! residuals under the current relative pose, and a head predicts an se(3) twist `delta`
//! (translation first) that the caller applies by the right retraction `T_ij <- T_ij Exp(delta)`:
//!
//! ```text
//! u  = relu(W_u x + b_u)                      (input encoder)
//! z  = sigmoid(W_z [h; u] + b_z)              (update gate)
//! r  = sigmoid(W_r [h; u] + b_r)              (reset gate)
//! h~ = tanh(W_h [r * h; u] + b_h)
//! h' = (1 - z) * h + z * h~
//! delta = s * W_2 relu(W_1 h' + b_1) + s * b_2     (s = update_scale; W_2 ~ N(0, std^2) small)
//! ```
//!
//! The input vector (`POSE_INPUT_DIM` = 23 numbers per pair), with `w_n = w / sum w` and
//! residuals `e_m = y_m - (R x_m + t)`:
//!
//! | entries | meaning |
//! |---|---|
//! | 0..3   | weighted mean residual `sum w_n e` |
//! | 3..9   | weighted residual covariance, upper triangle `xx, xy, xz, yy, yz, zz` |
//! | 9      | weighted RMS residual `sqrt(sum w_n |e|^2)` |
//! | 10     | correspondence mass `sum w / M` |
//! | 11..17 | the current relative pose as a twist `Log(T_ij)` |
//! | 17..23 | the weighted-Kabsch update `delta_K` with `T_kabsch = T_ij Exp(delta_K)` |

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::config::PoseGruConfig;
use crate::tensor_util::{ensure_float, ensure_shape};
use crate::{NetworkError, Result};

/// Length of the GRU's input vector per frame pair.
pub const POSE_INPUT_DIM: i64 = 23;

/// The current soft correspondences of a batch of `B` frame pairs `(i, j)`.
#[derive(Debug, Clone, Copy)]
pub struct PoseObservation<'a> {
    /// `[B, M, 3]`: points `x_m` of frame `i` (camera-`i` coordinates).
    pub source: &'a Tensor,
    /// `[B, M, 3]`: their matched points `y_m` in frame `j` (e.g. the expectation under the
    /// soft correspondence), camera-`j` coordinates.
    pub target: &'a Tensor,
    /// `[B, M]`: non-negative correspondence weights `w_m`.
    pub weights: &'a Tensor,
    /// `[B, 3, 3]`: rotation of the current relative pose `T_ij` (maps camera-`i` points into
    /// camera `j`).
    pub rotation: &'a Tensor,
    /// `[B, 3]`: translation of the current `T_ij`.
    pub translation: &'a Tensor,
    /// `[B, 6]`: `Log(T_ij)`, translation first.
    pub current_twist: &'a Tensor,
    /// `[B, 6]`: the twist `delta_K` of the weighted-Kabsch estimate relative to the current
    /// pose, `T_kabsch = T_ij Exp(delta_K)`, translation first.
    pub kabsch_delta: &'a Tensor,
}

/// Builds the `[B, POSE_INPUT_DIM]` input vector from an observation (differentiable in every
/// tensor of it).
pub fn pose_input(obs: &PoseObservation<'_>) -> Result<Tensor> {
    let b = obs.source.size().first().copied().unwrap_or(0);
    ensure_shape(obs.source, "source", &[Some(b), None, Some(3)])?;
    let m = obs.source.size()[1];
    if b == 0 || m == 0 {
        return Err(NetworkError::InputShape {
            name: "source",
            found: obs.source.size(),
            expected: "[B >= 1, M >= 1, 3]".to_string(),
        });
    }
    ensure_shape(obs.target, "target", &[Some(b), Some(m), Some(3)])?;
    ensure_shape(obs.weights, "weights", &[Some(b), Some(m)])?;
    ensure_shape(obs.rotation, "rotation", &[Some(b), Some(3), Some(3)])?;
    ensure_shape(obs.translation, "translation", &[Some(b), Some(3)])?;
    ensure_shape(obs.current_twist, "current_twist", &[Some(b), Some(6)])?;
    ensure_shape(obs.kabsch_delta, "kabsch_delta", &[Some(b), Some(6)])?;
    for (t, name) in [
        (obs.source, "source"),
        (obs.target, "target"),
        (obs.weights, "weights"),
        (obs.rotation, "rotation"),
        (obs.translation, "translation"),
        (obs.current_twist, "current_twist"),
        (obs.kabsch_delta, "kabsch_delta"),
    ] {
        ensure_float(t, name)?;
    }
    let device = obs.source.device();
    let f = |t: &Tensor| t.to_device(device).to_kind(Kind::Float);
    let weights = f(obs.weights);
    if weights.lt(0.0).any().int64_value(&[]) != 0 {
        return Err(NetworkError::InputValue {
            name: "weights",
            reason: "holds negative weights".to_string(),
        });
    }
    let total = weights.sum_dim_intlist([1].as_slice(), true, Kind::Float);
    let w_n = (&weights / total.clamp_min(1e-12)).unsqueeze(-1);
    let moved =
        f(obs.source).matmul(&f(obs.rotation).transpose(1, 2)) + f(obs.translation).unsqueeze(1);
    let residual = f(obs.target) - moved;
    let mean = (&w_n * &residual).sum_dim_intlist([1].as_slice(), false, Kind::Float);
    let centred = &residual - mean.unsqueeze(1);
    let cov = (&w_n * &centred).transpose(1, 2).matmul(&centred);
    let cov_upper = Tensor::stack(
        &[
            cov.select(1, 0).select(1, 0),
            cov.select(1, 0).select(1, 1),
            cov.select(1, 0).select(1, 2),
            cov.select(1, 1).select(1, 1),
            cov.select(1, 1).select(1, 2),
            cov.select(1, 2).select(1, 2),
        ],
        1,
    );
    let rms = (&w_n * residual.square())
        .sum_dim_intlist([1, 2].as_slice(), false, Kind::Float)
        .clamp_min(1e-12)
        .sqrt()
        .unsqueeze(1);
    let mass = total / m as f64;
    Ok(Tensor::cat(
        &[
            mean,
            cov_upper,
            rms,
            mass,
            f(obs.current_twist),
            f(obs.kabsch_delta),
        ],
        1,
    ))
}

/// The new hidden state and the predicted twist of one GRU step.
#[derive(Debug)]
pub struct PoseUpdate {
    /// `[B, hidden_dim]`.
    pub hidden: Tensor,
    /// `[B, 6]`: `delta`, translation first, to apply as `T_ij Exp(delta)`.
    pub twist: Tensor,
}

/// The GRU cell and its twist head.
#[derive(Debug)]
pub struct PoseGru {
    encoder: nn::Linear,
    update_gate: nn::Linear,
    reset_gate: nn::Linear,
    candidate: nn::Linear,
    head_hidden: nn::Linear,
    head_out: nn::Linear,
    hidden_dim: i64,
    update_scale: f64,
}

/// Builds the block on `p` (`encoder`, `update_gate`, `reset_gate`, `candidate`, `head.0`,
/// `head.1`, each with `.weight` and `.bias`).
pub fn pose_gru(p: &nn::Path, config: &PoseGruConfig) -> PoseGru {
    let h = config.hidden_dim;
    let lin = |name: &str, i: i64, o: i64| nn::linear(p / name, i, o, Default::default());
    let head_out = nn::linear(
        p / "head" / "1",
        h,
        6,
        nn::LinearConfig {
            ws_init: nn::Init::Randn {
                mean: 0.0,
                stdev: config.head_init_std,
            },
            bs_init: Some(nn::Init::Const(0.0)),
            bias: true,
        },
    );
    PoseGru {
        encoder: lin("encoder", POSE_INPUT_DIM, h),
        update_gate: lin("update_gate", 2 * h, h),
        reset_gate: lin("reset_gate", 2 * h, h),
        candidate: lin("candidate", 2 * h, h),
        head_hidden: nn::linear(p / "head" / "0", h, h, Default::default()),
        head_out,
        hidden_dim: h,
        update_scale: config.update_scale,
    }
}

impl PoseGru {
    /// Size of the hidden state.
    pub fn hidden_dim(&self) -> i64 {
        self.hidden_dim
    }

    /// The zero hidden state of `pairs` frame pairs.
    pub fn initial_hidden(&self, pairs: i64) -> Tensor {
        Tensor::zeros(
            [pairs, self.hidden_dim],
            (Kind::Float, self.encoder.ws.device()),
        )
    }

    /// One GRU step: `hidden [B, hidden_dim]`, `input [B, POSE_INPUT_DIM]`.
    pub fn step(&self, hidden: &Tensor, input: &Tensor) -> Result<PoseUpdate> {
        let b = input.size().first().copied().unwrap_or(0);
        ensure_shape(input, "pose_input", &[Some(b), Some(POSE_INPUT_DIM)])?;
        ensure_shape(hidden, "hidden", &[Some(b), Some(self.hidden_dim)])?;
        ensure_float(input, "pose_input")?;
        ensure_float(hidden, "hidden")?;
        let device = self.encoder.ws.device();
        let x = input.to_device(device).to_kind(Kind::Float);
        let h = hidden.to_device(device).to_kind(Kind::Float);
        let u = self.encoder.forward(&x).relu();
        let hu = Tensor::cat(&[&h, &u], 1);
        let z = self.update_gate.forward(&hu).sigmoid();
        let r = self.reset_gate.forward(&hu).sigmoid();
        let candidate = self
            .candidate
            .forward(&Tensor::cat(&[&r * &h, u], 1))
            .tanh();
        let hidden = (1.0 - &z) * &h + z * candidate;
        let twist = self
            .head_out
            .forward(&self.head_hidden.forward(&hidden).relu())
            * self.update_scale;
        Ok(PoseUpdate { hidden, twist })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn opts() -> (Kind, Device) {
        (Kind::Float, Device::Cpu)
    }

    #[test]
    fn input_of_exact_correspondences_has_zero_residual_statistics() {
        tch::manual_seed(7);
        let source = Tensor::randn([2, 10, 3], opts());
        let angle = 0.3f64;
        let (c, s) = (angle.cos() as f32, angle.sin() as f32);
        let r = Tensor::from_slice(&[c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0])
            .view([1, 3, 3])
            .repeat([2, 1, 1]);
        let t = Tensor::from_slice(&[0.1f32, -0.2, 0.3])
            .view([1, 3])
            .repeat([2, 1]);
        let target = source.matmul(&r.transpose(1, 2)) + t.unsqueeze(1);
        let weights = Tensor::rand([2, 10], opts());
        let zeros6 = Tensor::zeros([2, 6], opts());
        let obs = PoseObservation {
            source: &source,
            target: &target,
            weights: &weights,
            rotation: &r,
            translation: &t,
            current_twist: &zeros6,
            kabsch_delta: &zeros6,
        };
        let x = pose_input(&obs).unwrap();
        assert_eq!(x.size(), vec![2, POSE_INPUT_DIM]);
        let stats = x.narrow(1, 0, 10).abs().max().double_value(&[]);
        assert!(stats < 1e-4, "{stats}");
        let mass = x.select(1, 10);
        let expected = weights.mean_dim([1].as_slice(), false, Kind::Float);
        assert!((mass - expected).abs().max().double_value(&[]) < 1e-6);
    }

    #[test]
    fn residual_mean_and_rms_of_a_pure_offset() {
        let source = Tensor::zeros([1, 4, 3], opts());
        let target = Tensor::from_slice(&[0.0f32, 0.0, 2.0])
            .view([1, 1, 3])
            .repeat([1, 4, 1]);
        let weights = Tensor::ones([1, 4], opts());
        let r = Tensor::eye(3, opts()).unsqueeze(0);
        let t = Tensor::zeros([1, 3], opts());
        let z6 = Tensor::zeros([1, 6], opts());
        let obs = PoseObservation {
            source: &source,
            target: &target,
            weights: &weights,
            rotation: &r,
            translation: &t,
            current_twist: &z6,
            kabsch_delta: &z6,
        };
        let x: Vec<f32> = Vec::try_from(pose_input(&obs).unwrap().get(0)).unwrap();
        approx::assert_relative_eq!(x[2], 2.0, epsilon = 1e-6);
        approx::assert_relative_eq!(x[9], 2.0, epsilon = 1e-6);
        approx::assert_relative_eq!(x[10], 1.0, epsilon = 1e-6);
        for cov in &x[3..9] {
            approx::assert_relative_eq!(*cov, 0.0, epsilon = 1e-6);
        }
    }

    #[test]
    fn negative_weights_are_rejected() {
        let p = Tensor::zeros([1, 2, 3], opts());
        let w = Tensor::from_slice(&[1.0f32, -1.0]).view([1, 2]);
        let r = Tensor::eye(3, opts()).unsqueeze(0);
        let t = Tensor::zeros([1, 3], opts());
        let z6 = Tensor::zeros([1, 6], opts());
        let obs = PoseObservation {
            source: &p,
            target: &p,
            weights: &w,
            rotation: &r,
            translation: &t,
            current_twist: &z6,
            kabsch_delta: &z6,
        };
        assert!(matches!(
            pose_input(&obs),
            Err(NetworkError::InputValue {
                name: "weights",
                ..
            })
        ));
    }

    #[test]
    fn first_update_is_small_and_hidden_state_has_its_size() {
        tch::manual_seed(8);
        let vs = nn::VarStore::new(Device::Cpu);
        let config = PoseGruConfig::default();
        let gru = pose_gru(&vs.root(), &config);
        let h0 = gru.initial_hidden(3);
        let x = Tensor::randn([3, POSE_INPUT_DIM], opts());
        let out = gru.step(&h0, &x).unwrap();
        assert_eq!(out.hidden.size(), vec![3, config.hidden_dim]);
        assert_eq!(out.twist.size(), vec![3, 6]);
        let largest = out.twist.abs().max().double_value(&[]);
        assert!(largest > 0.0 && largest < 1e-2, "{largest}");
    }

    #[test]
    fn wrong_input_length_is_a_shape_error() {
        let vs = nn::VarStore::new(Device::Cpu);
        let gru = pose_gru(&vs.root(), &PoseGruConfig::default());
        let x = Tensor::zeros([2, POSE_INPUT_DIM - 1], opts());
        assert!(matches!(
            gru.step(&gru.initial_hidden(2), &x),
            Err(NetworkError::InputShape {
                name: "pose_input",
                ..
            })
        ));
    }
}
