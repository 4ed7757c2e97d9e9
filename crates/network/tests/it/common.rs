//! Shared inputs of the integration tests: random images and scene geometry from a seeded
//! libtorch generator, and the lock every test that uses that generator holds.

#![allow(dead_code)]

use std::sync::{Mutex, MutexGuard, PoisonError};

use anchorreg_network::{FeatureNetwork, POSE_INPUT_DIM, PoseObservation, gru::pose_input};
use tch::{Device, Kind, Tensor};

/// libtorch's random generator is global, and all the tests of this binary share one process:
/// every test that seeds or draws from it holds this lock, so a seeded test draws only its own
/// numbers.
static GENERATOR: Mutex<()> = Mutex::new(());

/// Holds libtorch's global generator until the guard drops (see [`GENERATOR`]).
pub fn lock_generator() -> MutexGuard<'static, ()> {
    GENERATOR.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Random RGB images `[n, 3, size, size]` in `[0, 1]`.
pub fn images(n: i64, size: i64) -> Tensor {
    Tensor::rand([n, 3, size, size], (Kind::Float, Device::Cpu))
}

/// Random geometry for `n` frames of `size x size` images: points on the `size/2` grid
/// (depth 1..3 m), `k` anchors per frame taken among the points, a few invalid pixels and,
/// in frame 0, one invalid anchor.
pub struct Geometry {
    pub points: Tensor,
    pub point_valid: Tensor,
    pub anchors: Tensor,
    pub anchor_valid: Tensor,
}

pub fn geometry(n: i64, size: i64, k: i64) -> Geometry {
    let h = size / 2;
    let opts = (Kind::Float, Device::Cpu);
    let xy = Tensor::rand([n, 2, h, h], opts) * 2.0 - 1.0;
    let z = Tensor::rand([n, 1, h, h], opts) * 2.0 + 1.0;
    let points = Tensor::cat(&[xy * &z, z], 1);
    let point_valid = Tensor::rand([n, h, h], opts).gt(0.1);
    let flat = points.view([n, 3, h * h]).permute([0, 2, 1]);
    let index = Tensor::randint(h * h, [n, k], (Kind::Int64, Device::Cpu));
    let anchors = flat.gather(1, &index.unsqueeze(-1).expand([n, k, 3], false), false);
    let anchor_valid = Tensor::ones([n, k], (Kind::Bool, Device::Cpu));
    let _ = anchor_valid.get(0).get(k - 1).fill_(0);
    Geometry {
        points,
        point_valid,
        anchors,
        anchor_valid,
    }
}

impl Geometry {
    pub fn view(&self) -> anchorreg_network::AnchorGeometry<'_> {
        anchorreg_network::AnchorGeometry {
            points: &self.points,
            point_valid: Some(&self.point_valid),
            anchors: &self.anchors,
            anchor_valid: Some(&self.anchor_valid),
        }
    }
}

/// Largest absolute entry-wise difference.
pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

/// Whether two tensors are equal bit for bit (same shape, same values).
pub fn bit_equal(a: &Tensor, b: &Tensor) -> bool {
    a.size() == b.size() && a.kind() == b.kind() && a.equal(b)
}

/// A loss touching every output: descriptors, a GRU step fed by pose statistics, the scalars.
pub fn loss(net: &FeatureNetwork, frames: i64) -> Tensor {
    let images = images(frames, 64);
    let geometry = geometry(frames, 64, 6);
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
