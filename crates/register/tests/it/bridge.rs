//! The bridge against pure libtorch autograd on chains of tch and bridged ops.

use anchorreg::RegisterError;
use anchorreg::bridge::{BridgedOp, HostTensor, Tape};
use anchorreg::kernels::{KabschOp, RetractOp, SinkhornOp};
use anchorreg_matching::sinkhorn::SinkhornOptions;
use approx::assert_relative_eq;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

/// Standard-normal `f64` values of `shape` from a seeded generator of this test's own.
/// libtorch's global generator is shared by the tests of this binary, which run on several
/// threads: a seed set with `tch::manual_seed` may be consumed by another test in between.
fn seeded_normal(seed: u64, shape: &[i64]) -> Tensor {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let count: i64 = shape.iter().product();
    let values: Vec<f64> = (0..count)
        .map(|_| {
            // Box-Muller.
            let (u, v): (f64, f64) = (rng.random_range(f64::EPSILON..1.0), rng.random());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        })
        .collect();
    Tensor::from_slice(&values).view(shape)
}

/// Row-wise softmax over the last axis of a 2-D tensor, written by hand.
#[derive(Default)]
struct RowSoftmax {
    output: Option<HostTensor>,
}

impl BridgedOp for RowSoftmax {
    fn name(&self) -> &str {
        "row softmax"
    }

    fn forward(&mut self, inputs: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
        let x = &inputs[0];
        let cols = x.shape[1] as usize;
        let mut y = x.data.clone();
        for row in y.chunks_mut(cols) {
            let max = row.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let mut sum = 0.0;
            for v in row.iter_mut() {
                *v = (*v - max).exp();
                sum += *v;
            }
            row.iter_mut().for_each(|v| *v /= sum);
        }
        let y = HostTensor::new(y, x.shape.clone())?;
        self.output = Some(y.clone());
        Ok(vec![y])
    }

    fn backward(&self, output_grads: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
        let y = self.output.as_ref().expect("forward ran");
        let g = &output_grads[0];
        let cols = y.shape[1] as usize;
        let mut dx = vec![0.0; y.data.len()];
        for ((dx_row, y_row), g_row) in dx
            .chunks_mut(cols)
            .zip(y.data.chunks(cols))
            .zip(g.data.chunks(cols))
        {
            let dot: f64 = y_row.iter().zip(g_row).map(|(a, b)| a * b).sum();
            for c in 0..cols {
                dx_row[c] = y_row[c] * (g_row[c] - dot);
            }
        }
        Ok(vec![HostTensor::new(dx, y.shape.clone())?])
    }
}

/// `y = a * b` elementwise, two inputs.
struct Product {
    inputs: Vec<HostTensor>,
}

impl BridgedOp for Product {
    fn name(&self) -> &str {
        "product"
    }

    fn forward(&mut self, inputs: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
        self.inputs = inputs.to_vec();
        let data = inputs[0]
            .data
            .iter()
            .zip(&inputs[1].data)
            .map(|(a, b)| a * b)
            .collect();
        Ok(vec![HostTensor::new(data, inputs[0].shape.clone())?])
    }

    fn backward(&self, g: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
        let ga = g[0]
            .data
            .iter()
            .zip(&self.inputs[1].data)
            .map(|(g, b)| g * b)
            .collect();
        let gb = g[0]
            .data
            .iter()
            .zip(&self.inputs[0].data)
            .map(|(g, a)| g * a)
            .collect();
        Ok(vec![
            HostTensor::new(ga, self.inputs[0].shape.clone())?,
            HostTensor::new(gb, self.inputs[1].shape.clone())?,
        ])
    }
}

fn values(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_kind(Kind::Double).contiguous().view([-1])).unwrap()
}

fn params() -> (Tensor, Tensor) {
    let w = seeded_normal(7, &[3, 4]).set_requires_grad(true);
    let b = seeded_normal(8, &[3, 4]).set_requires_grad(true);
    (w, b)
}

