//! The distance embedding's projection at every pixel of a frame on the host
//! ([`crate::host_fine`]): `R_p = keep_p g(x_p)`, `x_p = rho_p / sigma_d`, with the
//! sinusoidal encoding `enc` of [`crate::embedding::sinusoidal_encoding`] and
//!
//! ```text
//! g(x) = enc(x) W_R^T,   enc(x) = [sin(omega_0 x), cos(omega_0 x), ...],   omega_i = 10000^(-2i/e)
//! ```
//!
//! `g` is a smooth curve in `R^C` of one scalar, so instead of `e/2` sines and cosines and
//! an `e x C` product per pixel it is tabulated with its derivative
//! `g'(x) = enc'(x) W_R^T` at nodes `x_k = x_0 + k h` spanning the frame's values, and read
//! by cubic Hermite interpolation (`t = (x - x_k) / h`):
//!
//! ```text
//! g(x) ~ h00(t) g_k + h10(t) h g'_k + h01(t) g_{k+1} + h11(t) h g'_{k+1}
//! h00 = (1 + 2t)(1 - t)^2,  h10 = t (1 - t)^2,  h01 = t^2 (3 - 2t),  h11 = t^2 (t - 1)
//! |error_c| <= h^4 / 384 max|g_c''''|
//! |g_c''''| <= sum_i omega_i^4 (|W_R[c, 2i]| + |W_R[c, 2i+1]|)
//! ```
//!
//! With `h = 1/16` and `omega_i <= 1` (`sum_i omega_i^4 < 1.5` at `e = 64`) the bound is
//! below `1e-7 max|W_R|`, under the `f32` rounding of the direct product; a pixel costs
//! `4 C` multiply-adds instead of `e C` and `e/2` sine-cosine pairs. The node values are the
//! direct path's encoding at the nodes. Where a value is not finite, or the span needs more
//! than one node per two pixels (the table would cost more than it saves), the direct
//! product runs.

use anchorreg_matching::sinkhorn::SinkhornScalar;

use crate::host_fine::product;

/// Nodes per unit of `x` (`1 / h`, a power of two: the nodes and `(x - x_0) / h` are exact).
const NODES_PER_UNIT: f64 = 16.0;

/// `out = (keep * enc(scaled)) w_r` (`[L, C]` rows) for `scaled`, `keep` of `L` values and
/// `w_r` the `[e, C]` row-major `W_R^T`: through the table where it pays, directly otherwise.
pub(crate) fn distance_rows(
    scaled: &[f32],
    keep: &[f32],
    w_r: &[f32],
    e: usize,
    c: usize,
    out: &mut [f32],
) {
    match table_span(scaled, keep) {
        Some((x0, intervals)) => {
            let table = node_table(x0, intervals, w_r, e, c);
            interpolated_rows(scaled, keep, &table, x0, intervals, c, out);
        }
        None => direct_rows(scaled, keep, w_r, e, c, out),
    }
}

/// The first node and the number of intervals of the table over the kept values, `None`
/// where the direct product runs (a value not finite, or more than one node per two
/// pixels).
fn table_span(scaled: &[f32], keep: &[f32]) -> Option<(f64, usize)> {
    if scaled.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let (lo, hi) = scaled
        .iter()
        .zip(keep)
        .filter(|(_, k)| **k != 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (x, _)| {
            (lo.min(f64::from(*x)), hi.max(f64::from(*x)))
        });
    if lo > hi {
        // Nothing kept: every row is zero, which the table of one interval gives.
        return Some((0.0, 1));
    }
    let x0 = (lo * NODES_PER_UNIT).floor() / NODES_PER_UNIT;
    let span = ((hi - x0) * NODES_PER_UNIT).ceil().max(1.0);
    (2.0 * (span + 1.0) <= scaled.len() as f64).then_some((x0, span as usize))
}

/// The frequencies `omega_i`, `i < e/2`, as libtorch's `exp(i * (-2 ln 10000 / e))` forms
/// them in `f32`.
fn frequencies(e: usize) -> Vec<f64> {
    let step = (-2.0 * 10000f64.ln() / e as f64) as f32;
    (0..e / 2)
        .map(|i| f64::from((i as f32 * step).exp()))
        .collect()
}

