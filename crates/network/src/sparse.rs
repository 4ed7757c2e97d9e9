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
//! too (`B^T` is the adjoint of the upsampling, taken on the pixel-major keys by strided
//! slices: `upsample_adjoint_axis`).
//! Only the queries, the residual and the output are computed per chosen pixel. The result
//! equals the gathered rows of the full map up to `f32` rounding.
//!
//! With the exact softmax the queries are computed at the chosen pixels only and attend
//! to every pixel in chunks ([`crate::attention::chunked_softmax_attention`]);
//! [`FeatureNetwork::refine_map_at`] scatters such rows into a full map for training.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::attention::{SOFTMAX_QUERY_CHUNK, chunked_softmax_attention};
use crate::config::FEATURE_CHANNELS;
use crate::embedding::AnchorGeometry;
use crate::host_fine::{
    FineWeights, FrameEmbedding, FrameFine, fine_descriptors, upsampled_rows as host_upsampled_rows,
};
use crate::key_sums::{FrameKeys, bilinear_taps, key_sums, source_taps};
use crate::model::FeatureNetwork;
use crate::tensor_util::{ensure_shape, tracks_gradient};
use crate::{NetworkError, Result};

/// Rows `[P, C]` of the upsampled map `B f` at flat pixels `pixels` of the `2h x 2w` grid,
/// from `f` given as `[h * w, C]` rows: four taps per pixel.
fn upsampled_rows(rows: &Tensor, h: i64, w: i64, pixels: &[i64]) -> Tensor {
    let (wide, count) = (2 * w, pixels.len());
    let [rows_low, columns_low] = [h, w].map(|v| v as usize);
    let device = rows.device();
    // Without a gradient to track, the taps are summed on the host: one pass over the
    // output instead of four gathers, four products and three sums over `[P, C]` tensors.
    if device == tch::Device::Cpu && !rows.requires_grad() {
        let channels = usize::try_from(rows.size()[1]).unwrap_or(0);
        if let Ok(source) = Vec::<f32>::try_from(rows.to_kind(Kind::Float).contiguous().view([-1]))
        {
            let mut out = vec![0.0f32; count * channels];
            host_upsampled_rows(&source, rows_low, columns_low, channels, pixels, &mut out);
            return Tensor::from_slice(&out).view([count as i64, channels as i64]);
        }
    }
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
        let row = source_taps((p / wide) as usize, rows_low);
        let column = source_taps((p % wide) as usize, columns_low);
        for (t, (i, wt)) in bilinear_taps(row, column, columns_low)
            .into_iter()
            .enumerate()
        {
            index[t].push(i as i64);
            weight[t].push(wt);
        }
    }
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

/// `(k_sum [N, 1, C], B^T phi(K) [N, h * w, C])` of [`FeatureNetwork::refine_at`] on the
/// host ([`key_sums`]) from the keys at 1/4 resolution `[N, h * w, C]` and the distance term
/// `[N, 4 h w, C]`; `None` where a tensor cannot be read as `f32` (the caller then takes
/// the tensor path).
fn host_key_sums(
    keys_low: &Tensor,
    distance: Option<&Tensor>,
    [n, h, w, c]: [i64; 4],
) -> Option<(Tensor, Tensor)> {
    let read = |t: &Tensor| Vec::<f32>::try_from(t.to_kind(Kind::Float).contiguous().view([-1]));
    let keys = read(keys_low).ok()?;
    let distance = match distance {
        Some(d) => Some(read(d).ok()?),
        None => None,
    };
    let [frames, rows, columns, channels] = [n, h, w, c].map(|v| usize::try_from(v).unwrap_or(0));
    let cells = rows * columns;
    let mut phi = vec![0.0f32; frames * cells * channels];
    let mut k_sum = vec![0.0f32; frames * channels];
    let per_frame = cells * channels;
    if per_frame == 0 || keys.len() != frames * per_frame {
        return None;
    }
    let mut jobs: Vec<FrameKeys<'_>> = keys
        .chunks(per_frame)
        .zip(phi.chunks_mut(per_frame))
        .zip(k_sum.chunks_mut(channels))
        .enumerate()
        .map(|(i, ((keys_low, phi_low), k_sum))| FrameKeys {
            keys_low,
            distance: distance
                .as_deref()
                .and_then(|d| d.get(4 * i * per_frame..4 * (i + 1) * per_frame)),
            phi_low,
            k_sum,
        })
        .collect();
    if distance.is_some() && jobs.iter().any(|j| j.distance.is_none()) {
        return None;
    }
    if !key_sums(&mut jobs, rows, columns, channels) {
        return None;
    }
    drop(jobs);
    Some((
        Tensor::from_slice(&k_sum).view([n, 1, c]),
        Tensor::from_slice(&phi).view([n, h * w, c]),
    ))
}