/// bridged softmax -> tch op -> bridged product (reusing an earlier value) -> bridged
/// softmax -> loss that also reads a parameter directly.
#[test]
fn chained_bridged_ops_match_pure_autograd() {
    let (w, b) = params();
    let target = Tensor::from_slice(&[0.1f64, 0.7, 0.1, 0.1]).view([1, 4]);

    // Pure libtorch reference.
    let a = (&w * 2.0 + &b).softmax(-1, Kind::Double);
    let c = a.tanh() * 3.0;
    let d = &c * &a;
    let e = d.softmax(-1, Kind::Double);
    let loss_ref =
        (&e - &target).pow_tensor_scalar(2).sum(Kind::Double) + (&w * &b).sum(Kind::Double);
    let reference = Tensor::run_backward(&[&loss_ref], &[&w, &b], false, false);

    // The same chain with three bridged ops.
    let (w2, b2) = params();
    let mut tape = Tape::new();
    let x = &w2 * 2.0 + &b2;
    let a = tape
        .apply(Box::new(RowSoftmax::default()), &[&x])
        .unwrap()
        .remove(0);
    let c = a.tanh() * 3.0;
    let d = tape
        .apply(Box::new(Product { inputs: vec![] }), &[&c, &a])
        .unwrap()
        .remove(0);
    let e = tape
        .apply(Box::new(RowSoftmax::default()), &[&d])
        .unwrap()
        .remove(0);
    let loss =
        (&e - &target).pow_tensor_scalar(2).sum(Kind::Double) + (&w2 * &b2).sum(Kind::Double);
    assert_eq!(tape.len(), 3);
    assert_relative_eq!(
        loss.double_value(&[]),
        loss_ref.double_value(&[]),
        epsilon = 1e-12
    );
    let bridged = tape.backward(&loss, &[w2, b2]).unwrap();

    for (got, want) in bridged.iter().zip(&reference) {
        for (g, r) in values(got).iter().zip(values(want)) {
            assert_relative_eq!(*g, r, epsilon = 1e-12, max_relative = 1e-10);
        }
    }
}

#[test]
fn a_parameter_the_loss_does_not_reach_gets_zero_gradient() {
    let (w, b) = params();
    let mut tape = Tape::new();
    let a = tape
        .apply(Box::new(RowSoftmax::default()), &[&w])
        .unwrap()
        .remove(0);
    let loss = a.select(1, 0).sum(Kind::Double);
    let grads = tape.backward(&loss, &[w, b]).unwrap();
    assert!(values(&grads[0]).iter().any(|v| v.abs() > 1e-6));
    assert!(values(&grads[1]).iter().all(|v| *v == 0.0));
}

#[test]
fn a_backward_that_returns_the_wrong_shape_is_an_error() {
    struct Broken;
    impl BridgedOp for Broken {
        fn name(&self) -> &str {
            "broken"
        }
        fn forward(&mut self, inputs: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
            Ok(vec![inputs[0].clone()])
        }
        fn backward(&self, _: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
            Ok(vec![HostTensor::zeros(&[1])])
        }
    }
    let (w, _) = params();
    let mut tape = Tape::new();
    let y = tape.apply(Box::new(Broken), &[&w]).unwrap().remove(0);
    let loss = y.sum(Kind::Double);
    assert!(matches!(
        tape.backward(&loss, &[w]),
        Err(RegisterError::Shape { .. })
    ));
}

mod kabsch {

    use super::*;

    /// Weighted Kabsch written with tch ops (autograd through the SVD).
    pub fn kabsch_reference(src: &Tensor, dst: &Tensor, w: &Tensor) -> (Tensor, Tensor) {
        let wn = w / w.sum(Kind::Double);
        let mx = (src * wn.unsqueeze(1)).sum_dim_intlist(0, false, Kind::Double);
        let my = (dst * wn.unsqueeze(1)).sum_dim_intlist(0, false, Kind::Double);
        let xc = src - mx.unsqueeze(0);
        let yc = dst - my.unsqueeze(0);
        let h = (xc * wn.unsqueeze(1)).transpose(0, 1).matmul(&yc);
        let (u, _s, v) = h.svd(true, true);
        let d = v.matmul(&u.transpose(0, 1)).det().sign();
        let ones = Tensor::ones([2], (Kind::Double, tch::Device::Cpu));
        let diag = Tensor::cat(&[ones, d.unsqueeze(0)], 0).diag(0);
        let r = v.matmul(&diag).matmul(&u.transpose(0, 1));
        let t = &my - r.matmul(&mx);
        (r, t)
    }

