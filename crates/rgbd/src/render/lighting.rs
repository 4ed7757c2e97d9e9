//! Per-frame lighting and exposure: the camera's auto-exposure and white balance drift,
//! each light's brightness drifts, and now and then a light is dimmed or brightened
//! abruptly (a lamp switched, a cloud). All drifts are Ornstein-Uhlenbeck processes in
//! log space, deterministic in the seed.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::texture::Rgb;

/// The lighting of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameLighting {
    /// Exposure multiplier applied to the radiance before the tone curve.
    pub exposure: f32,
    /// Multiplier of each scene light's intensity.
    pub light_gains: Vec<f32>,
    /// Multiplier of the ambient term.
    pub ambient_gain: f32,
    /// Per-channel white-balance gains.
    pub white_balance: Rgb,
}

impl FrameLighting {
    /// Neutral lighting for `lights` lights: every gain 1.
    pub fn neutral(lights: usize) -> Self {
        Self {
            exposure: 1.0,
            light_gains: vec![1.0; lights],
            ambient_gain: 1.0,
            white_balance: [1.0; 3],
        }
    }
}

/// One OU step in log space with stationary deviation `sigma` and coefficient `a`.
fn ou(x: f64, a: f64, sigma: f64, rng: &mut ChaCha8Rng) -> f64 {
    let n: f64 = StandardNormal.sample(rng);
    a * x + sigma * (1.0 - a * a).sqrt() * n
}

/// The lighting of `frames` consecutive frames of a scene with `lights` lights.
/// `variation` scales every drift (`0` gives [`FrameLighting::neutral`] throughout).
pub fn schedule(lights: usize, frames: usize, seed: u64, variation: f64) -> Vec<FrameLighting> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let a_exposure = (-1.0f64 / 45.0).exp();
    let a_light = (-1.0f64 / 90.0).exp();
    let a_wb = (-1.0f64 / 120.0).exp();
    let mut log_exposure = 0.0f64;
    let mut log_gains = vec![0.0f64; lights];
    let mut steps = vec![0.0f64; lights];
    let mut log_ambient = 0.0f64;
    let mut log_wb = [0.0f64; 3];
    let mut out = Vec::with_capacity(frames);
    for _ in 0..frames {
        log_exposure = ou(log_exposure, a_exposure, 0.15 * variation, &mut rng);
        log_ambient = ou(log_ambient, a_light, 0.1 * variation, &mut rng);
        for (g, s) in log_gains.iter_mut().zip(steps.iter_mut()) {
            *g = ou(*g, a_light, 0.12 * variation, &mut rng);
            if variation > 0.0 && rng.random::<f64>() < 0.004 {
                *s = if *s == 0.0 {
                    rng.random_range(-1.0..-0.3) * variation
                } else {
                    0.0
                };
            }
        }
        for c in &mut log_wb {
            *c = ou(*c, a_wb, 0.03 * variation, &mut rng);
        }
        out.push(FrameLighting {
            exposure: log_exposure.exp() as f32,
            light_gains: log_gains
                .iter()
                .zip(&steps)
                .map(|(g, s)| (g + s).exp() as f32)
                .collect(),
            ambient_gain: log_ambient.exp() as f32,
            white_balance: [
                log_wb[0].exp() as f32,
                log_wb[1].exp() as f32,
                log_wb[2].exp() as f32,
            ],
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_drifts_smoothly_and_is_reproducible() {
        let s = schedule(3, 600, 4, 1.0);
        assert_eq!(s, schedule(3, 600, 4, 1.0));
        let exposures: Vec<f32> = s.iter().map(|f| f.exposure).collect();
        let (lo, hi) = exposures
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &e| (a.min(e), b.max(e)));
        assert!(hi / lo > 1.1, "exposure should vary, got {lo}..{hi}");
        assert!(lo > 0.3 && hi < 3.0);
        for w in exposures.windows(2) {
            assert!(
                (w[1] / w[0] - 1.0).abs() < 0.2,
                "exposure jumped {} -> {}",
                w[0],
                w[1]
            );
        }
        let flat = schedule(2, 10, 4, 0.0);
        assert!(flat.iter().all(|f| *f == FrameLighting::neutral(2)));
    }
}
