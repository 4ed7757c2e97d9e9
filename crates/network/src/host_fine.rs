//! The test-time fine descriptors on the host
//! ([`crate::FeatureNetwork::fine_descriptors_at`] without a gradient, on the CPU, with
//! linear attention and a fine head): every step of the sparse linear attention of
//! [`crate::sparse`] and the head, per frame in one job, with faer's products in place of
//! about forty libtorch passes over `[P, C]` and `[L, C]` tensors.
//!
//! Per frame, with `f` the `h x w` features as rows, `B` the 2x bilinear upsampling, `r_p`
//! the distance embedding ([`crate::embedding`]) and the bias-free projections `W_*`
//! (`[out, in]`):
//!
//! ```text
//! K_low = f W_K^T,  V_low = f W_V^T,  R = r W_R^T                      (L x C)
//! k_sum, Phi_low = the key sums of K = B K_low + R      (crate::key_sums)
//! M = [ (Phi_low^T V_low) W_H^T | k_sum^T ]                           (C x (D + 1))
//! [q_p | h_p] = B (f [W_Q; W_H]^T) at p,   q_p += R_p
//! [n_p | s_p] = (elu(q_p) + 1) M
//! z_p = h_p + n_p / max(s_p, 1e-12),   descriptor_p = z_p / |z_p|
//! ```
//!
//! (`h_p` only with the residual). The projection `f [W_Q; W_H]^T` runs on the `h w` cells
//! where the frame reads more pixels than that, on the gathered pixels otherwise. The key
//! side of each frame runs on its own core, then each frame's pixels are split between the
//! cores. Equal to the tensor path up to `f32` rounding.

use std::ops::{Deref, DerefMut};
use std::sync::{Mutex, MutexGuard, PoisonError};

use anchorreg_matching::sinkhorn::SinkhornScalar;
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use crate::distance_rows::distance_rows;
use crate::embedding::frame_mean_distance;
use crate::key_sums::{bilinear_taps, frame_key_sums, source_taps};

/// Buffers kept for the next calls.
const POOL_BUFFERS: usize = 64;

/// The buffers of earlier calls: a pair allocates about 12 MB at 128 x 128 input (48 MB at
/// 256 x 256), which fresh allocations would fault in on every call. One pool for all
/// threads: the key side of each frame runs on a worker, but its buffers are dropped by the
/// caller, so a pool per thread never gave them back to the workers (each faulted in an
/// 8 MB block per frame and pair, 9-12 ms at 256 x 256).
static POOL: Mutex<Vec<Vec<f32>>> = Mutex::new(Vec::new());

/// The pool, also after a panic elsewhere while it was held (it holds plain buffers).
fn pool() -> MutexGuard<'static, Vec<Vec<f32>>> {
    POOL.lock().unwrap_or_else(PoisonError::into_inner)
}

/// `len` values from the pool, of stale contents: every user here writes all of them
/// before reading. Returned to the pool when dropped.
pub(crate) struct Scratch {
    buffer: Vec<f32>,
    len: usize,
}

/// A [`Scratch`] of `len` values: the smallest pooled buffer that holds them, or a new one.
fn scratch(len: usize) -> Scratch {
    let pooled = {
        let mut pool = pool();
        let best = pool
            .iter()
            .enumerate()
            .filter(|(_, b)| b.len() >= len)
            .min_by_key(|(_, b)| b.len())
            .map(|(i, _)| i);
        best.map(|i| pool.swap_remove(i))
    };
    Scratch {
        buffer: pooled.unwrap_or_else(|| vec![0.0; len]),
        len,
    }
}

impl Deref for Scratch {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        &self.buffer[..self.len]
    }
}

impl DerefMut for Scratch {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.buffer[..self.len]
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let buffer = std::mem::take(&mut self.buffer);
        let mut pool = pool();
        if pool.len() < POOL_BUFFERS {
            pool.push(buffer);
        }
    }
}

/// The projections of the attention and the fine head as host matrices, each transposed
/// to `[in, out]` row-major so that rows of features multiply them directly.
pub(crate) struct FineWeights {
    /// `[C, 2C]`: `[W_K; W_V]^T`.
    pub key_value: Vec<f32>,
    /// `[C, C + D]`: `[W_Q; W_H]^T`.
    pub query_head: Vec<f32>,
    /// `[C, D]`: `W_H^T`.
    pub head: Vec<f32>,
    /// `[E, C]`: `W_R^T`, where the distance embedding is on.
    pub distance: Option<Vec<f32>>,
    /// Channels `C` of the features.
    pub channels: usize,
    /// Channels `D` of the descriptors.
    pub descriptor: usize,
    /// Length `E` of the sinusoidal embedding (even).
    pub embedding: usize,
    /// Whether `z = x + A(x)`.
    pub residual: bool,
}

