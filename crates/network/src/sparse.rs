//! `Z_i` at chosen pixels only: the rows of [`FeatureNetwork::refine`] that a caller reads,
//! without the full `2h x 2w` map (the test-time path reads the centre pixels of one frame
//! and the windows of the other, a fraction of the map).
//!
//! With linear attention the full map is a sum over keys plus one row per query:
//!
//! ```text
//! z_p = x_p + phi(q_p) KV / (phi(q_p) . k_sum),
//! KV = sum_q phi(k_q) v_q^T,   k_sum = sum_q phi(k_q),   x = B f
//! ```
//!
//! where `B` is the bilinear 2x upsampling from the `h x w` map `f` to the `2h x 2w` tokens.
//! `B` is linear with rows summing to one and the projections have no bias, so
//! `B f W = B (f W)`: the key and value projections run at 1/4 resolution (a quarter of the
//! products), and `KV = (B^T phi(K))^T (f W_V)` contracts with the values at 1/4 resolution
//! too (`B^T` is the adjoint of the upsampling, libtorch's `upsample_bilinear2d_backward`).
//! Only the queries, the residual and the output are computed per chosen pixel. The result
//! equals the gathered rows of the full map up to `f32` rounding.

use tch::nn::Module;
use tch::{Kind, Tensor};

use crate::config::FEATURE_CHANNELS;
use crate::embedding::AnchorGeometry;
use crate::model::FeatureNetwork;
use crate::tensor_util::ensure_shape;
use crate::{NetworkError, Result};

/// Source pixel of a 2x bilinear upsampling (`align_corners = false`) along one axis:
/// `(low, high, weight of high)` for output index `dst` of an input of length `len`.
fn source_taps(dst: i64, len: i64) -> (i64, i64, f32) {
    // libtorch: src = (dst + 0.5) / 2 - 0.5, clamped at 0; exact in binary for scale 2.
    let src = ((dst as f32 + 0.5) * 0.5 - 0.5).max(0.0);
    let low = (src.floor() as i64).min(len - 1);
    let high = (low + 1).min(len - 1);
    (low, high, src - low as f32)
}

/// Rows `[P, C]` of the upsampled map `B f` at flat pixels `pixels` of the `2h x 2w` grid,
/// from `f` given as `[h * w, C]` rows: four taps per pixel.
fn upsampled_rows(rows: &Tensor, h: i64, w: i64, pixels: &[i64]) -> Tensor {
    let (wide, count) = (2 * w, pixels.len());
    let mut index = [
        Vec::with_capacity(count),
        Vec::with_capacity(count),
        Vec::with_capacity(count),
        Vec::with_capacity(count),
    ];
    let mut weight = [
        Vec::with_capacity(count),
        Vec::with_capacity(count),
        Vec::with_capacity(count),
        Vec::with_capacity(count),
    ];
    for &p in pixels {
        let (y0, y1, ly) = source_taps(p / wide, h);
        let (x0, x1, lx) = source_taps(p % wide, w);
        let taps = [
            (y0 * w + x0, (1.0 - ly) * (1.0 - lx)),
            (y0 * w + x1, (1.0 - ly) * lx),
            (y1 * w + x0, ly * (1.0 - lx)),
            (y1 * w + x1, ly * lx),
        ];
        for (t, (i, wt)) in taps.into_iter().enumerate() {
            index[t].push(i);
            weight[t].push(wt);
        }
    }
    let device = rows.device();
    let mut out: Option<Tensor> = None;
    for (index, weight) in index.iter().zip(&weight) {
        let index = Tensor::from_slice(index).to_device(device);
        let weight = Tensor::from_slice(weight).to_device(device).unsqueeze(1);
        let term = rows.index_select(0, &index) * weight;
        out = Some(match out {
            Some(acc) => acc + term,
            None => term,
        });
    }
    out.unwrap_or_else(|| Tensor::zeros([0, rows.size()[1]], (Kind::Float, device)))
}

