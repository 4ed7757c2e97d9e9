//! The sensor model: a structured-light depth camera after Nguyen, Izadi and Lovell,
//! "Modeling Kinect Sensor Noise for Improved 3D Reconstruction and Tracking" (3DIMPVT
//! 2012), plus colour-sensor noise.
//!
//! Depth, in the order applied:
//! 1. dropout where the projected pattern is not seen: grazing incidence, dark
//!    (low-albedo) surfaces, glossy surfaces near the mirror direction;
//! 2. holes at depth discontinuities: the background side of an edge (projector shadow)
//!    and, at random, the foreground side (mixed pixels);
//! 3. lateral noise: each pixel reads the depth of a pixel displaced by
//!    `N(0, sigma_L^2)` in `u` and `v`, `sigma_L(theta) = 0.8 + 0.035 theta / (pi/2 - theta)`
//!    pixels of the native sensor, scaled by the ratio of the rendered focal length;
//! 4. axial noise `N(0, sigma_z^2)` with
//!    `sigma_z(z, theta) = 0.0012 + 0.0019 (z - 0.4)^2 + 0.0001 / sqrt(z) * theta^2 / (pi/2 - theta)^2`
//!    metres;
//! 5. disparity quantization: `d = b f / z` is rounded to `1 / subpixel` pixel and
//!    converted back, `z_q = b f / d_q` (baseline 7.5 cm, native focal 580 px, 1/8 px);
//! 6. the range limits (e.g. `0.4..6 m`).

use std::sync::OnceLock;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::RgbdError;

/// Settings of the sensor model. [`SensorNoise::kinect`] is the default;
/// [`SensorNoise::none`] switches every random effect off (range limits still apply).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorNoise {
    /// Axial and lateral depth noise and disparity quantization.
    pub depth_noise: bool,
    /// Dropout on grazing, dark and glossy surfaces and holes at depth edges.
    pub holes: bool,
    /// Standard deviation of the colour read noise in 8-bit levels (`0` = off); shot
    /// noise grows with the signal on top of it.
    pub color_sigma: f32,
    /// Projector-camera baseline, metres.
    pub baseline: f32,
    /// Focal length of the native sensor, pixels (disparity units).
    pub native_focal: f32,
    /// Disparity sub-pixel steps per pixel.
    pub subpixel: f32,
    /// Linear albedo luminance below which the pattern is lost.
    pub dark_albedo: f32,
    /// Cosine of the incidence angle below which the pattern is lost.
    pub grazing_cos: f32,
}

impl SensorNoise {
    /// A Kinect-like structured-light sensor with a mildly noisy colour camera.
    pub fn kinect() -> Self {
        Self {
            depth_noise: true,
            holes: true,
            color_sigma: 1.5,
            baseline: 0.075,
            native_focal: 580.0,
            subpixel: 8.0,
            dark_albedo: 0.02,
            grazing_cos: 0.2,
        }
    }

    /// No noise, no holes: depth is the exact z-depth of the geometry within the range.
    pub fn none() -> Self {
        Self {
            depth_noise: false,
            holes: false,
            color_sigma: 0.0,
            ..Self::kinect()
        }
    }

    /// Whether any random effect is on.
    pub fn is_noisy(&self) -> bool {
        self.depth_noise || self.holes || self.color_sigma > 0.0
    }