/// One frame's inputs: the features as rows, the geometry of its distance embedding and
/// the pixels whose descriptors are read.
pub(crate) struct FrameFine<'a> {
    /// `[C, h * w]`: the features, channel-major.
    pub features: &'a [f32],
    /// The embedding's geometry on the `2h x 2w` grid; `None` without the embedding.
    pub embedding: Option<FrameEmbedding<'a>>,
    /// Flat pixels of the `2h x 2w` map (checked by the caller).
    pub pixels: &'a [i64],
}

/// One frame's points and anchors ([`crate::embedding::AnchorGeometry`], validated).
pub(crate) struct FrameEmbedding<'a> {
    /// `[3, L]` channel-major (0 where `point_valid` is).
    pub points: &'a [f32],
    /// `[L]`, 0/1.
    pub point_valid: &'a [f32],
    /// `[K, 3]`.
    pub anchors: &'a [f32],
    /// `[K]`, 0/1.
    pub anchor_valid: &'a [f32],
    /// `sigma_d`.
    pub sigma: f32,
}

/// The `[P_i, D]` row-major descriptors of every frame of an `h x w` feature map: the key
/// side of each frame on its own core, then each frame's pixels split between the cores.
/// `None` where a slice does not fit the sizes (the caller then takes the tensor path).
pub(crate) fn fine_descriptors(
    frames: &[FrameFine<'_>],
    weights: &FineWeights,
    h: usize,
    w: usize,
) -> Option<Vec<Scratch>> {
    let (c, d, e) = (weights.channels, weights.descriptor, weights.embedding);
    let (cells, length) = (h * w, 4 * h * w);
    let weights_fit = weights.key_value.len() == c * 2 * c
        && weights.query_head.len() == c * (c + d)
        && weights.head.len() == c * d
        && weights.distance.as_ref().is_none_or(|r| r.len() == e * c)
        && e.is_multiple_of(2);
    let frame_fits = |f: &FrameFine<'_>| {
        f.features.len() == cells * c
            && f.pixels.iter().all(|&p| p >= 0 && (p as usize) < length)
            && match (&f.embedding, &weights.distance) {
                (Some(g), Some(_)) => {
                    g.points.len() == 3 * length
                        && g.point_valid.len() == length
                        && g.anchors.len() == 3 * g.anchor_valid.len()
                }
                (None, None) => true,
                _ => false,
            }
    };
    if cells == 0 || c == 0 || d == 0 || !weights_fit || !frames.iter().all(frame_fits) {
        return None;
    }
    let keys: Vec<FrameAttention> = frames
        .par_iter()
        .map(|f| frame_attention(f, weights, h, w))
        .collect();
    let threads = rayon::current_num_threads().max(1);
    let width = c + d;
    Some(
        frames
            .iter()
            .zip(&keys)
            .map(|(frame, keys)| {
                // [q | h] from `f [W_Q; W_H]^T` on the cells (then upsampled) where the
                // frame reads more pixels than it has cells, from the upsampled rows
                // otherwise: whichever multiplies fewer rows.
                let projected_low = (frame.pixels.len() > cells).then(|| {
                    let mut low = scratch(cells * width);
                    let block = cells.div_ceil(threads).max(1);
                    low.par_chunks_mut(block * width)
                        .zip(keys.rows.par_chunks(block * c))
                        .for_each(|(low, rows)| {
                            product(rows, &weights.query_head, rows.len() / c, c, width, low);
                        });
                    low
                });
                let count = frame.pixels.len();
                let mut out = scratch(count * d);
                let chunk = count.div_ceil(threads).max(1);
                out.par_chunks_mut(chunk * d)
                    .zip(frame.pixels.par_chunks(chunk))
                    .for_each(|(out, pixels)| {
                        let source = match &projected_low {
                            Some(low) => Projection::Cells(low),
                            None => Projection::Rows(&keys.rows),
                        };
                        pixel_descriptors(keys, weights, source, pixels, [h, w], out);
                    });
                out
            })
            .collect(),
    )
}

/// What the pixels of a frame read: `R = r W_R^T` at every pixel and
/// `M = [KV W_H^T | k_sum^T]`.
struct FrameAttention {
    rows: Scratch,
    distance: Option<Scratch>,
    m: Scratch,
}