impl FeatureNetwork {
    /// `Z_i` at the flat pixels `pixels[i]` (`y * 2w + x` on the `2h x 2w` grid) of each frame
    /// of `features [N, 128, h, w]`: `[P_i, 128]` per frame, equal (up to `f32` rounding) to
    /// the rows of [`Self::refine`] at those pixels. Pixels may repeat. `geometry` as in
    /// [`Self::refine`]. Where the configured mode evaluates the full map with the exact
    /// softmax, the full map is computed and gathered.
    pub fn refine_at(
        &self,
        features: &Tensor,
        geometry: Option<&AnchorGeometry<'_>>,
        pixels: &[Vec<i64>],
    ) -> Result<Vec<Tensor>> {
        let size = Self::feature_shape(features)?;
        let (n, c, h, w) = (size[0], size[1], size[2], size[3]);
        let (big_h, big_w) = (2 * h, 2 * w);
        let length = big_h * big_w;
        if pixels.len() as i64 != n {
            return Err(NetworkError::InputShape {
                name: "pixels",
                found: vec![pixels.len() as i64],
                expected: format!("one pixel list per frame of features {size:?}"),
            });
        }
        for (frame, list) in pixels.iter().enumerate() {
            if let Some(&p) = list.iter().find(|&&p| p < 0 || p >= length) {
                return Err(NetworkError::InputValue {
                    name: "pixels",
                    reason: format!(
                        "pixel {p} of frame {frame} lies outside the {big_w}x{big_h} map"
                    ),
                });
            }
        }
        let device = self.device();
        let attention = &self.attention;
        if self.config.attention.mode.uses_softmax(length as usize) {
            let full = self.refine(features, geometry)?.view([n, c, length]);
            return Ok(pixels
                .iter()
                .enumerate()
                .map(|(i, list)| {
                    let index = Tensor::from_slice(list).to_device(device);
                    full.get(i as i64).index_select(1, &index).transpose(0, 1)
                })
                .collect());
        }
        let flat = match geometry.filter(|_| attention.uses_distance_embedding()) {
            Some(g) => Some(g.flatten(n, big_h, big_w, device)?),
            None => None,
        };
        // [N, L, C]: r_p W_R for every pixel (keys) where the distance embedding is on.
        let distance_term = match (self.embedding_for(flat.as_ref())?, &attention.distance) {
            (Some(r), Some(w_r)) => Some(r.apply(w_r)),
            _ => None,
        };
        let f = features.to_device(device).to_kind(Kind::Float);
        // [N, h*w, C] rows of f and of its key and value projections at 1/4 resolution.
        let rows = f.view([n, c, h * w]).permute([0, 2, 1]).contiguous();
        let keys_low = rows.apply(&attention.key);
        let values_low = rows.apply(&attention.value);
        let keys = keys_low
            .permute([0, 2, 1])
            .view([n, c, h, w])
            .upsample_bilinear2d([big_h, big_w], false, None, None)
            .view([n, c, length])
            .permute([0, 2, 1]);
        let keys = match &distance_term {
            Some(rw) => keys + rw,
            None => keys,
        };
        // phi = elu + 1; the constant joins after the sums: every pixel counts once in
        // k_sum, and every 1/4-resolution cell receives bilinear weight 2 x 2 in all
        // (B^T 1 = 4).
        let elu_k = keys.elu();
        let k_sum = elu_k.sum_dim_intlist([1].as_slice(), true, Kind::Float) + length as f64;
        let phi_k_low = Tensor::upsample_bilinear2d_backward(
            &elu_k
                .permute([0, 2, 1])
                .contiguous()
                .view([n, c, big_h, big_w]),
            [big_h, big_w],
            [n, c, h, w],
            false,
            None,
            None,
        ) + 4.0;
        // KV [N, C, C] = sum over the 1/4-resolution cells of (B^T phi(K)) (f W_V)^T.
        let kv = phi_k_low.view([n, c, h * w]).matmul(&values_low);
        let mut out = Vec::with_capacity(pixels.len());
        for (frame, list) in pixels.iter().enumerate() {
            let i = frame as i64;
            let x = upsampled_rows(&rows.get(i), h, w, list);
            let q = attention.query.forward(&x);
            let q = match &distance_term {
                Some(rw) => {
                    let index = Tensor::from_slice(list).to_device(device);
                    q + rw.get(i).index_select(0, &index)
                }
                None => q,
            };
            let phi_q = q.elu() + 1.0;
            let normaliser = phi_q.matmul(&k_sum.get(i).transpose(0, 1));
            let attended = phi_q.matmul(&kv.get(i)) / normaliser.clamp_min(1e-12);
            out.push(if attention.config.residual {
                x + attended
            } else {
                attended
            });
        }
        Ok(out)
    }

