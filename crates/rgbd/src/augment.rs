//! Training-time augmentation of RGB-D frames: a random square crop (the camera follows
//! it, so the geometry stays exact), then photometric changes to the colour (brightness,
//! contrast, a gain per channel, Gaussian blur, sensor noise) and depth noise that grows
//! with the square of the depth, as a structured-light sensor's does.
//!
//! Every draw comes from the caller's random generator, so a training step's augmentation
//! is a function of the run's seed and the step (the trainer seeds it so).
//!
//! ```
//! use anchorreg_rgbd::augment::Augmentation;
//! use anchorreg_rgbd::render::{RenderSettings, SequenceConfig, SyntheticSequence};
//! use rand::SeedableRng;
//!
//! let settings = RenderSettings::square(64)?;
//! let sequence =
//!     SyntheticSequence::generate(7, 2, &settings, &SequenceConfig::for_image(64, 64), None)?;
//! let frame = sequence.clip(&[0])?.frames.remove(0);
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
//! let augmented = Augmentation::default().apply(&frame, &mut rng)?;
//! assert!(augmented.camera.width <= 64 && augmented.camera.width == augmented.camera.height);
//! # Ok::<(), anchorreg_rgbd::RgbdError>(())
//! ```

use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::preprocess::{ColorFilter, crop_resize};
use crate::{RgbdError, RgbdFrame};

/// How strongly each frame is augmented. Every range is symmetric around "no change";
/// [`Augmentation::none`] turns everything off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Augmentation {
    /// The crop's side, as a fraction of the frame's shorter side, is drawn uniformly from
    /// `[min_crop, 1]`, its position uniformly inside the frame (1: the centred square).
    pub min_crop: f64,
    /// An offset drawn from `[-brightness, brightness]` (fraction of full scale) is added.
    pub brightness: f64,
    /// Colour is scaled around its mean by a factor from `[1 - contrast, 1 + contrast]`.
    pub contrast: f64,
    /// Each channel is scaled by its own factor from `[1 - color_gain, 1 + color_gain]`.
    pub color_gain: f64,
    /// Probability that a frame is blurred.
    pub blur_probability: f64,
    /// The blur's standard deviation in pixels, drawn from `[0.5, max_blur_sigma]`.
    pub max_blur_sigma: f64,
    /// Standard deviation of the Gaussian noise added to each colour value (fraction of
    /// full scale).
    pub color_noise: f64,
    /// Standard deviation of the depth noise at 1 m, in metres; it scales with `z^2`.
    pub depth_noise_at_1m: f64,
}

impl Default for Augmentation {
    /// Moderate settings for training on real video: crops down to 80 % of the side,
    /// +-10 % brightness, +-20 % contrast, +-10 % per channel, blur in a quarter of the
    /// frames up to 1.5 px, 2 % colour noise, 2 mm depth noise at 1 m (Kinect-like).
    fn default() -> Self {
        Self {
            min_crop: 0.8,
            brightness: 0.1,
            contrast: 0.2,
            color_gain: 0.1,
            blur_probability: 0.25,
            max_blur_sigma: 1.5,
            color_noise: 0.02,
            depth_noise_at_1m: 0.002,
        }
    }
}

impl Augmentation {
    /// No change at all (the frame comes back as its centred square).
    pub fn none() -> Self {
        Self {
            min_crop: 1.0,
            brightness: 0.0,
            contrast: 0.0,
            color_gain: 0.0,
            blur_probability: 0.0,
            max_blur_sigma: 0.5,
            color_noise: 0.0,
            depth_noise_at_1m: 0.0,
        }
    }

    /// Checks every range; the error names the field and its value.
    pub fn validate(&self) -> Result<(), RgbdError> {
        let fields = [
            ("min_crop", self.min_crop, 0.1, 1.0),
            ("brightness", self.brightness, 0.0, 1.0),
            ("contrast", self.contrast, 0.0, 1.0),
            ("color_gain", self.color_gain, 0.0, 1.0),
            ("blur_probability", self.blur_probability, 0.0, 1.0),
            ("max_blur_sigma", self.max_blur_sigma, 0.5, 10.0),
            ("color_noise", self.color_noise, 0.0, 1.0),
            ("depth_noise_at_1m", self.depth_noise_at_1m, 0.0, 0.1),
        ];
        for (name, value, low, high) in fields {
            if !(value.is_finite() && (low..=high).contains(&value)) {
                return Err(RgbdError::InvalidArgument {
                    reason: format!("augmentation {name} = {value} must lie in [{low}, {high}]"),
                });
            }
        }
        Ok(())
    }