/// Where a run of pixels takes `[q | h]` from: the projections on the cells
/// (`[h * w, C + D]`, upsampled), or the features on the cells (`[h * w, C]`, upsampled,
/// then projected).
enum Projection<'a> {
    Cells(&'a [f32]),
    Rows(&'a [f32]),
}

/// `out = a b` for row-major `a` (`m x k`) and `b` (`k x n`), one thread.
pub(crate) fn product(a: &[f32], b: &[f32], m: usize, k: usize, n: usize, out: &mut [f32]) {
    matmul(
        MatMut::from_row_major_slice_mut(out, m, n),
        Accum::Replace,
        MatRef::from_row_major_slice(a, m, k),
        MatRef::from_row_major_slice(b, k, n),
        1.0f32,
        Par::Seq,
    );
}

fn frame_attention(
    frame: &FrameFine<'_>,
    weights: &FineWeights,
    h: usize,
    w: usize,
) -> FrameAttention {
    let (c, d) = (weights.channels, weights.descriptor);
    let (cells, length) = (h * w, 4 * h * w);
    // The features as rows [h w, C], then the keys and values at 1/4 resolution, each
    // from its half of [W_K; W_V]^T.
    let mut rows = scratch(cells * c);
    MatMut::from_row_major_slice_mut(&mut rows, cells, c)
        .copy_from(MatRef::from_row_major_slice(frame.features, c, cells).transpose());
    let key_value = MatRef::from_row_major_slice(&weights.key_value, c, 2 * c);
    let (mut keys_low, mut values_low) = (scratch(cells * c), scratch(cells * c));
    for (out, half) in [(&mut keys_low, 0), (&mut values_low, c)] {
        matmul(
            MatMut::from_row_major_slice_mut(out, cells, c),
            Accum::Replace,
            MatRef::from_row_major_slice(&rows, cells, c),
            key_value.subcols(half, c),
            1.0f32,
            Par::Seq,
        );
    }
    // R = r W_R^T at every pixel, r from rho_p / sigma_d.
    let distance = match (&frame.embedding, &weights.distance) {
        (Some(g), Some(w_r)) => {
            let mut scaled = scratch(length);
            frame_mean_distance(g.points, g.anchors, g.anchor_valid, &mut scaled);
            for r in scaled.iter_mut() {
                *r /= g.sigma;
            }
            let has_anchor = g.anchor_valid.iter().any(|v| *v > 0.5);
            let mut keep = scratch(length);
            for (k, v) in keep.iter_mut().zip(g.point_valid) {
                *k = if has_anchor { *v } else { 0.0 };
            }
            let mut r = scratch(length * c);
            distance_rows(&scaled, &keep, w_r, weights.embedding, c, &mut r);
            Some(r)
        }
        _ => None,
    };
    let mut phi_low = scratch(cells * c);
    let mut k_sum = scratch(c);
    frame_key_sums(
        &keys_low,
        distance.as_deref(),
        &mut phi_low,
        &mut k_sum,
        h,
        w,
        c,
    );
    drop(keys_low);
    // KV = Phi_low^T V_low (C x C), then M = [KV W_H^T | k_sum^T].
    let mut kv = scratch(c * c);
    matmul(
        MatMut::from_row_major_slice_mut(&mut kv, c, c),
        Accum::Replace,
        MatRef::from_row_major_slice(&phi_low, cells, c).transpose(),
        MatRef::from_row_major_slice(&values_low, cells, c),
        1.0f32,
        Par::Seq,
    );
    let mut m = scratch(c * (d + 1));
    matmul(
        MatMut::from_row_major_slice_mut(&mut m, c, d + 1).subcols_mut(0, d),
        Accum::Replace,
        MatRef::from_row_major_slice(&kv, c, c),
        MatRef::from_row_major_slice(&weights.head, c, d),
        1.0f32,
        Par::Seq,
    );
    for (row, s) in m.chunks_exact_mut(d + 1).zip(k_sum.iter()) {
        row[d] = *s;
    }
    FrameAttention { rows, distance, m }
}

/// The descriptors of a run of a frame's `pixels` (`out` their `[P, D]` rows) on an
/// `h x w` map.
fn pixel_descriptors(
    keys: &FrameAttention,
    weights: &FineWeights,
    source: Projection<'_>,
    pixels: &[i64],
    [h, w]: [usize; 2],
    out: &mut [f32],
) {
    let (c, d) = (weights.channels, weights.descriptor);
    let width = c + d;
    let mut query_head = scratch(pixels.len() * width);
    match source {
        Projection::Cells(low) => upsampled_rows(low, h, w, width, pixels, &mut query_head),
        Projection::Rows(rows) => {
            let mut x = scratch(pixels.len() * c);
            upsampled_rows(rows, h, w, c, pixels, &mut x);
            product(
                &x,
                &weights.query_head,
                pixels.len(),
                c,
                width,
                &mut query_head,
            );
        }
    }
    // phi(q) = elu(q + R_p) + 1, then [n | s] = phi(q) M.
    let mut phi = scratch(pixels.len() * c);
    let mut negative = scratch(pixels.len() * c);
    feature_map(
        &query_head,
        keys.distance.as_deref(),
        pixels,
        c,
        width,
        &mut phi,
        &mut negative,
    );
    let mut attended = scratch(pixels.len() * (d + 1));
    product(&phi, &keys.m, pixels.len(), c, d + 1, &mut attended);
    let residual = weights.residual.then_some(&query_head[..]);
    normalised_rows(&attended, residual, c, d, out);
}

/// Rows `[P, n]` of the upsampled map `B g` at `pixels` from `g` as `[h * w, n]` rows.
pub(crate) fn upsampled_rows(
    g: &[f32],
    h: usize,
    w: usize,
    n: usize,
    pixels: &[i64],
    out: &mut [f32],
) {
    for (&p, row) in pixels.iter().zip(out.chunks_exact_mut(n)) {
        let p = p as usize;
        let taps = bilinear_taps(source_taps(p / (2 * w), h), source_taps(p % (2 * w), w), w);
        axpy_taps(g, &taps, n, row);
    }
}

anchorreg_matching::simd_kernel! {
    /// `row = sum_t weight_t g[cell_t]` over four taps (generic over the precision only so
    /// that the SIMD dispatch applies; called in `f32`).
    fn axpy_taps<T: SinkhornScalar>(g: &[T], taps: &[(usize, f32); 4], n: usize, row: &mut [T]) -> () {
        row.fill(T::ZERO);
        for &(cell, weight) in taps {
            let weight = T::from_f64(f64::from(weight));
            for (o, x) in row.iter_mut().zip(&g[cell * n..][..n]) {
                *o += weight * *x;
            }
        }
    }
}

anchorreg_matching::simd_kernel! {
    /// `phi_p = elu(q_p + R_p) + 1` for the query part (first `c` of `width` channels) of
    /// every pixel's row.
    fn feature_map<T: SinkhornScalar>(
        query_head: &[T],
        distance: Option<&[T]>,
        pixels: &[i64],
        c: usize,
        width: usize,
        phi: &mut [T],
        negative: &mut [T],
    ) -> () {
        for ((row, &p), out) in query_head
            .chunks_exact(width)
            .zip(pixels)
            .zip(phi.chunks_exact_mut(c))
        {
            out.copy_from_slice(&row[..c]);
            if let Some(r) = distance {
                for (o, x) in out.iter_mut().zip(&r[p as usize * c..][..c]) {
                    *o += *x;
                }
            }
        }
        // elu(x) + 1 = x + 1 above zero, e^x below.
        for (n, x) in negative.iter_mut().zip(phi.iter()) {
            *n = if *x < T::ZERO { *x } else { T::ZERO };
        }
        T::exp_in_place(negative);
        for (x, n) in phi.iter_mut().zip(negative.iter()) {
            *x = if *x > T::ZERO { *x + T::ONE } else { *n };
        }
    }
}

anchorreg_matching::simd_kernel! {
    /// `z_p = h_p + n_p / max(s_p, 1e-12)` (`h_p` the head part of `query_head`'s row,
    /// where the residual is on), then `z_p / max(|z_p|, 1e-6)`.
    fn normalised_rows<T: SinkhornScalar>(
        attended: &[T],
        query_head: Option<&[T]>,
        c: usize,
        d: usize,
        out: &mut [T],
    ) -> () {
        let floor = T::from_f64(1e-12);
        for (p, (row, z)) in attended.chunks_exact(d + 1).zip(out.chunks_exact_mut(d)).enumerate() {
            let scale = T::ONE / row[d].max(floor);
            for (o, n) in z.iter_mut().zip(&row[..d]) {
                *o = *n * scale;
            }
            if let Some(qh) = query_head {
                for (o, x) in z.iter_mut().zip(&qh[p * (c + d) + c..][..d]) {
                    *o += *x;
                }
            }
            let mut square = T::ZERO;
            for x in z.iter() {
                square += *x * *x;
            }
            let inverse = T::from_f64(1.0 / square.to_f64().max(1e-12).sqrt());
            for x in z.iter_mut() {
                *x = *x * inverse;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_buffer_dropped_by_another_thread_serves_the_next_call_of_any_thread() {
        // A length no other test asks for (the pool is shared by the tests' threads), and
        // a mark that a fresh (zeroed) allocation cannot carry.
        let len = 3_000_017;
        let mut first = std::thread::spawn(move || scratch(len)).join().unwrap();
        first[len - 1] = 7.5;
        // Dropped here, on the caller, as the key side's buffers are.
        drop(first);
        let reused = std::thread::spawn(move || {
            let buffer = scratch(len - 5);
            buffer.buffer.get(len - 1).copied()
        })
        .join()
        .unwrap();
        assert_eq!(reused, Some(7.5));
    }
}
