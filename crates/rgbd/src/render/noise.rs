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

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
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
    /// albedo, or a glossy surface seen near its mirror direction or at random.
    pub fn dropout(
        &self,
        cos_incidence: f32,
        albedo_luminance: f32,
        specular: f32,
        rng: &mut ChaCha8Rng,
    ) -> bool {
        if !self.holes {
            return false;
        }
        let u: f32 = rng.random();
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
        let d = (bf / z * self.subpixel).round().max(1.0) / self.subpixel;
        bf / d
    }

    /// Applies edge holes, lateral and axial noise and quantization to `depth` (already
    /// cleared where [`Self::dropout`] fired), then the range limits `[min, max]`.
    /// `cos_incidence` is per pixel; `fx` is the rendered focal length. Deterministic in
    /// `seed` (one generator per row, whatever the thread count).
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
            h.par_chunks_mut(width).enumerate().for_each(|(v, row)| {
                let mut rng = row_rng(seed ^ 0x00ED_6E00, v);
                for (u, o) in row.iter_mut().enumerate() {
                    *o = edge_hole(depth, width, height, u, v, &mut rng);
                }
            });
            h
        } else {
            depth.to_vec()
        };
        // The lateral spread is an angle: native pixels scale by the focal-length ratio.
        let lateral_scale = fx / self.native_focal;
        out.par_chunks_mut(width).enumerate().for_each(|(v, row)| {
            let mut rng = row_rng(seed, v);
            for (u, o) in row.iter_mut().enumerate() {
                let i = v * width + u;
                let mut z = holed[i];
                if z <= 0.0 {
                    *o = 0.0;
                    continue;
                }
                if self.depth_noise {
                    let theta = cos_incidence[i].clamp(0.0, 1.0).acos();
                    let sl = Self::lateral_sigma_native(theta) * lateral_scale;
                    let du = (sl * rng.sample::<f32, _>(StandardNormal)).round() as i64;
                    let dv = (sl * rng.sample::<f32, _>(StandardNormal)).round() as i64;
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
                    let sigma = Self::axial_sigma(z, theta);
                    z += sigma * rng.sample::<f32, _>(StandardNormal);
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
fn edge_hole(
    depth: &[f32],
    width: usize,
    height: usize,
    u: usize,
    v: usize,
    rng: &mut ChaCha8Rng,
) -> f32 {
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
    let shadow_width = 1 + (rng.random::<u32>() % 3) as i64;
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
    if foreground_edge && rng.random::<f32>() < 0.25 {
        return 0.0;
    }
    z
}

/// The generator of row `v` of a frame with `seed`.
pub(crate) fn row_rng(seed: u64, v: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(splitmix(seed ^ splitmix(v as u64 + 1)))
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
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let count = |f: &mut dyn FnMut(&mut ChaCha8Rng) -> bool, rng: &mut ChaCha8Rng| {
            (0..1000).filter(|_| f(rng)).count()
        };
        assert_eq!(count(&mut |r| n.dropout(0.9, 0.3, 0.0, r), &mut rng), 0);
        assert!(count(&mut |r| n.dropout(0.9, 0.005, 0.0, r), &mut rng) > 800);
        assert!(count(&mut |r| n.dropout(0.05, 0.3, 0.0, r), &mut rng) > 800);
        assert_eq!(count(&mut |r| n.dropout(0.99, 0.3, 1.0, r), &mut rng), 1000);
        assert_eq!(
            count(
                &mut |r| SensorNoise::none().dropout(0.0, 0.0, 1.0, r),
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