    /// The augmented copy of `frame` (a square crop of it, with its camera).
    pub fn apply(&self, frame: &RgbdFrame, rng: &mut impl Rng) -> Result<RgbdFrame, RgbdError> {
        self.validate()?;
        let (w, h) = (frame.camera.width, frame.camera.height);
        let shorter = w.min(h);
        let fraction = uniform(rng, self.min_crop, 1.0);
        let side = ((f64::from(shorter) * fraction).round() as u32).clamp(1, shorter);
        let x0 = rng.random_range(0..=(w - side));
        let y0 = rng.random_range(0..=(h - side));
        let mut out = crop_resize(frame, x0, y0, side, side, side, side, ColorFilter::Area)?;
        let size = side as usize;
        self.photometric(&mut out.color, size, size, rng);
        self.depth_noise(&mut out.depth, rng);
        Ok(out)
    }

    fn photometric(&self, color: &mut [u8], width: usize, height: usize, rng: &mut impl Rng) {
        let offset = 255.0 * uniform(rng, -self.brightness, self.brightness);
        let contrast = uniform(rng, 1.0 - self.contrast, 1.0 + self.contrast);
        let gains = [(); 3].map(|_| uniform(rng, 1.0 - self.color_gain, 1.0 + self.color_gain));
        let sigma = (rng.random::<f64>() < self.blur_probability)
            .then(|| uniform(rng, 0.5, self.max_blur_sigma));
        let mean = color.iter().map(|v| f64::from(*v)).sum::<f64>() / color.len().max(1) as f64;
        let mut values: Vec<f64> = color
            .iter()
            .enumerate()
            .map(|(k, v)| gains[k % 3] * ((f64::from(*v) - mean) * contrast + mean) + offset)
            .collect();
        if let Some(sigma) = sigma {
            gaussian_blur_rgb(&mut values, width, height, sigma);
        }
        let noise = Normal::new(0.0, 255.0 * self.color_noise).ok();
        for (out, v) in color.iter_mut().zip(values) {
            let n = match &noise {
                Some(d) if self.color_noise > 0.0 => d.sample(rng),
                _ => 0.0,
            };
            *out = (v + n).round().clamp(0.0, 255.0) as u8;
        }
    }

    fn depth_noise(&self, depth: &mut [f32], rng: &mut impl Rng) {
        if self.depth_noise_at_1m <= 0.0 {
            return;
        }
        let Ok(unit) = Normal::new(0.0, 1.0) else {
            return;
        };
        for z in depth.iter_mut().filter(|z| **z > 0.0) {
            let zf = f64::from(*z);
            let noisy = zf + self.depth_noise_at_1m * zf * zf * unit.sample(rng);
            // Noise never turns a valid depth invalid or negative.
            *z = noisy.max(1e-3) as f32;
        }
    }
}

fn uniform(rng: &mut impl Rng, low: f64, high: f64) -> f64 {
    if high > low {
        rng.random_range(low..=high)
    } else {
        low
    }
}

/// Separable Gaussian blur of interleaved RGB values, edges clamped; radius `3 sigma`.
fn gaussian_blur_rgb(values: &mut [f64], width: usize, height: usize, sigma: f64) {
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f64> = (-radius..=radius)
        .map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f64 = kernel.iter().sum();
    let kernel: Vec<f64> = kernel.iter().map(|k| k / total).collect();
    let mut scratch = vec![0.0; values.len()];
    let pass = |src: &[f64], dst: &mut [f64], horizontal: bool| {
        for y in 0..height {
            for x in 0..width {
                for c in 0..3 {
                    let mut acc = 0.0;
                    for (k, weight) in kernel.iter().enumerate() {
                        let d = k as isize - radius;
                        let (sx, sy) = if horizontal {
                            ((x as isize + d).clamp(0, width as isize - 1) as usize, y)
                        } else {
                            (x, (y as isize + d).clamp(0, height as isize - 1) as usize)
                        };
                        acc += weight * src[(sy * width + sx) * 3 + c];
                    }
                    dst[(y * width + x) * 3 + c] = acc;
                }
            }
        }
    };
    pass(values, &mut scratch, true);
    pass(&scratch, values, false);
}

#[cfg(test)]
mod tests {
    use super::*;
    use anchorreg_geometry::PinholeCamera;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn frame(width: u32, height: u32) -> RgbdFrame {
        let n = (width * height) as usize;
        RgbdFrame {
            color: (0..3 * n).map(|k| ((k * 37) % 256) as u8).collect(),
            depth: (0..n).map(|k| if k % 7 == 0 { 0.0 } else { 2.0 }).collect(),
            camera: PinholeCamera::new(100.0, 100.0, 39.5, 29.5, width, height).unwrap(),
            pose: None,
            timestamp: 0.0,
            name: "test".into(),
        }
    }

