//! The key side of the sparse linear attention ([`crate::FeatureNetwork::refine_at`]) on the
//! host, for calls without a gradient: per frame, from the keys at 1/4 resolution `K_low`
//! (`h x w` cells) and the distance term `R = r W_R` at every pixel of the `2h x 2w` map,
//!
//! ```text
//! K = B K_low + R,     E = elu(K),
//! k_sum = sum_p E_p + L,     Phi_low = B^T E + 4,
//! ```
//!
//! with `B` the 2x bilinear upsampling (`align_corners = false`), `L = 4 h w` pixels, and the
//! constants the `+ 1` of `phi = elu + 1` summed (`B^T 1 = 4`: every cell receives bilinear
//! weight 2 x 2 in all). One sweep over the map's rows: each pixel's key is formed from its
//! four taps, passed through `elu` and scattered back to the same taps while it is in
//! cache, instead of a libtorch pass per operation over the `L x C` map (upsampling, sum,
//! `elu`, reduction and the two adjoint axes: about 6 ms at 256 x 256 input against one).
//! Frames run in parallel. Equal to the tensor path up to `f32` rounding.

use anchorreg_matching::sinkhorn::SinkhornScalar;
use rayon::prelude::*;

/// Source cells of a 2x bilinear upsampling (`align_corners = false`) along one axis:
/// `(low, high, weight of high)` for output index `dst` of an input of length `len`.
pub(crate) fn source_taps(dst: usize, len: usize) -> (usize, usize, f32) {
    // libtorch: src = (dst + 0.5) / 2 - 0.5, clamped at 0; exact in binary for scale 2.
    let src = ((dst as f32 + 0.5) * 0.5 - 0.5).max(0.0);
    let low = (src.floor() as usize).min(len - 1);
    let high = (low + 1).min(len - 1);
    (low, high, src - low as f32)
}

/// The four cells and weights of the 2x bilinear upsampling at the pixel whose row and
/// column have the [`source_taps`] `row` and `column`, on a map `w` cells wide.
pub(crate) fn bilinear_taps(
    (y0, y1, ly): (usize, usize, f32),
    (x0, x1, lx): (usize, usize, f32),
    w: usize,
) -> [(usize, f32); 4] {
    [
        (y0 * w + x0, (1.0 - ly) * (1.0 - lx)),
        (y0 * w + x1, (1.0 - ly) * lx),
        (y1 * w + x0, ly * (1.0 - lx)),
        (y1 * w + x1, ly * lx),
    ]
}

/// One frame's key sums: `keys_low` `[h * w, c]` and `distance` `[4 h w, c]` (or none)
/// row-major in; `phi_low` `[h * w, c]` and `k_sum` `[c]` out, as in the module docs.
pub(crate) struct FrameKeys<'a> {
    pub keys_low: &'a [f32],
    pub distance: Option<&'a [f32]>,
    pub phi_low: &'a mut [f32],
    pub k_sum: &'a mut [f32],
}

/// [`FrameKeys`] for every frame of an `h x w` map of `c` channels, frames in parallel.
/// Slices of the wrong length leave their frame's outputs untouched and return `false`.
pub(crate) fn key_sums(frames: &mut [FrameKeys<'_>], h: usize, w: usize, c: usize) -> bool {
    let cells = h * w;
    let fits = |f: &FrameKeys<'_>| {
        f.keys_low.len() == cells * c
            && f.phi_low.len() == cells * c
            && f.k_sum.len() == c
            && f.distance.is_none_or(|d| d.len() == 4 * cells * c)
    };
    if h == 0 || w == 0 || c == 0 || !frames.iter().all(fits) {
        return false;
    }
    frames.par_iter_mut().for_each(|f| {
        frame_key_sums(
            f.keys_low,
            f.distance,
            &mut *f.phi_low,
            &mut *f.k_sum,
            h,
            w,
            c,
        )
    });
    true
}