/// `[2 (K + 1), C]` rows `g(x_k)`, `h g'(x_k)` for `k = 0..=K`: the encodings of the nodes
/// and `h` times their derivatives, stacked, times `w_r`.
fn node_table(x0: f64, intervals: usize, w_r: &[f32], e: usize, c: usize) -> Vec<f32> {
    let nodes = intervals + 1;
    let xs: Vec<f32> = (0..nodes)
        .map(|k| (x0 + k as f64 / NODES_PER_UNIT) as f32)
        .collect();
    let mut encoding = vec![0.0f32; nodes * e];
    sinusoidal_rows(&xs, &vec![1.0f32; nodes], &mut encoding, e);
    let omega = frequencies(e);
    let mut stacked = vec![0.0f32; 2 * nodes * e];
    for (row, pair) in encoding
        .chunks_exact(e)
        .zip(stacked.chunks_exact_mut(2 * e))
    {
        let (value, slope) = pair.split_at_mut(e);
        value.copy_from_slice(row);
        // d/dx [sin(w x), cos(w x)] = w [cos(w x), -sin(w x)].
        for ((s, v), w) in slope
            .chunks_exact_mut(2)
            .zip(row.chunks_exact(2))
            .zip(&omega)
        {
            let scale = w / NODES_PER_UNIT;
            s[0] = (scale * f64::from(v[1])) as f32;
            s[1] = (-scale * f64::from(v[0])) as f32;
        }
    }
    let mut table = vec![0.0f32; 2 * nodes * c];
    product(&stacked, w_r, 2 * nodes, e, c, &mut table);
    table
}

/// The direct product: the encoding of every pixel, then `w_r`.
fn direct_rows(scaled: &[f32], keep: &[f32], w_r: &[f32], e: usize, c: usize, out: &mut [f32]) {
    let mut encoding = vec![0.0f32; scaled.len() * e];
    sinusoidal_rows(scaled, keep, &mut encoding, e);
    product(&encoding, w_r, scaled.len(), e, c, out);
}

anchorreg_matching::simd_kernel! {
    /// `out_p = keep_p g(x_p)` by cubic Hermite interpolation in `table`
    /// ([`node_table`]: rows `2k`, `2k + 1` hold `g_k`, `h g'_k`).
    fn interpolated_rows<T: SinkhornScalar>(
        scaled: &[T],
        keep: &[T],
        table: &[T],
        x0: f64,
        intervals: usize,
        c: usize,
        out: &mut [T],
    ) -> () {
        for ((x, k), row) in scaled.iter().zip(keep).zip(out.chunks_exact_mut(c)) {
            let k = k.to_f64();
            if k == 0.0 {
                row.fill(T::ZERO);
                continue;
            }
            let u = (x.to_f64() - x0) * NODES_PER_UNIT;
            let node = (u.floor().max(0.0) as usize).min(intervals - 1);
            let t = u - node as f64;
            let s = 1.0 - t;
            let [a0, b0, a1, b1] = [
                (1.0 + 2.0 * t) * s * s,
                t * s * s,
                t * t * (3.0 - 2.0 * t),
                t * t * (t - 1.0),
            ]
            .map(|weight| T::from_f64(weight * k));
            let rows = &table[2 * node * c..][..4 * c];
            let (g0, rest) = rows.split_at(c);
            let (d0, rest) = rest.split_at(c);
            let (g1, d1) = rest.split_at(c);
            for ((((o, g0), d0), g1), d1) in row.iter_mut().zip(g0).zip(d0).zip(g1).zip(d1) {
                *o = a0 * *g0 + b0 * *d0 + a1 * *g1 + b1 * *d1;
            }
        }
    }
}