    #[test]
    fn none_returns_the_centred_square_unchanged() {
        let f = frame(80, 60);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let out = Augmentation::none().apply(&f, &mut rng).unwrap();
        assert_eq!((out.camera.width, out.camera.height), (60, 60));
        // The crop is the only change: every pixel is the source pixel at the crop offset.
        let x0 = (f.camera.cx - out.camera.cx).round() as usize;
        assert!(x0 <= 20);
        for y in 0..60 {
            for x in 0..60 {
                let (s, d) = ((y * 80 + x + x0) * 3, (y * 60 + x) * 3);
                assert_eq!(&out.color[d..d + 3], &f.color[s..s + 3], "pixel ({x}, {y})");
                assert_eq!(out.depth[y * 60 + x], f.depth[y * 80 + x + x0]);
            }
        }
    }

    #[test]
    fn the_camera_follows_the_crop() {
        let f = frame(80, 60);
        let aug = Augmentation {
            min_crop: 0.5,
            ..Augmentation::none()
        };
        for seed in 0..20 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let out = aug.apply(&f, &mut rng).unwrap();
            let side = out.camera.width;
            assert!((30..=60).contains(&side), "seed {seed}: side {side}");
            assert_eq!(out.camera.fx, f.camera.fx);
            // The principal point moves by the crop offset, an integer inside the frame.
            let (x0, y0) = (f.camera.cx - out.camera.cx, f.camera.cy - out.camera.cy);
            assert_eq!(x0, x0.round());
            assert!(
                x0 >= 0.0 && x0 + f64::from(side) <= 80.0,
                "seed {seed}: x0 {x0}"
            );
            assert!(
                y0 >= 0.0 && y0 + f64::from(side) <= 60.0,
                "seed {seed}: y0 {y0}"
            );
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_frame_and_another_seed_another() {
        let f = frame(64, 64);
        let aug = Augmentation {
            blur_probability: 1.0,
            ..Augmentation::default()
        };
        let a = aug.apply(&f, &mut ChaCha8Rng::seed_from_u64(5)).unwrap();
        let b = aug.apply(&f, &mut ChaCha8Rng::seed_from_u64(5)).unwrap();
        let c = aug.apply(&f, &mut ChaCha8Rng::seed_from_u64(6)).unwrap();
        assert_eq!(a.color, b.color);
        assert_eq!(a.depth, b.depth);
        assert_ne!(a.color, c.color);
    }

    #[test]
    fn depth_noise_keeps_invalid_pixels_invalid_and_grows_with_depth() {
        let aug = Augmentation {
            depth_noise_at_1m: 0.01,
            ..Augmentation::none()
        };
        let mut depth: Vec<f32> = (0..20_000)
            .map(|k| match k % 3 {
                0 => 0.0,
                1 => 1.0,
                _ => 3.0,
            })
            .collect();
        aug.depth_noise(&mut depth, &mut ChaCha8Rng::seed_from_u64(2));
        let spread = |target: usize, z: f64| {
            let v: Vec<f64> = depth
                .iter()
                .enumerate()
                .filter(|(k, _)| k % 3 == target)
                .map(|(_, d)| f64::from(*d) - z)
                .collect();
            (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
        };
        assert!(depth.iter().step_by(3).all(|z| *z == 0.0));
        let (near, far) = (spread(1, 1.0), spread(2, 3.0));
        approx::assert_relative_eq!(near, 0.01, max_relative = 0.05);
        approx::assert_relative_eq!(far, 0.09, max_relative = 0.05);
    }

    #[test]
    fn blur_preserves_a_constant_image_and_smooths_an_edge() {
        let (w, h) = (16, 4);
        let mut flat = vec![100.0; w * h * 3];
        gaussian_blur_rgb(&mut flat, w, h, 1.0);
        assert!(flat.iter().all(|v| (v - 100.0).abs() < 1e-9));
        let mut edge: Vec<f64> = (0..w * h * 3)
            .map(|k| if (k / 3) % w < w / 2 { 0.0 } else { 255.0 })
            .collect();
        gaussian_blur_rgb(&mut edge, w, h, 1.0);
        let at = |x: usize| edge[x * 3];
        assert!(at(0) < 1.0 && at(w - 1) > 254.0);
        assert!(
            at(w / 2 - 1) > 40.0 && at(w / 2) < 215.0,
            "{} {}",
            at(7),
            at(8)
        );
    }

    #[test]
    fn out_of_range_settings_name_the_field() {
        let aug = Augmentation {
            contrast: f64::NAN,
            ..Augmentation::default()
        };
        let err = aug.validate().unwrap_err().to_string();
        assert!(err.contains("contrast"), "{err}");
        let err = aug
            .apply(&frame(32, 32), &mut ChaCha8Rng::seed_from_u64(0))
            .unwrap_err()
            .to_string();
        assert!(err.contains("contrast = NaN"), "{err}");
    }
}