    /// Checks the parameters are finite and positive where they must be.
    pub fn validate(&self) -> Result<(), RgbdError> {
        let positive = [
            ("baseline", self.baseline),
            ("native_focal", self.native_focal),
            ("subpixel", self.subpixel),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(RgbdError::InvalidArgument {
                    reason: format!("sensor noise {name} must be positive and finite, got {v}"),
                });
            }
        }
        for (name, v) in [
            ("color_sigma", self.color_sigma),
            ("dark_albedo", self.dark_albedo),
            ("grazing_cos", self.grazing_cos),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(RgbdError::InvalidArgument {
                    reason: format!("sensor noise {name} must be non-negative, got {v}"),
                });
            }
        }
        Ok(())
    }

    /// Whether a surface point loses its depth (pattern not seen): grazing incidence
    /// (`cos_incidence` below [`Self::grazing_cos`], more likely the more grazing), dark
    /// albedo, or a glossy surface seen near its mirror direction or at random. `u` is a
    /// uniform draw in `[0, 1)`.
    pub fn dropout(
        &self,
        cos_incidence: f32,
        albedo_luminance: f32,
        specular: f32,
        u: f32,
    ) -> bool {
        if !self.holes {
            return false;
        }
        if cos_incidence < self.grazing_cos {
            let p = 1.0 - cos_incidence / self.grazing_cos.max(1e-6);
            if u < 0.3 + 0.7 * p {
                return true;
            }
        }
        if albedo_luminance < self.dark_albedo && u < 0.9 {
            return true;
        }
        if specular > 0.0 {
            // The projector sits next to the camera: a glossy surface facing it
            // saturates the pattern, elsewhere it is lost at random.
            if cos_incidence > 0.97 - 0.05 * specular {
                return true;
            }
            if u < 0.25 * specular {
                return true;
            }
        }
        false
    }

    /// Axial standard deviation `sigma_z(z, theta)` in metres (Nguyen et al. 2012, for
    /// incidence `theta` radians).
    pub fn axial_sigma(z: f32, theta: f32) -> f32 {
        let t = theta.min(1.5);
        let angular =
            t * t / ((std::f32::consts::FRAC_PI_2 - t) * (std::f32::consts::FRAC_PI_2 - t));
        0.0012 + 0.0019 * (z - 0.4) * (z - 0.4) + 0.0001 / z.max(1e-3).sqrt() * angular
    }

    /// Lateral standard deviation in native-sensor pixels for incidence `theta` radians.
    pub fn lateral_sigma_native(theta: f32) -> f32 {
        let t = theta.min(1.5);
        0.8 + 0.035 * t / (std::f32::consts::FRAC_PI_2 - t)
    }

    /// Depth after rounding the disparity `b f / z` to `1 / subpixel` pixel.
    pub fn quantize(&self, z: f32) -> f32 {
        let bf = self.baseline * self.native_focal;
        let d = round_fast(bf / z * self.subpixel).max(1.0) / self.subpixel;
        bf / d
    }

    /// Applies edge holes, lateral and axial noise and quantization to `depth` (already
    /// cleared where [`Self::dropout`] fired), then the range limits `[min, max]`.
    /// `cos_incidence` is per pixel; `fx` is the rendered focal length. Deterministic in
    /// `seed` (counter-based draws per pixel, whatever the thread count).
    pub fn apply_depth(
        &self,
        depth: &[f32],
        cos_incidence: &[f32],
        width: usize,
        fx: f32,
        range: (f32, f32),
        seed: u64,
    ) -> Vec<f32> {
        let height = depth.len() / width.max(1);
        let mut out = vec![0.0f32; depth.len()];
        if !self.depth_noise && !self.holes {
            for (o, &z) in out.iter_mut().zip(depth) {
                *o = if z >= range.0 && z <= range.1 { z } else { 0.0 };
            }
            return out;
        }
        // Holes at edges first, so lateral noise reads the holed map.
        let holed: Vec<f32> = if self.holes {
            let mut h = vec![0.0f32; depth.len()];
            let rng = PixelRng::new(seed ^ 0x00ED_6E00);
            h.par_chunks_mut(width).enumerate().for_each(|(v, row)| {
                for (u, o) in row.iter_mut().enumerate() {
                    let bits = rng.bits(v * width + u, 0);
                    *o = edge_hole(depth, width, height, u, v, bits);
                }
            });
            h
        } else {
            depth.to_vec()
        };
        // The lateral spread is an angle: native pixels scale by the focal-length ratio.
        let lateral_scale = fx / self.native_focal;
        let rng = PixelRng::new(seed);
        let terms = angle_terms();
        out.par_chunks_mut(width).enumerate().for_each(|(v, row)| {
            for (u, o) in row.iter_mut().enumerate() {
                let i = v * width + u;
                let mut z = holed[i];
                if z <= 0.0 {
                    *o = 0.0;
                    continue;
                }
                if self.depth_noise {
                    let t = (cos_incidence[i].clamp(0.0, 1.0) * ANGLE_STEPS as f32) as usize;
                    let (lateral, angular) = terms[t];
                    let sl = lateral * lateral_scale;
                    let du = round_fast(sl * rng.gaussian(i, 0)) as i64;
                    let dv = round_fast(sl * rng.gaussian(i, 1)) as i64;
                    let (su, sv) = (u as i64 + du, v as i64 + dv);
                    if su < 0 || sv < 0 || su >= width as i64 || sv >= height as i64 {
                        *o = 0.0;
                        continue;
                    }
                    z = holed[sv as usize * width + su as usize];
                    if z <= 0.0 {
                        *o = 0.0;
                        continue;
                    }
                    let sigma =
                        0.0012 + 0.0019 * (z - 0.4) * (z - 0.4) + 0.0001 / z.sqrt() * angular;
                    z += sigma * rng.gaussian(i, 2);
                    z = self.quantize(z.max(1e-3));
                }
                *o = if z >= range.0 && z <= range.1 { z } else { 0.0 };
            }
        });
        out
    }
}