    /// Exp of a translation-first twist written with tch ops (Rodrigues, `|omega| > 0`).
    pub fn exp_reference(xi: &Tensor) -> (Tensor, Tensor) {
        let v = xi.narrow(0, 0, 3);
        let w = xi.narrow(0, 3, 3);
        let theta = w.square().sum(Kind::Double).sqrt();
        let zero = Tensor::zeros([], (Kind::Double, tch::Device::Cpu));
        let k = Tensor::stack(
            &[
                zero.shallow_clone(),
                -w.get(2),
                w.get(1),
                w.get(2),
                zero.shallow_clone(),
                -w.get(0),
                -w.get(1),
                w.get(0),
                zero,
            ],
            0,
        )
        .view([3, 3]);
        let eye = Tensor::eye(3, (Kind::Double, tch::Device::Cpu));
        let a = theta.sin() / &theta;
        let b = (1.0 - theta.cos()) / theta.square();
        let c = (&theta - theta.sin()) / theta.pow_tensor_scalar(3);
        let k2 = k.matmul(&k);
        let r = &eye + &k * &a + &k2 * &b;
        let jl = &eye + &k * &b + &k2 * &c;
        (r, jl.matmul(&v))
    }

    #[test]
    fn kabsch_then_retraction_matches_autograd_through_tch_references() {
        let make = || {
            let src = seeded_normal(12, &[30, 3]).set_requires_grad(true);
            let noise = seeded_normal(13, &[30, 3]) * 0.05;
            let w_logits = seeded_normal(14, &[30]).set_requires_grad(true);
            let xi = (seeded_normal(15, &[6]) * 0.3).set_requires_grad(true);
            (src, noise, w_logits, xi)
        };
        let truth_r = exp_reference(&Tensor::from_slice(&[0.2f64, -0.1, 0.3, 0.4, -0.2, 0.5]))
            .0
            .detach();
        let truth_t = Tensor::from_slice(&[0.1f64, 0.2, -0.3]);
        let target_of = |src: &Tensor, noise: &Tensor| {
            src.detach().matmul(&truth_r.transpose(0, 1)) + truth_t.unsqueeze(0) + noise
        };
        let probe = seeded_normal(11, &[3, 4]);
        let loss_of = |r: &Tensor, t: &Tensor, src: &Tensor| {
            (r.matmul(&src.narrow(0, 0, 3).transpose(0, 1)) + t.unsqueeze(1))
                .matmul(&probe)
                .tanh()
                .sum(Kind::Double)
        };

        let (src, noise, w_logits, xi) = make();
        let dst = target_of(&src, &noise);
        let w = w_logits.softmax(0, Kind::Double);
        let (r, t) = kabsch_reference(&(&src * 1.0), &dst, &w);
        let (re, te) = exp_reference(&xi);
        let (r2, t2) = (r.matmul(&re), r.matmul(&te) + &t);
        let loss_ref = loss_of(&r2, &t2, &src);
        let reference = Tensor::run_backward(&[&loss_ref], &[&src, &w_logits, &xi], false, false);

        let (src, noise, w_logits, xi) = make();
        let dst = target_of(&src, &noise);
        let w = w_logits.softmax(0, Kind::Double);
        let mut tape = Tape::new();
        let scaled = &src * 1.0;
        let pose = tape
            .apply(Box::new(KabschOp::default()), &[&scaled, &dst, &w])
            .unwrap();
        let moved = tape
            .apply(Box::new(RetractOp::default()), &[&pose[0], &pose[1], &xi])
            .unwrap();
        let loss = loss_of(&moved[0], &moved[1], &src);
        assert_relative_eq!(
            loss.double_value(&[]),
            loss_ref.double_value(&[]),
            epsilon = 1e-9
        );
        let bridged = tape.backward(&loss, &[src, w_logits, xi]).unwrap();

        for (got, want) in bridged.iter().zip(&reference) {
            for (g, r) in values(got).iter().zip(values(want)) {
                assert_relative_eq!(*g, r, epsilon = 1e-7, max_relative = 1e-6);
            }
        }
    }
}

