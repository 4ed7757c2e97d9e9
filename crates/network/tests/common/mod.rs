//! Shared inputs of the integration tests: random images and scene geometry from a seeded
//! libtorch generator.

#![allow(dead_code)]

use tch::{Device, Kind, Tensor};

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
