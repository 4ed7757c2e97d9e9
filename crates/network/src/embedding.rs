//! The anchor point distance embedding `r_p` (paper, Pixel Level Matching).
//!
//! For a pixel `p` with back-projected point `x_p` in its frame's camera coordinates and the
//! frame's anchor points `a_1..a_K` (same coordinates),
//!
//! ```text
//! rho_p = (1/K) sum_k |x_p - a_k|
//! r_p[2i]   = sin(rho_p / sigma_d * omega_i)
//! r_p[2i+1] = cos(rho_p / sigma_d * omega_i),     omega_i = 10000^(-2i/E)
//! ```
//!
//! the sinusoidal encoding of Vaswani et al. applied to `rho_p / sigma_d` (as GeoTransformer
//! applies it to pairwise distances). `rho_p` only involves distances inside one frame, so
//! `r_p` is invariant to any rigid motion of the frame's points and anchors together. Pixels
//! without a valid point get `r_p = 0`; invalid anchors are left out of the mean; a frame
//! without any valid anchor (an anchor track may miss some views) gets `r_p = 0` everywhere.

use tch::{Kind, Tensor};

use crate::tensor_util::{ensure_finite, ensure_shape};
use crate::{NetworkError, Result};

/// Back-projected points and anchors of a batch of frames, all in each frame's own camera
/// coordinates (metres).
#[derive(Debug, Clone, Copy)]
pub struct AnchorGeometry<'a> {
    /// `[N, 3, h, w]`: the 3D point of every pixel of the 1/2-resolution grid (any value,
    /// NaN included, where `point_valid` is false).
    pub points: &'a Tensor,
    /// `[N, h, w]`, boolean or 0/1: which pixels have a point (valid depth). `None`: all.
    pub point_valid: Option<&'a Tensor>,
    /// `[N, K, 3]`: the anchor points of each frame (any value where `anchor_valid` is false).
    pub anchors: &'a Tensor,
    /// `[N, K]`, boolean or 0/1: which anchors exist (frames may have fewer than `K`).
    /// `None`: all.
    pub anchor_valid: Option<&'a Tensor>,
}

/// Validated, flattened form of [`AnchorGeometry`]: `points [N, P, 3]`, `point_valid [N, P]`
/// (float 0/1), `anchors [N, K, 3]`, `anchor_valid [N, K]` (float 0/1).
#[derive(Debug)]
pub(crate) struct FlatGeometry {
    pub points: Tensor,
    pub point_valid: Tensor,
    pub anchors: Tensor,
    pub anchor_valid: Tensor,
}

/// [`FlatGeometry`] on the host ([`AnchorGeometry::host_flatten`]): points `[N, 3, L]`
/// channel-major, point validity `[N, L]`, anchors `[N, K, 3]`, anchor validity `[N, K]`
/// (0/1), invalid entries zeroed.
#[derive(Debug)]
pub(crate) struct HostGeometry {
    pub points: Vec<f32>,
    pub point_valid: Vec<f32>,
    pub anchors: Vec<f32>,
    pub anchor_valid: Vec<f32>,
}