/// The depth at `(u, v)` or `0` where it falls into a hole at a depth edge: the
/// background side of a jump always (the projector's shadow, one to three pixels wide
/// to the left), the foreground side with probability 1/4 (mixed pixels).
fn edge_hole(depth: &[f32], width: usize, height: usize, u: usize, v: usize, bits: u64) -> f32 {
    let z = depth[v * width + u];
    if z <= 0.0 {
        return 0.0;
    }
    let jump = (0.04 * z).max(0.03);
    let at = |du: i64, dv: i64| -> Option<f32> {
        let (x, y) = (u as i64 + du, v as i64 + dv);
        if x < 0 || y < 0 || x >= width as i64 || y >= height as i64 {
            None
        } else {
            Some(depth[y as usize * width + x as usize])
        }
    };
    let shadow_width = 1 + (bits % 3) as i64;
    let mut foreground_edge = false;
    for (du, dv) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
        if let Some(zn) = at(du, dv) {
            if zn > 0.0 && zn < z - jump {
                return 0.0;
            }
            if zn > z + jump {
                foreground_edge = true;
            }
        }
    }
    for du in 2..=shadow_width {
        if let Some(zn) = at(du, 0)
            && zn > 0.0
            && zn < z - jump
        {
            return 0.0;
        }
    }
    if foreground_edge && (bits >> 32).is_multiple_of(4) {
        return 0.0;
    }
    z
}

/// Round to nearest (ties to even) for `|x| < 2^22` by the float-magic trick: adding
/// and subtracting 1.5 * 2^23 drops the fraction in the hardware's rounding mode,
/// without a libm call.
#[inline]
pub(crate) fn round_fast(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0;
    (x + MAGIC) - MAGIC
}

/// Resolution of the incidence-angle table.
const ANGLE_STEPS: usize = 1024;

/// `(sigma_L(theta), theta^2 / (pi/2 - theta)^2)` tabulated over `cos theta` in
/// `[0, 1]`, so the per-pixel path needs no `acos`.
fn angle_terms() -> &'static [(f32, f32); ANGLE_STEPS + 1] {
    static TABLE: OnceLock<[(f32, f32); ANGLE_STEPS + 1]> = OnceLock::new();
    TABLE.get_or_init(|| {
        let mut t = [(0.0f32, 0.0f32); ANGLE_STEPS + 1];
        for (i, e) in t.iter_mut().enumerate() {
            let theta = (i as f32 / ANGLE_STEPS as f32).acos().min(1.5);
            let r = std::f32::consts::FRAC_PI_2 - theta;
            *e = (
                SensorNoise::lateral_sigma_native(theta),
                theta * theta / (r * r),
            );
        }
        t
    })
}