anchorreg_matching::simd_kernel! {
    /// [`key_sums`] of one frame, one row of the `2h x 2w` map at a time (generic over the
    /// precision only so that the SIMD dispatch applies; called in `f32`). Slices must fit
    /// as [`key_sums`] checks.
    pub(crate) fn frame_key_sums<T: SinkhornScalar>(
        keys_low: &[T],
        distance: Option<&[T]>,
        phi_low: &mut [T],
        k_sum: &mut [T],
        h: usize,
        w: usize,
        c: usize,
    ) -> () {
        let (wide, tall) = (2 * w, 2 * h);
        phi_low.fill(T::ZERO);
        k_sum.fill(T::ZERO);
        // The row's keys, then their `elu`; `negative` holds `exp(min(k, 0))`.
        let mut keys = vec![T::ZERO; wide * c];
        let mut negative = vec![T::ZERO; wide * c];
        let taps_of = |row, column| {
            bilinear_taps(row, column, w).map(|(cell, a)| (cell, T::from_f64(f64::from(a))))
        };
        let columns: Vec<(usize, usize, f32)> = (0..wide).map(|x| source_taps(x, w)).collect();
        for y in 0..tall {
            let row = source_taps(y, h);
            for (x, key) in keys.chunks_exact_mut(c).enumerate() {
                match distance {
                    Some(d) => key.copy_from_slice(&d[(y * wide + x) * c..][..c]),
                    None => key.fill(T::ZERO),
                }
                for (cell, weight) in taps_of(row, columns[x]) {
                    for (k, s) in key.iter_mut().zip(&keys_low[cell * c..][..c]) {
                        *k += weight * *s;
                    }
                }
            }
            for (n, k) in negative.iter_mut().zip(&keys) {
                *n = if *k < T::ZERO { *k } else { T::ZERO };
            }
            T::exp_in_place(&mut negative);
            for (k, n) in keys.iter_mut().zip(&negative) {
                *k = if *k > T::ZERO { *k } else { *n - T::ONE };
            }
            for (x, key) in keys.chunks_exact(c).enumerate() {
                for (s, k) in k_sum.iter_mut().zip(key) {
                    *s += *k;
                }
                for (cell, weight) in taps_of(row, columns[x]) {
                    for (p, k) in phi_low[cell * c..][..c].iter_mut().zip(key) {
                        *p += weight * *k;
                    }
                }
            }
        }
        let pixels = T::from_f64((tall * wide) as f64);
        let four = T::from_f64(4.0);
        for s in k_sum.iter_mut() {
            *s += pixels;
        }
        for p in phi_low.iter_mut() {
            *p += four;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// The definition, entry by entry: `B` as an explicit `L x hw` matrix.
    fn reference(
        keys_low: &[f32],
        distance: &[f32],
        h: usize,
        w: usize,
        c: usize,
    ) -> (Vec<f64>, Vec<f64>) {
        let (tall, wide) = (2 * h, 2 * w);
        let mut phi = vec![4.0f64; h * w * c];
        let mut k_sum = vec![(tall * wide) as f64; c];
        for y in 0..tall {
            for x in 0..wide {
                let (y0, y1, ly) = source_taps(y, h);
                let (x0, x1, lx) = source_taps(x, w);
                let (ly, lx) = (f64::from(ly), f64::from(lx));
                let taps = [
                    (y0 * w + x0, (1.0 - ly) * (1.0 - lx)),
                    (y0 * w + x1, (1.0 - ly) * lx),
                    (y1 * w + x0, ly * (1.0 - lx)),
                    (y1 * w + x1, ly * lx),
                ];
                for ch in 0..c {
                    let mut k = f64::from(distance[(y * wide + x) * c + ch]);
                    for (cell, wt) in taps {
                        k += wt * f64::from(keys_low[cell * c + ch]);
                    }
                    let e = if k > 0.0 { k } else { k.exp_m1() };
                    k_sum[ch] += e;
                    for (cell, wt) in taps {
                        phi[cell * c + ch] += wt * e;
                    }
                }
            }
        }
        (phi, k_sum)
    }

    #[test]
    fn sums_match_the_definition_with_and_without_the_distance_term() {
        // A seeded affine sequence in [-3, 3): both signs of the keys, odd shapes.
        let value =
            |i: usize, seed: usize| ((i * 7919 + seed * 104_729) % 6007) as f32 / 1001.0 - 3.0;
        for (h, w, c) in [(1, 1, 3), (3, 5, 17), (4, 4, 128)] {
            let keys_low: Vec<f32> = (0..h * w * c).map(|i| value(i, 1)).collect();
            let distance: Vec<f32> = (0..4 * h * w * c).map(|i| value(i, 2) * 0.5).collect();
            let zeros = vec![0.0f32; distance.len()];
            for with_distance in [true, false] {
                let mut phi = vec![f32::NAN; h * w * c];
                let mut k_sum = vec![f32::NAN; c];
                let mut frames = [FrameKeys {
                    keys_low: &keys_low,
                    distance: with_distance.then_some(distance.as_slice()),
                    phi_low: &mut phi,
                    k_sum: &mut k_sum,
                }];
                assert!(key_sums(&mut frames, h, w, c));
                let used = if with_distance { &distance } else { &zeros };
                let (want_phi, want_sum) = reference(&keys_low, used, h, w, c);
                for (got, want) in phi.iter().zip(&want_phi) {
                    assert_relative_eq!(
                        f64::from(*got),
                        *want,
                        max_relative = 1e-5,
                        epsilon = 1e-5
                    );
                }
                for (got, want) in k_sum.iter().zip(&want_sum) {
                    assert_relative_eq!(
                        f64::from(*got),
                        *want,
                        max_relative = 1e-5,
                        epsilon = 1e-4
                    );
                }
            }
        }
    }

    #[test]
    fn wrong_lengths_are_refused_and_leave_the_outputs() {
        let keys_low = vec![0.5f32; 2 * 2 * 3];
        let mut phi = vec![7.0f32; 2 * 2 * 3];
        let mut k_sum = vec![7.0f32; 3];
        let short = vec![0.0f32; 5];
        let mut frames = [FrameKeys {
            keys_low: &keys_low,
            distance: Some(&short),
            phi_low: &mut phi,
            k_sum: &mut k_sum,
        }];
        assert!(!key_sums(&mut frames, 2, 2, 3));
        assert!(phi.iter().chain(&k_sum).all(|v| *v == 7.0));
    }
}