impl AnchorGeometry<'_> {
    /// Checks shapes and kinds against `frames` frames of an `h x w` grid; returns the
    /// anchor count `K`.
    fn check(&self, frames: i64, h: i64, w: i64) -> Result<i64> {
        ensure_shape(
            self.points,
            "points",
            &[Some(frames), Some(3), Some(h), Some(w)],
        )?;
        ensure_shape(self.anchors, "anchors", &[Some(frames), None, Some(3)])?;
        for (t, name) in [(self.points, "points"), (self.anchors, "anchors")] {
            if !t.is_floating_point() {
                return Err(NetworkError::InputValue {
                    name,
                    reason: format!("kind {:?} is not a floating-point kind", t.kind()),
                });
            }
        }
        let k = self.anchors.size()[1];
        if let Some(v) = self.point_valid {
            ensure_shape(v, "point_valid", &[Some(frames), Some(h), Some(w)])?;
        }
        if let Some(v) = self.anchor_valid {
            ensure_shape(v, "anchor_valid", &[Some(frames), Some(k)])?;
        }
        Ok(k)
    }

    /// Checks shapes against `frames` frames of an `h x w` grid, flattens the grid and moves
    /// everything to `device`.
    pub(crate) fn flatten(
        &self,
        frames: i64,
        h: i64,
        w: i64,
        device: tch::Device,
    ) -> Result<FlatGeometry> {
        let k = self.check(frames, h, w)?;
        let point_valid = match self.point_valid {
            Some(v) => v.to_device(device).to_kind(Kind::Bool),
            None => Tensor::ones([frames, h, w], (Kind::Bool, device)),
        };
        let anchor_valid = match self.anchor_valid {
            Some(v) => v.to_device(device).to_kind(Kind::Bool),
            None => Tensor::ones([frames, k], (Kind::Bool, device)),
        };
        // Invalid entries may hold anything (NaN for missing depth): zero them, then require
        // the valid ones to be finite.
        let points = self
            .points
            .to_device(device)
            .to_kind(Kind::Float)
            .masked_fill(&point_valid.logical_not().unsqueeze(1), 0.0);
        ensure_finite(&points, "points")?;
        let anchors = self
            .anchors
            .to_device(device)
            .to_kind(Kind::Float)
            .masked_fill(&anchor_valid.logical_not().unsqueeze(-1), 0.0);
        ensure_finite(&anchors, "anchors")?;
        Ok(FlatGeometry {
            points: points.view([frames, 3, h * w]).permute([0, 2, 1]),
            point_valid: point_valid.to_kind(Kind::Float).view([frames, h * w]),
            anchors,
            anchor_valid: anchor_valid.to_kind(Kind::Float),
        })
    }

    /// [`Self::flatten`] onto the host, with the same checks and errors: one read of each
    /// tensor instead of a dozen libtorch passes (the registrar's fine stage). `None` where
    /// a tensor cannot be read as `f32`.
    pub(crate) fn host_flatten(&self, frames: i64, h: i64, w: i64) -> Result<Option<HostGeometry>> {
        let k = self.check(frames, h, w)?;
        let read = |t: &Tensor| {
            Vec::<f32>::try_from(
                t.to_device(tch::Device::Cpu)
                    .to_kind(Kind::Float)
                    .contiguous()
                    .view([-1]),
            )
            .ok()
        };
        let ones = |len: i64| vec![1.0f32; usize::try_from(len).unwrap_or(0)];
        let (Some(mut points), Some(mut anchors)) = (read(self.points), read(self.anchors)) else {
            return Ok(None);
        };
        let point_valid = match self.point_valid {
            Some(v) => read(v),
            None => Some(ones(frames * h * w)),
        };
        let anchor_valid = match self.anchor_valid {
            Some(v) => read(v),
            None => Some(ones(frames * k)),
        };
        let (Some(mut point_valid), Some(mut anchor_valid)) = (point_valid, anchor_valid) else {
            return Ok(None);
        };
        let length = usize::try_from(h * w).unwrap_or(0);
        // Non-zero validity counts as valid, as its `Bool` conversion does.
        for v in point_valid.iter_mut().chain(anchor_valid.iter_mut()) {
            *v = if *v != 0.0 { 1.0 } else { 0.0 };
        }
        for (frame, valid) in point_valid.chunks(length.max(1)).enumerate() {
            let coordinates = &mut points[frame * 3 * length..(frame + 1) * 3 * length];
            for axis in coordinates.chunks_mut(length.max(1)) {
                for (x, v) in axis.iter_mut().zip(valid) {
                    if *v == 0.0 {
                        *x = 0.0;
                    }
                }
            }
        }
        for (anchor, v) in anchors.chunks_mut(3).zip(&anchor_valid) {
            if *v == 0.0 {
                anchor.fill(0.0);
            }
        }
        for (values, name) in [(&points, "points"), (&anchors, "anchors")] {
            if values.iter().any(|x| !x.is_finite()) {
                return Err(NetworkError::InputValue {
                    name,
                    reason: "holds NaN or infinite values".to_string(),
                });
            }
        }
        Ok(Some(HostGeometry {
            points,
            point_valid,
            anchors,
            anchor_valid,
        }))
    }
}

/// `rho_p`: the mean distance of each point to the valid anchors of its frame.
///
/// `points [N, P, 3]`, `anchors [N, K, 3]`, `anchor_valid [N, K]` (float 0/1); returns
/// `[N, P]`. Errors when a frame has no valid anchor.
pub fn anchor_mean_distance(
    points: &Tensor,
    anchors: &Tensor,
    anchor_valid: &Tensor,
) -> Result<Tensor> {
    let n = points.size().first().copied().unwrap_or(0);
    ensure_shape(points, "points", &[Some(n), None, Some(3)])?;
    ensure_shape(anchors, "anchors", &[Some(n), None, Some(3)])?;
    let k = anchors.size()[1];
    ensure_shape(anchor_valid, "anchor_valid", &[Some(n), Some(k)])?;
    let (rho, has_anchor) = mean_distance(points, anchors, anchor_valid);
    let empty = has_anchor.logical_not().nonzero();
    if empty.size()[0] > 0 {
        return Err(NetworkError::InputValue {
            name: "anchor_valid",
            reason: format!("frame {} has no valid anchor", empty.int64_value(&[0, 0])),
        });
    }
    Ok(rho)
}