/// Counter-based random numbers: draw `k` of pixel `i` is a pure function of
/// `(seed, i, k)`, so parallel loops give the same numbers in any order.
#[derive(Debug, Clone, Copy)]
pub struct PixelRng {
    seed: u64,
}

impl PixelRng {
    /// A stream for `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            seed: splitmix(seed),
        }
    }

    /// 64 random bits for draw `k` of pixel `i`.
    #[inline]
    pub fn bits(&self, i: usize, k: u64) -> u64 {
        splitmix(
            self.seed
                ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
                ^ k.wrapping_mul(0xD1B5_4A32_D192_ED03),
        )
    }

    /// A uniform draw in `[0, 1)`.
    #[inline]
    pub fn uniform(&self, i: usize, k: u64) -> f32 {
        (self.bits(i, k) >> 40) as f32 / (1u64 << 24) as f32
    }

    /// An approximately standard normal draw: the sum of four 16-bit uniforms
    /// (Irwin-Hall), centred and scaled to unit variance (tails end at +-3.46).
    #[inline]
    pub fn gaussian(&self, i: usize, k: u64) -> f32 {
        let h = self.bits(i, k);
        let sum = (h & 0xFFFF) + ((h >> 16) & 0xFFFF) + ((h >> 32) & 0xFFFF) + (h >> 48);
        (sum as f32 / 65536.0 - 2.0) * 1.732_050_8
    }
}