/// SuperGlue's log-domain Sinkhorn with slack written with tch ops, unrolled (the
/// autograd reference), returning the augmented plan (marginals `[1..1, n]`, `[1..1, m]`).
fn sinkhorn_reference(scores: &Tensor, alpha: &Tensor, iterations: usize) -> Tensor {
    let (m, n) = (scores.size()[0], scores.size()[1]);
    let opts = (Kind::Double, tch::Device::Cpu);
    let bins0 = alpha.expand([m, 1], false);
    let bins1 = alpha.expand([1, n], false);
    let corner = alpha.view([1, 1]);
    let top = Tensor::cat(&[scores.shallow_clone(), bins0], 1);
    let bottom = Tensor::cat(&[bins1, corner], 1);
    let couplings = Tensor::cat(&[top, bottom], 0);
    let log_a = Tensor::cat(
        &[
            Tensor::zeros([m], opts),
            Tensor::from_slice(&[(n as f64).ln()]),
        ],
        0,
    );
    let log_b = Tensor::cat(
        &[
            Tensor::zeros([n], opts),
            Tensor::from_slice(&[(m as f64).ln()]),
        ],
        0,
    );
    let mut f = Tensor::zeros([m + 1], opts);
    let mut g = Tensor::zeros([n + 1], opts);
    for _ in 0..iterations {
        f = &log_a - (&couplings + g.unsqueeze(0)).logsumexp([1], false);
        g = &log_b - (&couplings + f.unsqueeze(1)).logsumexp([0], false);
    }
    (couplings + f.unsqueeze(1) + g.unsqueeze(0)).exp()
}

/// The chain the trainer runs: Sinkhorn -> tch op -> Kabsch -> retraction -> Sinkhorn,
/// bridged, against autograd through tch references of every kernel.
#[test]
fn sinkhorn_kabsch_retraction_sinkhorn_chain_matches_autograd() {
    let iterations = 300;
    let make = || {
        let features = seeded_normal(21, &[8, 4]).set_requires_grad(true);
        let alpha = Tensor::from_slice(&[0.5f64])
            .view([])
            .set_requires_grad(true);
        let xi = (seeded_normal(22, &[6]) * 0.2).set_requires_grad(true);
        let points = seeded_normal(23, &[8, 3]);
        let moved = points.shallow_clone() * 0.9 + 0.1;
        (features, alpha, xi, points, moved)
    };
    // Scores of frame-i against frame-j points: a feature similarity of the two views.
    let scores_of = |f: &Tensor| f.matmul(&f.transpose(0, 1)) * 0.5;
    let loss_of = |plan: &Tensor| {
        plan.narrow(0, 0, 8)
            .narrow(1, 0, 8)
            .diag(0)
            .sum(Kind::Double)
    };
    let second_scores = |r: &Tensor, t: &Tensor, points: &Tensor, moved: &Tensor| {
        let p = points.matmul(&r.transpose(0, 1)) + t.unsqueeze(0);
        -(p.unsqueeze(1) - moved.unsqueeze(0))
            .square()
            .sum_dim_intlist(2, false, Kind::Double)
    };

    // Reference: every kernel in tch ops.
    let (features, alpha, xi, points, moved) = make();
    let plan = sinkhorn_reference(&scores_of(&features), &alpha, iterations);
    let weights = plan.narrow(0, 0, 8).narrow(1, 0, 8).diag(0) * 2.0; // tch op
    let (r, t) = kabsch::kabsch_reference(&points, &moved, &weights);
    let (re, te) = kabsch::exp_reference(&xi);
    let (r2, t2) = (r.matmul(&re), r.matmul(&te) + &t);
    let plan2 = sinkhorn_reference(
        &second_scores(&r2, &t2, &points, &moved),
        &alpha,
        iterations,
    );
    let loss_ref = loss_of(&plan2);
    let reference = Tensor::run_backward(&[&loss_ref], &[&features, &alpha, &xi], false, false);

    // Bridged: the hand-written kernels.
    let (features, alpha, xi, points, moved) = make();
    let options = SinkhornOptions::to_tolerance(1e-12, iterations);
    let mut tape = Tape::new();
    let plan = tape
        .apply(
            Box::new(SinkhornOp::new(options)),
            &[&scores_of(&features), &alpha],
        )
        .unwrap()
        .remove(0);
    let weights = plan.narrow(0, 0, 8).narrow(1, 0, 8).diag(0) * 2.0;
    let pose = tape
        .apply(Box::new(KabschOp::default()), &[&points, &moved, &weights])
        .unwrap();
    let pose2 = tape
        .apply(Box::new(RetractOp::default()), &[&pose[0], &pose[1], &xi])
        .unwrap();
    let scores2 = second_scores(&pose2[0], &pose2[1], &points, &moved);
    let plan2 = tape
        .apply(Box::new(SinkhornOp::new(options)), &[&scores2, &alpha])
        .unwrap()
        .remove(0);
    let loss = loss_of(&plan2);
    assert_relative_eq!(
        loss.double_value(&[]),
        loss_ref.double_value(&[]),
        max_relative = 1e-8
    );
    let bridged = tape.backward(&loss, &[features, alpha, xi]).unwrap();

    for (got, want) in bridged.iter().zip(&reference) {
        for (g, r) in values(got).iter().zip(values(want)) {
            assert_relative_eq!(*g, r, epsilon = 1e-6, max_relative = 1e-5);
        }
    }
}