/// `rho [N, P]` (0 in frames without a valid anchor) and which frames have one (`[N]`, bool).
fn mean_distance(points: &Tensor, anchors: &Tensor, anchor_valid: &Tensor) -> (Tensor, Tensor) {
    let counts = anchor_valid.sum_dim_intlist([1].as_slice(), false, Kind::Float);
    let has_anchor = counts.gt(0.5);
    if let Some(rho) = mean_distance_on_host(points, anchors, anchor_valid) {
        return (rho, has_anchor);
    }
    // |p - a|^2 = |p|^2 + |a|^2 - 2 p.a keeps memory at N*P*K instead of N*P*K*3.
    let pp = points
        .square()
        .sum_dim_intlist([-1].as_slice(), true, Kind::Float);
    let aa = anchors
        .square()
        .sum_dim_intlist([-1].as_slice(), false, Kind::Float);
    let cross = points.matmul(&anchors.transpose(1, 2));
    let dist = (pp + aa.unsqueeze(1) - cross * 2.0).clamp_min(1e-12).sqrt();
    let weighted =
        (dist * anchor_valid.unsqueeze(1)).sum_dim_intlist([-1].as_slice(), false, Kind::Float);
    (weighted / counts.clamp_min(1.0).unsqueeze(1), has_anchor)
}

/// [`mean_distance`]'s `rho` computed on the host where nothing asks for its gradient and
/// the tensors live on the CPU (`None` otherwise): each distance `|x_p - a_k|` directly,
/// the pixels of a frame in one vectorized sweep per anchor, instead of libtorch's seven
/// passes over an `N x P x K` tensor (at 256 x 256 input, 2 frames and 64 anchors, 2M
/// distances). The direct difference is also free of the cancellation in
/// `|p|^2 + |a|^2 - 2 p.a`, so values agree with the tensor form to its rounding.
fn mean_distance_on_host(
    points: &Tensor,
    anchors: &Tensor,
    anchor_valid: &Tensor,
) -> Option<Tensor> {
    let on_cpu = [points, anchors, anchor_valid]
        .iter()
        .all(|t| t.device() == tch::Device::Cpu);
    if !on_cpu || points.requires_grad() || anchors.requires_grad() {
        return None;
    }
    let (n, p, k) = (points.size()[0], points.size()[1], anchors.size()[1]);
    // Channel-major [N, 3, P]: the layout `AnchorGeometry::flatten` permuted from.
    let coords = Vec::<f32>::try_from(
        points
            .to_kind(Kind::Float)
            .permute([0, 2, 1])
            .contiguous()
            .view([-1]),
    )
    .ok()?;
    let anchor_coords =
        Vec::<f32>::try_from(anchors.to_kind(Kind::Float).contiguous().view([-1])).ok()?;
    let valid =
        Vec::<f32>::try_from(anchor_valid.to_kind(Kind::Float).contiguous().view([-1])).ok()?;
    let (n, p, k) = (
        usize::try_from(n).ok()?,
        usize::try_from(p).ok()?,
        usize::try_from(k).ok()?,
    );
    if coords.len() != n * 3 * p || anchor_coords.len() != n * k * 3 || valid.len() != n * k {
        return None;
    }
    let mut rho = vec![0.0f32; n * p];
    for (frame, out) in rho.chunks_mut(p.max(1)).enumerate().take(n) {
        frame_mean_distance(
            &coords[frame * 3 * p..(frame + 1) * 3 * p],
            &anchor_coords[frame * k * 3..(frame + 1) * k * 3],
            &valid[frame * k..(frame + 1) * k],
            out,
        );
    }
    Some(Tensor::from_slice(&rho).view([n as i64, p as i64]))
}