/// The adjoint `B^T` of the 2x bilinear upsampling (`align_corners = false`) along axis
/// `dim` of `g`, whose length there is `2n`: with the even and odd entries `E_x = g_2x`,
/// `O_x = g_2x+1`,
///
/// ```text
/// (B^T g)_x = 3/4 (E_x + O_x) + 1/4 O_x-1 + 1/4 E_x+1,   O_-1 = E_0,  E_n = O_n-1,
/// ```
///
/// the upsampling's taps (`3/4` near, `1/4` far) read backwards, the clamped border taps
/// folded into the end cells. Strided slices of `g` in place of libtorch's
/// `upsample_bilinear2d_backward`, which needs channel-major maps: on the pixel-major
/// keys it saves a transposed copy of the full map and the slow backward kernel.
fn upsample_adjoint_axis(g: &Tensor, dim: i64) -> Tensor {
    let n = g.size()[dim as usize] / 2;
    let pairs = g.unflatten(dim, [n, 2]);
    let (even, odd) = (pairs.select(dim + 1, 0), pairs.select(dim + 1, 1));
    let low = (&even + &odd) * 0.75;
    let mut right = low.narrow(dim, 1, n - 1);
    right += odd.narrow(dim, 0, n - 1) * 0.25;
    let mut first = low.narrow(dim, 0, 1);
    first += even.narrow(dim, 0, 1) * 0.25;
    let mut left = low.narrow(dim, 0, n - 1);
    left += even.narrow(dim, 1, n - 1) * 0.25;
    let mut last = low.narrow(dim, n - 1, 1);
    last += odd.narrow(dim, n - 1, 1) * 0.25;
    low
}

/// The key side of the linear attention of [`FeatureNetwork::refine_at`], shared by every
/// query of a frame.
struct LinearKeys {
    /// `[N, C, h, w]` of the features.
    shape: [i64; 4],
    /// `[N, h * w, C]`: the features as rows at 1/4 resolution.
    rows: Tensor,
    /// `[N, L, C]`: `r_p W_R` at every pixel, where the distance embedding is on.
    distance_term: Option<Tensor>,
    /// `[N, 1, C]`: `sum_p phi(k_p)`.
    k_sum: Tensor,
    /// `[N, C, C]`: `sum_p phi(k_p) v_p^T`.
    kv: Tensor,
}