/// SplitMix64: a cheap bijective mixer, used to derive independent seeds.
pub fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn fast_rounding() {
        for &(x, r) in &[
            (0.4f32, 0.0f32),
            (0.6, 1.0),
            (-0.6, -1.0),
            (2.5, 2.0),
            (869.7, 870.0),
        ] {
            assert_eq!(round_fast(x), r, "{x}");
        }
    }

    #[test]
    fn pixel_rng_moments() {
        let rng = PixelRng::new(7);
        let n = 20000;
        let g: Vec<f32> = (0..n).map(|i| rng.gaussian(i, 3)).collect();
        let mean = g.iter().sum::<f32>() / n as f32;
        let var = g.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / n as f32;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "mean {mean} var {var}"
        );
        let u: Vec<f32> = (0..n).map(|i| rng.uniform(i, 0)).collect();
        assert!(u.iter().all(|x| (0.0..1.0).contains(x)));
        assert_ne!(rng.bits(5, 0), rng.bits(5, 1));
        assert_eq!(rng.bits(5, 1), PixelRng::new(7).bits(5, 1));
    }

    #[test]
    fn axial_sigma_matches_nguyen() {
        // 1.2 mm at 0.4 m, about 1.2 + 1.9 * 2.6^2 = 14 mm at 3 m for frontal surfaces.
        assert_relative_eq!(SensorNoise::axial_sigma(0.4, 0.0), 0.0012, epsilon = 1e-7);
        assert_relative_eq!(
            SensorNoise::axial_sigma(3.0, 0.0),
            0.0012 + 0.0019 * 6.76,
            epsilon = 1e-6
        );
        assert!(SensorNoise::axial_sigma(2.0, 1.2) > SensorNoise::axial_sigma(2.0, 0.3));
        assert_relative_eq!(SensorNoise::lateral_sigma_native(0.0), 0.8);
    }

    #[test]
    fn quantization_steps_grow_quadratically() {
        let n = SensorNoise::kinect();
        for &z in &[0.5f32, 1.0, 2.0, 4.0] {
            let q = n.quantize(z);
            let step = z * z / (n.baseline * n.native_focal * n.subpixel);
            assert!(
                (q - z).abs() <= 0.5 * step * 1.05 + 1e-6,
                "z={z} q={q} step={step}"
            );
            // Idempotent on the quantized grid.
            assert_relative_eq!(n.quantize(q), q, epsilon = 1e-5);
        }
    }

    #[test]
    fn noise_free_keeps_depth_inside_range() {
        let n = SensorNoise::none();
        let depth = vec![0.3f32, 1.0, 2.5, 7.0];
        let cos = vec![1.0f32; 4];
        let out = n.apply_depth(&depth, &cos, 2, 100.0, (0.4, 6.0), 0);
        assert_eq!(out, vec![0.0, 1.0, 2.5, 0.0]);
    }

    #[test]
    fn noisy_plane_has_the_modelled_spread() {
        let n = SensorNoise {
            holes: false,
            ..SensorNoise::kinect()
        };
        let (w, h) = (64usize, 64usize);
        let z0 = 2.0f32;
        let depth = vec![z0; w * h];
        let cos = vec![1.0f32; w * h];
        let out = n.apply_depth(&depth, &cos, w, 525.0, (0.4, 6.0), 3);
        let valid: Vec<f32> = out.iter().copied().filter(|z| *z > 0.0).collect();
        assert!(valid.len() > w * h * 9 / 10);
        let mean = valid.iter().sum::<f32>() / valid.len() as f32;
        let sd =
            (valid.iter().map(|z| (z - mean).powi(2)).sum::<f32>() / valid.len() as f32).sqrt();
        let expected = SensorNoise::axial_sigma(z0, 0.0);
        assert!((mean - z0).abs() < 2e-3, "mean {mean}");
        // Quantization adds step^2 / 12 of variance.
        let step = z0 * z0 / (n.baseline * n.native_focal * n.subpixel);
        let total = (expected * expected + step * step / 12.0).sqrt();
        assert!((sd / total - 1.0).abs() < 0.15, "sd {sd}, expected {total}");
        // Same seed, same noise.
        assert_eq!(out, n.apply_depth(&depth, &cos, w, 525.0, (0.4, 6.0), 3));
    }

    #[test]
    fn edges_get_holes_on_the_background_side() {
        let n = SensorNoise {
            depth_noise: false,
            ..SensorNoise::kinect()
        };
        let (w, h) = (32usize, 8usize);
        // Foreground (1 m) on the left half, background (3 m) on the right.
        let depth: Vec<f32> = (0..w * h)
            .map(|i| if i % w < 16 { 1.0 } else { 3.0 })
            .collect();
        let cos = vec![1.0f32; w * h];
        let out = n.apply_depth(&depth, &cos, w, 100.0, (0.4, 6.0), 1);
        for v in 0..h {
            assert_eq!(
                out[v * w + 16],
                0.0,
                "background pixel next to the edge must be a hole"
            );
            assert_eq!(out[v * w + 5], 1.0);
            assert_eq!(out[v * w + 25], 3.0);
        }
    }

    #[test]
    fn dropout_rules() {
        let n = SensorNoise::kinect();
        let rng = PixelRng::new(0);
        let count = |f: &mut dyn FnMut(f32) -> bool, rng: &mut PixelRng| {
            (0..1000).filter(|&i| f(rng.uniform(i, 0))).count()
        };
        let mut rng = rng;
        assert_eq!(count(&mut |u| n.dropout(0.9, 0.3, 0.0, u), &mut rng), 0);
        assert!(count(&mut |u| n.dropout(0.9, 0.005, 0.0, u), &mut rng) > 800);
        assert!(count(&mut |u| n.dropout(0.05, 0.3, 0.0, u), &mut rng) > 800);
        assert_eq!(count(&mut |u| n.dropout(0.99, 0.3, 1.0, u), &mut rng), 1000);
        assert_eq!(
            count(
                &mut |u| SensorNoise::none().dropout(0.0, 0.0, 1.0, u),
                &mut rng
            ),
            0
        );
        assert!(
            SensorNoise {
                baseline: -1.0,
                ..n
            }
            .validate()
            .is_err()
        );
        assert!(n.validate().is_ok());
    }
}