/// `rho` of one frame on the host: `points` channel-major `[3, P]`, `anchors` `[K, 3]`,
/// `anchor_valid` `[K]` (0/1), `rho` `[P]` out (0 without a valid anchor).
pub(crate) fn frame_mean_distance(
    points: &[f32],
    anchors: &[f32],
    anchor_valid: &[f32],
    rho: &mut [f32],
) {
    let p = rho.len();
    let (xs, rest) = points.split_at(p.min(points.len()));
    let (ys, zs) = rest.split_at(p.min(rest.len()));
    rho.fill(0.0);
    let mut count = 0.0f32;
    for (anchor, valid) in anchors.chunks_exact(3).zip(anchor_valid) {
        if *valid <= 0.5 {
            continue;
        }
        count += 1.0;
        let [ax, ay, az] = [anchor[0], anchor[1], anchor[2]];
        for (((o, x), y), z) in rho.iter_mut().zip(xs).zip(ys).zip(zs) {
            let (dx, dy, dz) = (x - ax, y - ay, z - az);
            *o += (dx * dx + dy * dy + dz * dz).max(1e-12).sqrt();
        }
    }
    let scale = 1.0 / count.max(1.0);
    for o in rho.iter_mut() {
        *o *= scale;
    }
}

/// The sinusoidal encoding of `x` (any shape `S`) with `dim` channels: `[S.., dim]`, sine and
/// cosine of each frequency interleaved.
pub fn sinusoidal_encoding(x: &Tensor, dim: i64) -> Tensor {
    let half = dim / 2;
    let device = x.device();
    let i = Tensor::arange(half, (Kind::Float, device));
    let omega = (i * (-2.0 * 10000f64.ln() / dim as f64)).exp();
    let angles = x.to_kind(Kind::Float).unsqueeze(-1) * omega;
    let mut shape = x.size();
    shape.push(dim);
    Tensor::stack(&[angles.sin(), angles.cos()], -1).reshape(shape)
}