impl LinearKeys {
    /// `phi(q) = elu(q + r_p W_R) + 1` for the queries `q` of frame `frame` at its pixels
    /// `pixels` (the distance term where the embedding is on).
    fn query_feature_map(&self, q: Tensor, frame: i64, pixels: &[i64]) -> Tensor {
        let q = match &self.distance_term {
            Some(rw) => {
                let index = Tensor::from_slice(pixels).to_device(rw.device());
                q + rw.get(frame).index_select(0, &index)
            }
            None => q,
        };
        q.elu() + 1.0
    }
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
        let [_, _, _, _, length] = Self::check_pixels(features, pixels)?;
        let attention = &self.attention;
        if self.config.attention.mode.uses_softmax(length as usize) {
            return self.softmax_rows_at(features, geometry, pixels);
        }
        let keys = self.linear_keys(features, geometry)?;
        let [_, _, h, w] = keys.shape;
        let mut out = Vec::with_capacity(pixels.len());
        for (frame, list) in pixels.iter().enumerate() {
            let i = frame as i64;
            let x = upsampled_rows(&keys.rows.get(i), h, w, list);
            let q = attention.query.forward(&x);
            let phi_q = keys.query_feature_map(q, i, list);
            let normaliser = phi_q.matmul(&keys.k_sum.get(i).transpose(0, 1));
            let attended = phi_q.matmul(&keys.kv.get(i)) / normaliser.clamp_min(1e-12);
            out.push(if attention.config.residual {
                x + attended
            } else {
                attended
            });
        }
        Ok(out)
    }

    /// The fine descriptors at the flat pixels `pixels[i]` of each frame: the
    /// [`Self::fine_row_descriptors`] of the [`Self::refine_at`] rows, `[P_i, D]` per frame.
    ///
    /// With linear attention and a fine head `W_H` the head joins the attention's products:
    /// it is linear and bias-free, so for `z_p = x_p + phi(q_p) KV / (phi(q_p) . k_sum)`
    ///
    /// ```text
    /// z_p W_H^T = x_p W_H^T + phi(q_p) (KV W_H^T) / (phi(q_p) . k_sum),
    /// [q_p | x_p W_H^T] = B (f [W_Q; W_H]^T) at p  (+ r_p W_R on the query part),
    /// ```
    ///
    /// one `[P, C] x [C, D + 1]` product per frame gives numerator and normaliser, and the
    /// query and head projections run at 1/4 resolution where a frame reads more pixels
    /// than the map has cells (the windows of the target frame), at the pixels otherwise.
    /// Equal to the unfused rows up to `f32` rounding.
    pub fn fine_descriptors_at(
        &self,
        features: &Tensor,
        geometry: Option<&AnchorGeometry<'_>>,
        pixels: &[Vec<i64>],
    ) -> Result<Vec<Tensor>> {
        let [_, _, _, _, length] = Self::check_pixels(features, pixels)?;
        let attention = &self.attention;
        let head = self.fine_head.as_ref().filter(|head| {
            head.bs.is_none()
                && attention.query.bs.is_none()
                && !self.config.attention.mode.uses_softmax(length as usize)
        });
        let Some(head) = head else {
            return self
                .refine_at(features, geometry, pixels)?
                .iter()
                .map(|rows| self.fine_row_descriptors(rows))
                .collect();
        };
        if let Some(out) = self.host_fine_descriptors(features, geometry, pixels, head)? {
            return Ok(out);
        }
        let keys = self.linear_keys(features, geometry)?;
        let [_, c, h, w] = keys.shape;
        let d = head.ws.size()[0];
        // [C + D, C]: the query and head projections stacked, one product for both.
        let query_head = Tensor::cat(&[&attention.query.ws, &head.ws], 0).transpose(0, 1);
        let head_t = head.ws.transpose(0, 1);
        let mut out = Vec::with_capacity(pixels.len());
        for (frame, list) in pixels.iter().enumerate() {
            let i = frame as i64;
            let rows = keys.rows.get(i);
            // B and the projections commute: project the fewer rows.
            let projected = if list.len() as i64 > h * w {
                upsampled_rows(&rows.matmul(&query_head), h, w, list)
            } else {
                upsampled_rows(&rows, h, w, list).matmul(&query_head)
            };
            let q = projected.narrow(1, 0, c);
            let phi_q = keys.query_feature_map(q, i, list);
            // [C, D + 1]: KV W_H^T beside k_sum^T.
            let products = Tensor::cat(
                &[
                    keys.kv.get(i).matmul(&head_t),
                    keys.k_sum.get(i).transpose(0, 1),
                ],
                1,
            );
            let attended = phi_q.matmul(&products);
            let normaliser = attended.narrow(1, d, 1).clamp_min(1e-12);
            let attended = attended.narrow(1, 0, d) / normaliser;
            let z = if attention.config.residual {
                projected.narrow(1, c, d) + attended
            } else {
                attended
            };
            let norm = z
                .square()
                .sum_dim_intlist([1].as_slice(), true, Kind::Float)
                .clamp_min(1e-12)
                .sqrt();
            out.push(z / norm);
        }
        Ok(out)
    }

    /// [`Self::fine_descriptors_at`] on the host ([`crate::host_fine`]) where nothing asks
    /// for a gradient and everything lives on the CPU; `None` otherwise (and where the
    /// tensor path is to report an error).
    fn host_fine_descriptors(
        &self,
        features: &Tensor,
        geometry: Option<&AnchorGeometry<'_>>,
        pixels: &[Vec<i64>],
        head: &nn::Linear,
    ) -> Result<Option<Vec<Tensor>>> {
        let attention = &self.attention;
        let device = self.device();
        if device != tch::Device::Cpu
            || features.device() != tch::Device::Cpu
            || tracks_gradient(features)
            || tracks_gradient(&attention.query.ws)
        {
            return Ok(None);
        }
        let size = Self::feature_shape(features)?;
        let (n, c, h, w) = (size[0], size[1], size[2], size[3]);
        let embedding = match (
            attention.uses_distance_embedding(),
            geometry,
            &attention.distance,
        ) {
            (false, _, _) => None,
            (true, Some(g), Some(_)) => match g.host_flatten(n, 2 * h, 2 * w)? {
                Some(inputs) => Some(inputs),
                None => return Ok(None),
            },
            _ => return Ok(None),
        };
        let read =
            |t: &Tensor| Vec::<f32>::try_from(t.to_kind(Kind::Float).contiguous().view([-1]));
        let transposed = |parts: &[&Tensor]| read(&Tensor::cat(parts, 0).transpose(0, 1));
        // Channel-major as stored; each frame's job transposes its own.
        let (Ok(features), Ok(key_value), Ok(query_head), Ok(head_t)) = (
            read(features),
            transposed(&[&attention.key.ws, &attention.value.ws]),
            transposed(&[&attention.query.ws, &head.ws]),
            transposed(&[&head.ws]),
        ) else {
            return Ok(None);
        };
        let distance = match (&embedding, &attention.distance) {
            (Some(_), Some(w_r)) => match transposed(&[&w_r.ws]) {
                Ok(w) => Some(w),
                Err(_) => return Ok(None),
            },
            _ => None,
        };
        let [frames, c, h, w] = [n, c, h, w].map(|v| usize::try_from(v).unwrap_or(0));
        let d = usize::try_from(head.ws.size()[0]).unwrap_or(0);
        let weights = FineWeights {
            key_value,
            query_head,
            head: head_t,
            distance,
            channels: c,
            descriptor: d,
            embedding: usize::try_from(self.config.attention.embedding_dim).unwrap_or(0),
            residual: attention.config.residual,
        };
        let length = 4 * h * w;
        let sigma = self
            .scalars()
            .sigma_d()
            .to_kind(Kind::Float)
            .double_value(&[]) as f32;
        let frame_geometry = |i: usize| -> Option<FrameEmbedding<'_>> {
            let g = embedding.as_ref()?;
            let anchors = g.anchor_valid.len() / frames.max(1);
            Some(FrameEmbedding {
                points: g.points.get(i * 3 * length..(i + 1) * 3 * length)?,
                point_valid: g.point_valid.get(i * length..(i + 1) * length)?,
                anchors: g.anchors.get(i * 3 * anchors..(i + 1) * 3 * anchors)?,
                anchor_valid: g.anchor_valid.get(i * anchors..(i + 1) * anchors)?,
                sigma,
            })
        };
        let cells = h * w;
        let mut jobs = Vec::with_capacity(frames);
        for (i, pixels) in pixels.iter().enumerate().take(frames) {
            let embedding = frame_geometry(i);
            if embedding.is_none() != weights.distance.is_none() {
                return Ok(None);
            }
            jobs.push(FrameFine {
                features: features
                    .get(i * cells * c..(i + 1) * cells * c)
                    .unwrap_or(&[]),
                embedding,
                pixels,
            });
        }
        let Some(out) = fine_descriptors(&jobs, &weights, h, w) else {
            return Ok(None);
        };
        Ok(Some(
            out.iter()
                .map(|v| Tensor::from_slice(v).view([-1, d as i64]))
                .collect(),
        ))
    }

    /// Checks `features` and `pixels` of [`Self::refine_at`]; returns `[N, C, h, w, L]`
    /// with `L = 4 h w` pixels of the upsampled map.
    fn check_pixels(features: &Tensor, pixels: &[Vec<i64>]) -> Result<[i64; 5]> {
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
        Ok([n, c, h, w, length])
    }

    /// The key side of the linear attention over every pixel of each frame
    /// ([`LinearKeys`]).
    fn linear_keys(
        &self,
        features: &Tensor,
        geometry: Option<&AnchorGeometry<'_>>,
    ) -> Result<LinearKeys> {
        let size = Self::feature_shape(features)?;
        let (n, c, h, w) = (size[0], size[1], size[2], size[3]);
        let (big_h, big_w) = (2 * h, 2 * w);
        let length = big_h * big_w;
        let device = self.device();
        let attention = &self.attention;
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
        // k_sum [N, 1, C] and B^T phi(K) [N, h * w, C]: on the host in one sweep where no
        // gradient is tracked (`key_sums`), otherwise as tensors.
        let untracked = device == tch::Device::Cpu
            && !keys_low.requires_grad()
            && distance_term.as_ref().is_none_or(|t| !t.requires_grad());
        let host = untracked
            .then(|| host_key_sums(&keys_low, distance_term.as_ref(), [n, h, w, c]))
            .flatten();
        let (k_sum, phi_k_low) = match host {
            Some(sums) => sums,
            None => {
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
                // phi = elu + 1; the constant joins after the sums: every pixel counts
                // once in k_sum, and every 1/4-resolution cell receives bilinear weight
                // 2 x 2 in all (B^T 1 = 4).
                let elu_k = keys.elu();
                let k_sum =
                    elu_k.sum_dim_intlist([1].as_slice(), true, Kind::Float) + length as f64;
                // [N, h, w, C]: B^T phi(K) on the pixel-major keys, no transposed copy.
                let grid = elu_k.view([n, big_h, big_w, c]);
                let phi_k_low = upsample_adjoint_axis(&upsample_adjoint_axis(&grid, 2), 1) + 4.0;
                (k_sum, phi_k_low)
            }
        };
        // KV [N, C, C] = sum over the 1/4-resolution cells of (B^T phi(K)) (f W_V)^T.
        let kv = phi_k_low
            .view([n, h * w, c])
            .transpose(1, 2)
            .matmul(&values_low);
        Ok(LinearKeys {
            shape: [n, c, h, w],
            rows,
            distance_term,
            k_sum,
            kv,
        })
    }

    /// [`Self::refine_at`] with the exact softmax: queries at the chosen pixels only, keys
    /// and values at every pixel of the frame, over chunks of
    /// [`SOFTMAX_QUERY_CHUNK`] queries ([`chunked_softmax_attention`]). Memory: one chunk's
    /// `chunk x L` scores in the forward pass, and `P x L` kept for the backward, for `P`
    /// chosen pixels of `L`.
    fn softmax_rows_at(
        &self,
        features: &Tensor,
        geometry: Option<&AnchorGeometry<'_>>,
        pixels: &[Vec<i64>],
    ) -> Result<Vec<Tensor>> {
        let attention = &self.attention;
        let device = self.device();
        let up = self.upsample_features(features)?;
        let size = up.size();
        let (n, c, big_h, big_w) = (size[0], size[1], size[2], size[3]);
        let length = big_h * big_w;
        let tokens = up.view([n, c, length]).permute([0, 2, 1]);
        let flat = match geometry.filter(|_| attention.uses_distance_embedding()) {
            Some(g) => Some(g.flatten(n, big_h, big_w, device)?),
            None => None,
        };
        let distance_term = match (self.embedding_for(flat.as_ref())?, &attention.distance) {
            (Some(r), Some(w_r)) => Some(r.apply(w_r)),
            _ => None,
        };
        let keys = tokens.apply(&attention.key);
        let keys = match &distance_term {
            Some(rw) => keys + rw,
            None => keys,
        };
        let values = tokens.apply(&attention.value);
        let mut out = Vec::with_capacity(pixels.len());
        for (frame, list) in pixels.iter().enumerate() {
            let i = frame as i64;
            let index = Tensor::from_slice(list).to_device(device);
            let x = tokens.get(i).index_select(0, &index);
            let q = attention.query.forward(&x);
            let q = match &distance_term {
                Some(rw) => q + rw.get(i).index_select(0, &index),
                None => q,
            };
            let attended = chunked_softmax_attention(
                &q.unsqueeze(0),
                &keys.narrow(0, i, 1),
                &values.narrow(0, i, 1),
                None,
                SOFTMAX_QUERY_CHUNK,
            )
            .squeeze_dim(0);
            out.push(if attention.config.residual {
                x + attended
            } else {
                attended
            });
        }
        Ok(out)
    }

    /// `Z_i` as a full `[N, 128, 2h, 2w]` map in which only the pixels `pixels[i]` of each
    /// frame are attended ([`Self::refine_at`]); every other pixel holds the upsampled
    /// feature `x_p` unattended and must not be read. This is how training computes the
    /// exact softmax only for the query pixels its windows read while keeping the map
    /// layout the matching indexes. Repeated pixels are attended once.
    pub fn refine_map_at(
        &self,
        features: &Tensor,
        geometry: Option<&AnchorGeometry<'_>>,
        pixels: &[Vec<i64>],
    ) -> Result<Tensor> {
        let distinct: Vec<Vec<i64>> = pixels
            .iter()
            .map(|list| {
                let mut list = list.clone();
                list.sort_unstable();
                list.dedup();
                list
            })
            .collect();
        let rows = self.refine_at(features, geometry, &distinct)?;
        let up = self.upsample_features(features)?;
        let size = up.size();
        let (n, c, big_h, big_w) = (size[0], size[1], size[2], size[3]);
        let flat = up.view([n, c, big_h * big_w]);
        let device = self.device();
        let frames: Vec<Tensor> = distinct
            .iter()
            .zip(&rows)
            .enumerate()
            .map(|(i, (list, rows))| {
                let index = Tensor::from_slice(list).to_device(device);
                flat.get(i as i64)
                    .index_copy(1, &index, &rows.transpose(0, 1))
            })
            .collect();
        Ok(Tensor::stack(&frames, 0).view([n, c, big_h, big_w]))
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
        // Without a gradient the taps are summed on the host, with one through tensors.
        let host = upsampled_rows(&rows, h, w, &every);
        let tracked = upsampled_rows(&rows.copy().set_requires_grad(true), h, w, &every);
        assert!(max_abs_diff(&host, &gathered(&up, 0, &every)) < 1e-6);
        assert!(max_abs_diff(&tracked.detach(), &host) == 0.0);
    }

    fn geometry_tensors(n: i64, h: i64, w: i64, k: i64) -> (Tensor, Tensor, Tensor) {
        let points = Tensor::rand([n, 3, 2 * h, 2 * w], (Kind::Float, Device::Cpu)) + 0.5;
        let valid = Tensor::rand([n, 2 * h, 2 * w], (Kind::Float, Device::Cpu)).gt(0.2);
        let anchors = Tensor::rand([n, k, 3], (Kind::Float, Device::Cpu)) + 0.5;
        (points, valid, anchors)
    }

    #[test]
    fn upsample_adjoint_equals_libtorch_in_values_and_gradients() {
        for (h, w) in [(1, 1), (1, 2), (2, 5), (6, 9)] {
            let (n, c) = (2, 3);
            let g = Tensor::randn([n, 2 * h, 2 * w, c], (Kind::Float, Device::Cpu))
                .set_requires_grad(true);
            let ours = upsample_adjoint_axis(&upsample_adjoint_axis(&g, 2), 1);
            let reference = Tensor::upsample_bilinear2d_backward(
                &g.permute([0, 3, 1, 2]).contiguous(),
                [2 * h, 2 * w],
                [n, c, h, w],
                false,
                None,
                None,
            )
            .permute([0, 2, 3, 1]);
            assert_eq!(ours.size(), vec![n, h, w, c]);
            assert!(max_abs_diff(&ours, &reference) < 1e-5, "{h} x {w}");
            let weights = Tensor::randn([n, h, w, c], (Kind::Float, Device::Cpu));
            let grad_ours =
                Tensor::run_backward(&[(&ours * &weights).sum(Kind::Float)], &[&g], false, false);
            let grad_ref = Tensor::run_backward(
                &[(&reference * &weights).sum(Kind::Float)],
                &[&g],
                false,
                false,
            );
            assert!(
                max_abs_diff(&grad_ours[0], &grad_ref[0]) < 1e-5,
                "{h} x {w}"
            );
        }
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
            // Without a gradient the key sums run on the host; with one, as tensors.
            let sparse = tch::no_grad(|| net.refine_at(&features, geometry, &pixels)).unwrap();
            let tracked = net.refine_at(&features, geometry, &pixels).unwrap();
            assert!(tracked[0].requires_grad() && !sparse[0].requires_grad());
            for (frame, list) in pixels.iter().enumerate() {
                let error = max_abs_diff(&sparse[frame], &tracked[frame].detach());
                let scale = tracked[frame].abs().max().double_value(&[]);
                assert!(
                    error < 1e-5 * scale.max(1.0),
                    "frame {frame}: {error} at {scale}"
                );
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
    fn fused_descriptors_equal_the_head_of_the_refined_rows() {
        let mut config = NetworkConfig::default();
        config.attention.mode = AttentionMode::Linear;
        for (distance_embedding, residual, head) in [
            (true, true, true),
            (false, true, true),
            (true, false, true),
            (true, true, false),
        ] {
            config.attention.distance_embedding = distance_embedding;
            config.attention.residual = residual;
            config.projection.enabled = head;
            config.projection.dim = 96;
            let net = FeatureNetwork::with_seed(&config, Device::Cpu, 8).unwrap();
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
            // Frame 0 reads fewer pixels than the map has cells (projections at the pixels),
            // frame 1 more (projections at 1/4 resolution, then upsampled).
            let few = vec![0, 2 * w - 1, (2 * h - 1) * 2 * w, 4 * h * w - 1, 37, 37];
            let many: Vec<i64> = (0..4 * h * w).chain([5, 5]).collect();
            let pixels = vec![few, many];
            // Without a gradient on the CPU the fused descriptors come from the host; with
            // one, from tensors.
            if let Some(head) = net.fine_head.as_ref() {
                let host =
                    tch::no_grad(|| net.host_fine_descriptors(&features, geometry, &pixels, head));
                assert!(host.unwrap().is_some());
                let tracked = net.host_fine_descriptors(&features, geometry, &pixels, head);
                assert!(tracked.unwrap().is_none());
            }
            for tracked in [false, true] {
                let run = |f: &dyn Fn() -> Vec<Tensor>| {
                    if tracked { f() } else { tch::no_grad(f) }
                };
                let fused = run(&|| {
                    net.fine_descriptors_at(&features, geometry, &pixels)
                        .unwrap()
                });
                let rows = run(&|| net.refine_at(&features, geometry, &pixels).unwrap());
                for (frame, (fused, rows)) in fused.iter().zip(&rows).enumerate() {
                    let expected = net.fine_row_descriptors(rows).unwrap();
                    assert_eq!(fused.size(), expected.size());
                    let error = max_abs_diff(&fused.detach(), &expected.detach());
                    let scale = expected.abs().max().double_value(&[]);
                    assert!(
                        error < 1e-5 * scale.max(1.0),
                        "DE {distance_embedding}, residual {residual}, head {head}, \
                         frame {frame}: {error} at {scale}"
                    );
                }
            }
        }
    }

    #[test]
    fn softmax_rows_at_chosen_pixels_equal_the_full_map_in_values_and_gradients() {
        let mut config = NetworkConfig::default();
        config.attention.mode = AttentionMode::Softmax;
        for distance_embedding in [true, false] {
            config.attention.distance_embedding = distance_embedding;
            let net = FeatureNetwork::with_seed(&config, Device::Cpu, 6).unwrap();
            // 24 x 24 = 576 tokens: three chunks of 256 queries for frame 1's every pixel.
            let (n, h, w) = (2, 12, 12);
            let features = Tensor::randn([n, FEATURE_CHANNELS, h, w], (Kind::Float, Device::Cpu))
                .set_requires_grad(true);
            let (points, valid, anchors) = geometry_tensors(n, h, w, 3);
            let geometry = AnchorGeometry {
                points: &points,
                point_valid: Some(&valid),
                anchors: &anchors,
                anchor_valid: None,
            };
            let geometry = distance_embedding.then_some(&geometry);
            let corners = vec![
                0,
                2 * w - 1,
                (2 * h - 1) * 2 * w,
                4 * h * w - 1,
                37,
                37,
                301,
            ];
            let every: Vec<i64> = (0..4 * h * w).collect();
            let pixels = vec![corners, every];

            let full = net.refine(&features, geometry).unwrap();
            let sparse = net.refine_at(&features, geometry, &pixels).unwrap();
            let map = net.refine_map_at(&features, geometry, &pixels).unwrap();
            assert_eq!(map.size(), full.size());
            // A fixed random read-out of the chosen pixels: its gradient with respect to
            // the features must be the same through the full map and the chosen rows.
            let mut full_objective = Tensor::zeros([], (Kind::Float, Device::Cpu));
            let mut map_objective = Tensor::zeros([], (Kind::Float, Device::Cpu));
            for (frame, list) in pixels.iter().enumerate() {
                let expected = gathered(&full, frame as i64, list);
                let error = max_abs_diff(&sparse[frame], &expected);
                assert!(
                    error < 1e-4,
                    "DE {distance_embedding}, frame {frame}: {error}"
                );
                let from_map = gathered(&map, frame as i64, list);
                assert!(max_abs_diff(&from_map, &expected) < 1e-4);
                let weight = Tensor::randn(expected.size(), (Kind::Float, Device::Cpu));
                full_objective += (&expected * &weight).sum(Kind::Float);
                map_objective += (&from_map * &weight).sum(Kind::Float);
            }
            let grad_full = Tensor::run_backward(&[full_objective], &[&features], false, false);
            let grad_map = Tensor::run_backward(&[map_objective], &[&features], false, false);
            let error = max_abs_diff(&grad_map[0], &grad_full[0]);
            let scale = grad_full[0].abs().max().double_value(&[]);
            assert!(
                error < 1e-4 * scale.max(1.0),
                "DE {distance_embedding}: gradients differ by {error} at {scale}"
            );
            // Pixels no window reads hold the unattended upsampled features.
            let up = net.upsample_features(&features).unwrap();
            let unread: Vec<i64> = (0..4 * h * w).filter(|p| !pixels[0].contains(p)).collect();
            assert!(max_abs_diff(&gathered(&map, 0, &unread), &gathered(&up, 0, &unread)) < 1e-6);
        }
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