anchorreg_matching::simd_kernel! {
    /// The sinusoidal encoding ([`crate::embedding::sinusoidal_encoding`]) of `scaled`
    /// weighted by `keep`: `[L, e]` rows, sine and cosine of `scaled * omega_i` interleaved,
    /// `omega_i = 10000^(-2i/e)`.
    fn sinusoidal_rows<T: SinkhornScalar>(scaled: &[T], keep: &[T], out: &mut [T], e: usize) -> () {
        let half = e / 2;
        let omega = frequencies(e);
        let mut angles = vec![0.0f64; half];
        let mut sines = vec![0.0f64; half];
        let mut cosines = vec![0.0f64; half];
        for ((x, k), row) in scaled.iter().zip(keep).zip(out.chunks_exact_mut(e)) {
            // The angle is formed in f32 as the tensor path forms it.
            let x = x.to_f64() as f32;
            for (a, o) in angles.iter_mut().zip(&omega) {
                *a = f64::from(x * *o as f32);
            }
            sin_cos(&angles, &mut sines, &mut cosines);
            let k = k.to_f64();
            for (pair, (s, co)) in row.chunks_exact_mut(2).zip(sines.iter().zip(&cosines)) {
                pair[0] = T::from_f64(s * k);
                pair[1] = T::from_f64(co * k);
            }
        }
    }
}