/// `r_p` for flattened geometry: `[N, P, dim]`, zero where the point is invalid and in
/// frames without any valid anchor (no anchor, no distance to encode).
pub(crate) fn distance_embedding(
    geometry: &FlatGeometry,
    sigma_d: &Tensor,
    dim: i64,
) -> Result<Tensor> {
    let (rho, has_anchor) =
        mean_distance(&geometry.points, &geometry.anchors, &geometry.anchor_valid);
    let encoding = sinusoidal_encoding(&(rho / sigma_d), dim);
    let keep = &geometry.point_valid * has_anchor.to_kind(Kind::Float).unsqueeze(1);
    Ok(encoding * keep.unsqueeze(-1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn mean_distance_matches_hand_computation() {
        let points = Tensor::from_slice(&[0.0f32, 0.0, 0.0, 3.0, 4.0, 0.0]).view([1, 2, 3]);
        let anchors =
            Tensor::from_slice(&[3.0f32, 4.0, 0.0, 0.0, 0.0, 1.0, 9.0, 9.0, 9.0]).view([1, 3, 3]);
        let valid = Tensor::from_slice(&[1.0f32, 1.0, 0.0]).view([1, 3]);
        let rho = anchor_mean_distance(&points, &anchors, &valid).unwrap();
        let rho: Vec<f32> = Vec::try_from(rho.flatten(0, -1)).unwrap();
        approx::assert_relative_eq!(rho[0], 3.0, epsilon = 1e-5);
        approx::assert_relative_eq!(rho[1], (0.0 + 26f32.sqrt()) / 2.0, epsilon = 1e-5);
    }

    #[test]
    fn host_mean_distance_equals_the_tensor_form() {
        let (n, p, k) = (2, 300, 7);
        let points = Tensor::rand([n, p, 3], (Kind::Float, Device::Cpu)) * 4.0 - 2.0;
        let anchors = Tensor::rand([n, k, 3], (Kind::Float, Device::Cpu)) * 4.0 - 2.0;
        let valid = Tensor::from_slice(&[
            1.0f32, 1.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ])
        .view([n, k]);
        let host = mean_distance_on_host(&points, &anchors, &valid).unwrap();
        // A gradient request sends the same inputs through the tensor form.
        let tracked = points.copy().set_requires_grad(true);
        assert!(mean_distance_on_host(&tracked, &anchors, &valid).is_none());
        let (tensor, has_anchor) = mean_distance(&tracked, &anchors, &valid);
        let error = (&host - tensor.detach()).abs().max().double_value(&[]);
        assert!(error < 1e-5, "{error}");
        // Frame 1 has no valid anchor: rho = 0 there, as in the tensor form.
        assert_eq!(host.get(1).abs().sum(Kind::Float).double_value(&[]), 0.0);
        assert_eq!(
            Vec::<bool>::try_from(has_anchor).unwrap(),
            vec![true, false]
        );
    }

    #[test]
    fn host_geometry_equals_the_flattened_tensors_and_refuses_the_same_values() {
        let (n, h, w, k) = (2, 3, 4, 5);
        let points = Tensor::rand([n, 3, h, w], (Kind::Float, Device::Cpu));
        let valid = Tensor::rand([n, h, w], (Kind::Float, Device::Cpu)).gt(0.3);
        let anchors = Tensor::rand([n, k, 3], (Kind::Float, Device::Cpu));
        let anchor_valid = Tensor::rand([n, k], (Kind::Float, Device::Cpu)).gt(0.4);
        // NaN where a point or anchor is invalid: zeroed, not refused.
        let points = points.masked_fill(&valid.logical_not().unsqueeze(1), f64::NAN);
        let anchors = anchors.masked_fill(&anchor_valid.logical_not().unsqueeze(-1), f64::NAN);
        let geometry = AnchorGeometry {
            points: &points,
            point_valid: Some(&valid),
            anchors: &anchors,
            anchor_valid: Some(&anchor_valid),
        };
        let flat = geometry.flatten(n, h, w, Device::Cpu).unwrap();
        let host = geometry.host_flatten(n, h, w).unwrap().unwrap();
        let read = |t: &Tensor| Vec::<f32>::try_from(t.contiguous().view([-1])).unwrap();
        assert_eq!(host.points, read(&flat.points.permute([0, 2, 1])));
        assert_eq!(host.point_valid, read(&flat.point_valid));
        assert_eq!(host.anchors, read(&flat.anchors));
        assert_eq!(host.anchor_valid, read(&flat.anchor_valid));
        // Without validity every entry counts.
        let all = AnchorGeometry {
            points: &points.nan_to_num(0.0, None, None),
            point_valid: None,
            anchors: &anchors.nan_to_num(0.0, None, None),
            anchor_valid: None,
        };
        let host = all.host_flatten(n, h, w).unwrap().unwrap();
        assert!(
            host.point_valid
                .iter()
                .chain(&host.anchor_valid)
                .all(|v| *v == 1.0)
        );
        // A NaN at a valid point or anchor is an error naming it, as for the tensors.
        let everything = Tensor::ones([n, h, w], (Kind::Bool, Device::Cpu));
        let every_anchor = Tensor::ones([n, k], (Kind::Bool, Device::Cpu));
        let finite_points = points.nan_to_num(0.0, None, None);
        for (name, points) in [("points", &points), ("anchors", &finite_points)] {
            let bad = AnchorGeometry {
                points,
                point_valid: Some(&everything),
                anchors: &anchors,
                anchor_valid: Some(&every_anchor),
            };
            let (flat, host) = (bad.flatten(n, h, w, Device::Cpu), bad.host_flatten(n, h, w));
            for result in [flat.map(|_| ()), host.map(|_| ())] {
                match result {
                    Err(NetworkError::InputValue { name: found, .. }) => assert_eq!(found, name),
                    other => panic!("{name}: unexpected {other:?}"),
                }
            }
        }
        assert!(matches!(
            geometry.host_flatten(n, h + 1, w),
            Err(NetworkError::InputShape { name: "points", .. })
        ));
    }

    #[test]
    fn frame_without_anchors_is_rejected() {
        let points = Tensor::zeros([2, 4, 3], (Kind::Float, Device::Cpu));
        let anchors = Tensor::ones([2, 3, 3], (Kind::Float, Device::Cpu));
        let valid = Tensor::from_slice(&[1.0f32, 1.0, 1.0, 0.0, 0.0, 0.0]).view([2, 3]);
        match anchor_mean_distance(&points, &anchors, &valid) {
            Err(NetworkError::InputValue { name, reason }) => {
                assert_eq!(name, "anchor_valid");
                assert!(reason.contains("frame 1"), "{reason}");
            }
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn encoding_of_zero_is_alternating_zero_one() {
        let x = Tensor::zeros([2], (Kind::Float, Device::Cpu));
        let e = sinusoidal_encoding(&x, 6);
        assert_eq!(e.size(), vec![2, 6]);
        let v: Vec<f32> = Vec::try_from(e.get(0)).unwrap();
        assert_eq!(v, vec![0.0, 1.0, 0.0, 1.0, 0.0, 1.0]);
    }

    #[test]
    fn encoding_lowest_frequency_is_sin_cos_of_x() {
        let x = Tensor::from_slice(&[0.7f32]);
        let v: Vec<f32> = Vec::try_from(sinusoidal_encoding(&x, 4).get(0)).unwrap();
        approx::assert_relative_eq!(v[0], 0.7f32.sin(), epsilon = 1e-6);
        approx::assert_relative_eq!(v[1], 0.7f32.cos(), epsilon = 1e-6);
        approx::assert_relative_eq!(v[2], (0.7f32 / 100.0).sin(), epsilon = 1e-6);
    }
}