    /// Descriptors of `Z_i` rows (`[P, 128]`, e.g. from [`Self::refine_at`]) for the
    /// pixel-level matching: the fine head and L2 normalisation, or the rows themselves.
    pub fn fine_row_descriptors(&self, rows: &Tensor) -> Result<Tensor> {
        ensure_shape(rows, "rows", &[None, Some(FEATURE_CHANNELS)])?;
        let rows = rows.to_device(self.device()).to_kind(Kind::Float);
        let Some(head) = self.fine_head.as_ref() else {
            return Ok(rows);
        };
        let projected = head.forward(&rows);
        let norm = projected
            .square()
            .sum_dim_intlist([1].as_slice(), true, Kind::Float)
            .clamp_min(1e-12)
            .sqrt();
        Ok(projected / norm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{AttentionMode, NetworkConfig};
    use tch::Device;

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    fn gathered(full: &Tensor, frame: i64, pixels: &[i64]) -> Tensor {
        let size = full.size();
        full.get(frame)
            .view([size[1], -1])
            .index_select(1, &Tensor::from_slice(pixels))
            .transpose(0, 1)
    }

    #[test]
    fn upsampled_rows_match_libtorch_bilinear_upsampling() {
        tch::manual_seed(11);
        let (h, w, c) = (5, 7, 3);
        let map = Tensor::randn([1, c, h, w], (Kind::Float, Device::Cpu));
        let up = map.upsample_bilinear2d([2 * h, 2 * w], false, None, None);
        let rows = map.view([c, h * w]).transpose(0, 1).contiguous();
        let every: Vec<i64> = (0..4 * h * w).collect();
        let sparse = upsampled_rows(&rows, h, w, &every);
        assert!(max_abs_diff(&sparse, &gathered(&up, 0, &every)) < 1e-6);
    }

    fn geometry_tensors(n: i64, h: i64, w: i64, k: i64) -> (Tensor, Tensor, Tensor) {
        let points = Tensor::rand([n, 3, 2 * h, 2 * w], (Kind::Float, Device::Cpu)) + 0.5;
        let valid = Tensor::rand([n, 2 * h, 2 * w], (Kind::Float, Device::Cpu)).gt(0.2);
        let anchors = Tensor::rand([n, k, 3], (Kind::Float, Device::Cpu)) + 0.5;
        (points, valid, anchors)
    }

    #[test]
    fn chosen_pixels_equal_the_rows_of_the_full_map() {
        let mut config = NetworkConfig::default();
        config.attention.mode = AttentionMode::Linear;
        for distance_embedding in [true, false] {
            config.attention.distance_embedding = distance_embedding;
            let net = FeatureNetwork::with_seed(&config, Device::Cpu, 5).unwrap();
            let (n, h, w) = (2, 6, 9);
            let features = Tensor::randn([n, FEATURE_CHANNELS, h, w], (Kind::Float, Device::Cpu));
            let (points, valid, anchors) = geometry_tensors(n, h, w, 4);
            let geometry = AnchorGeometry {
                points: &points,
                point_valid: Some(&valid),
                anchors: &anchors,
                anchor_valid: None,
            };
            let geometry = distance_embedding.then_some(&geometry);
            let full = tch::no_grad(|| net.refine(&features, geometry)).unwrap();
            // Corners, edges, a repeat, and frame 1 with every pixel.
            let corners = vec![0, 2 * w - 1, (2 * h - 1) * 2 * w, 4 * h * w - 1, 37, 37];
            let every: Vec<i64> = (0..4 * h * w).collect();
            let pixels = vec![corners, every];
            let sparse = tch::no_grad(|| net.refine_at(&features, geometry, &pixels)).unwrap();
            for (frame, list) in pixels.iter().enumerate() {
                let expected = gathered(&full, frame as i64, list);
                let error = max_abs_diff(&sparse[frame], &expected);
                let scale = expected.abs().max().double_value(&[]);
                assert!(
                    error < 1e-4 * scale.max(1.0),
                    "frame {frame}: {error} at {scale}"
                );
                let d_sparse = net.fine_row_descriptors(&sparse[frame]).unwrap();
                let d_full = gathered(&net.fine_descriptors(&full).unwrap(), frame as i64, list);
                assert!(max_abs_diff(&d_sparse, &d_full) < 1e-4);
            }
        }
    }

    #[test]
    fn softmax_mode_falls_back_to_the_full_map() {
        let mut config = NetworkConfig::default();
        config.attention.mode = AttentionMode::Softmax;
        config.attention.distance_embedding = false;
        let net = FeatureNetwork::with_seed(&config, Device::Cpu, 6).unwrap();
        let features = Tensor::randn([1, FEATURE_CHANNELS, 3, 3], (Kind::Float, Device::Cpu));
        let full = tch::no_grad(|| net.refine(&features, None)).unwrap();
        let pixels = vec![vec![0, 5, 35]];
        let sparse = tch::no_grad(|| net.refine_at(&features, None, &pixels)).unwrap();
        assert!(max_abs_diff(&sparse[0], &gathered(&full, 0, &pixels[0])) < 1e-5);
    }

    #[test]
    fn pixels_outside_the_map_or_missing_frames_are_errors() {
        let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 7).unwrap();
        let features = Tensor::randn([2, FEATURE_CHANNELS, 3, 3], (Kind::Float, Device::Cpu));
        let (points, valid, anchors) = geometry_tensors(2, 3, 3, 2);
        let geometry = AnchorGeometry {
            points: &points,
            point_valid: Some(&valid),
            anchors: &anchors,
            anchor_valid: None,
        };
        match net.refine_at(&features, Some(&geometry), &[vec![0], vec![36]]) {
            Err(NetworkError::InputValue { name, reason }) => {
                assert_eq!(name, "pixels");
                assert!(reason.contains("frame 1"), "{reason}");
            }
            other => panic!("unexpected {other:?}"),
        }
        assert!(matches!(
            net.refine_at(&features, Some(&geometry), &[vec![0]]),
            Err(NetworkError::InputShape { name: "pixels", .. })
        ));
    }
}