/// `sin` and `cos` of every angle, branch-free so that it vectorizes: `x = j pi/2 + r` with
/// `j` rounded to the nearest integer (Cody-Waite in two parts, exact for `|j| < 2^20`),
/// Taylor polynomials on `|r| <= pi/4` (truncation below `1e-11`), the quadrant `j mod 4`
/// choosing and signing them. Angles beyond `2^20` take the standard library's.
#[inline(always)]
fn sin_cos(angles: &[f64], sines: &mut [f64], cosines: &mut [f64]) {
    const TWO_OVER_PI: f64 = std::f64::consts::FRAC_2_PI;
    // pi/2 = PIO2_HI + PIO2_LO with PIO2_HI's low 33 bits zero: j * PIO2_HI is exact.
    const PIO2_HI: f64 = 1.570_796_326_734_125_6;
    const PIO2_LO: f64 = 6.077_100_506_506_192e-11;
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    const LIMIT: f64 = 1_048_576.0;
    for ((x, s), c) in angles.iter().zip(sines.iter_mut()).zip(cosines.iter_mut()) {
        let x = *x;
        let j = (x * TWO_OVER_PI + SHIFT) - SHIFT;
        let r = (x - j * PIO2_HI) - j * PIO2_LO;
        let r2 = r * r;
        let sin_r = r
            * (1.0
                + r2 * (-1.0 / 6.0
                    + r2 * (1.0 / 120.0
                        + r2 * (-1.0 / 5_040.0
                            + r2 * (1.0 / 362_880.0 + r2 * (-1.0 / 39_916_800.0))))));
        let cos_r = 1.0
            + r2 * (-0.5
                + r2 * (1.0 / 24.0
                    + r2 * (-1.0 / 720.0
                        + r2 * (1.0 / 40_320.0
                            + r2 * (-1.0 / 3_628_800.0 + r2 * (1.0 / 479_001_600.0))))));
        // quadrant = j mod 4 in 0..4, as a float.
        let quadrant = j - 4.0 * (j * 0.25).floor();
        let odd = quadrant == 1.0 || quadrant == 3.0;
        let (sin_abs, cos_abs) = if odd { (cos_r, sin_r) } else { (sin_r, cos_r) };
        *s = if quadrant >= 2.0 { -sin_abs } else { sin_abs };
        *c = if quadrant == 1.0 || quadrant == 2.0 {
            -cos_abs
        } else {
            cos_abs
        };
    }
    for ((x, s), c) in angles.iter().zip(sines.iter_mut()).zip(cosines.iter_mut()) {
        if x.abs() >= LIMIT || !x.is_finite() {
            (*s, *c) = x.sin_cos();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_cos_equal_the_standard_library_in_every_quadrant() {
        let mut angles: Vec<f64> = (-4000..=4000).map(|i| f64::from(i) * 0.0173).collect();
        // Quadrant boundaries, the fallback above 2^20, zero and a NaN.
        for k in -9..=9 {
            let edge = f64::from(k) * std::f64::consts::FRAC_PI_4;
            angles.extend([edge, edge + 1e-9, edge - 1e-9]);
        }
        angles.extend([1e7, -3.5e6, 0.0, f64::NAN, 123.456, 59.9]);
        let (mut s, mut c) = (vec![0.0; angles.len()], vec![0.0; angles.len()]);
        sin_cos(&angles, &mut s, &mut c);
        for ((x, s), c) in angles.iter().zip(&s).zip(&c) {
            if x.is_nan() {
                assert!(s.is_nan() && c.is_nan());
                continue;
            }
            let (es, ec) = x.sin_cos();
            assert!((s - es).abs() < 1e-10, "sin {x}: {s} vs {es}");
            assert!((c - ec).abs() < 1e-10, "cos {x}: {c} vs {ec}");
        }
    }

    /// A frame's worth of values: a ramp over `[lo, hi]` with the ends, nodes and
    /// midpoints between nodes, some pixels dropped and one weighted by a half.
    fn values(len: usize, lo: f32, hi: f32) -> (Vec<f32>, Vec<f32>) {
        let mut scaled: Vec<f32> = (0..len)
            .map(|i| lo + (hi - lo) * ((i * 7919) % len) as f32 / (len - 1) as f32)
            .collect();
        scaled[..6].copy_from_slice(&[lo, hi, 1.0, 1.0625, 1.03125, hi - 1e-3]);
        let keep: Vec<f32> = (0..len)
            .map(|i| match i % 11 {
                3 => 0.0,
                5 => 0.5,
                _ => 1.0,
            })
            .collect();
        (scaled, keep)
    }

    fn weights(e: usize, c: usize) -> Vec<f32> {
        (0..e * c)
            .map(|i| ((i * 2654435761) % 1000) as f32 / 2000.0 - 0.25)
            .collect()
    }

    #[test]
    fn table_rows_equal_the_direct_product() {
        for (e, c, len, lo, hi) in [
            (64, 128, 4096, 0.0, 40.0),
            (64, 128, 1024, 2.5, 9.0),
            (8, 5, 300, 0.3, 4.0),
        ] {
            let (scaled, keep) = values(len, lo, hi);
            let w_r = weights(e, c);
            assert!(table_span(&scaled, &keep).is_some(), "{e} {c} {len}");
            let (mut table, mut direct) = (vec![0.0; len * c], vec![0.0; len * c]);
            distance_rows(&scaled, &keep, &w_r, e, c, &mut table);
            direct_rows(&scaled, &keep, &w_r, e, c, &mut direct);
            let scale = direct.iter().fold(0.0f32, |m, x| m.max(x.abs()));
            let error = table
                .iter()
                .zip(&direct)
                .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(error < 2e-6 * scale, "{e} {c} {len}: {error} at {scale}");
            // Dropped pixels are exact zeros.
            for (row, k) in table.chunks_exact(c).zip(&keep) {
                if *k == 0.0 {
                    assert!(row.iter().all(|x| *x == 0.0));
                }
            }
        }
    }

    #[test]
    fn wide_spans_few_pixels_and_non_finite_values_take_the_direct_product() {
        let (e, c) = (16, 7);
        let w_r = weights(e, c);
        let (wide, keep) = values(64, 0.0, 500.0);
        let (mut nan, nan_keep) = values(4096, 0.0, 3.0);
        nan[17] = f32::NAN;
        let none_kept = (vec![1.0f32; 64], vec![0.0f32; 64]);
        for (scaled, keep) in [(&wide, &keep), (&nan, &nan_keep)] {
            assert!(table_span(scaled, keep).is_none());
            let c_len = scaled.len() * c;
            let (mut ours, mut direct) = (vec![0.0; c_len], vec![0.0; c_len]);
            distance_rows(scaled, keep, &w_r, e, c, &mut ours);
            direct_rows(scaled, keep, &w_r, e, c, &mut direct);
            assert!(
                ours.iter()
                    .zip(&direct)
                    .all(|(a, b)| a == b || (a.is_nan() && b.is_nan()))
            );
        }
        let mut out = vec![1.0f32; 64 * c];
        distance_rows(&none_kept.0, &none_kept.1, &w_r, e, c, &mut out);
        assert!(out.iter().all(|x| *x == 0.0));
    }
}