/// The coarse matching's op: host copies and plan in `f32`, backward solved to `1e-6`.
/// Against the `f64` op on a 300 x 260 problem of descriptor-like scores, the plan and
/// both gradients agree to `f32` precision, and the plan tensor keeps the input's kind.
#[test]
fn the_f32_sinkhorn_op_agrees_with_the_f64_op() {
    use anchorreg::pipeline::anchors::COARSE_BACKWARD_TOLERANCE;
    use anchorreg_matching::sinkhorn::BackwardOptions;

    let (m, n) = (300, 260);
    let upstream = seeded_normal(21, &[m + 1, n + 1]);
    let run = |kind: Kind| {
        let scores = (seeded_normal(20, &[m, n]) * 3.0)
            .to_kind(kind)
            .set_requires_grad(true);
        let alpha = Tensor::from(0.5f64).to_kind(kind).set_requires_grad(true);
        let options = SinkhornOptions::to_tolerance(1e-6, 30);
        let mut tape = Tape::new();
        let plan = if kind == Kind::Float {
            let backward = BackwardOptions {
                tolerance: COARSE_BACKWARD_TOLERANCE,
                ..BackwardOptions::default()
            };
            tape.apply(
                Box::new(SinkhornOp::<f32>::with_backward(options, backward)),
                &[&scores, &alpha],
            )
        } else {
            tape.apply(Box::new(SinkhornOp::new(options)), &[&scores, &alpha])
        }
        .unwrap()
        .remove(0);
        assert_eq!(plan.kind(), kind);
        let loss = (&plan * upstream.to_kind(kind)).sum(Kind::Double);
        let grads = tape.backward(&loss, &[scores, alpha]).unwrap();
        (values(&plan), values(&grads[0]), values(&grads[1]))
    };
    let (plan32, scores32, alpha32) = run(Kind::Float);
    let (plan64, scores64, alpha64) = run(Kind::Double);
    let max_abs = |v: &[f64]| v.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    for (got, want, what) in [
        (&plan32, &plan64, "plan"),
        (&scores32, &scores64, "score gradient"),
    ] {
        let scale = max_abs(want);
        let diff = got
            .iter()
            .zip(want.iter())
            .fold(0.0f64, |a, (g, w)| a.max((g - w).abs()));
        assert!(diff <= 1e-4 * scale, "{what}: {diff} against {scale}");
    }
    assert_relative_eq!(alpha32[0], alpha64[0], max_relative = 1e-3);
}
