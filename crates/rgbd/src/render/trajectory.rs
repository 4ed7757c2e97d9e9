//! Handheld-like camera trajectories and their motion statistics.
//!
//! The camera centre and a look-at target each follow a smooth random walk: an
//! Ornstein-Uhlenbeck process on the velocity,
//! `v_{k+1} = a v_k + sigma sqrt(1 - a^2) n_k`, `a = exp(-dt / tau)`, `n_k ~ N(0, I)`,
//! with a spring that pushes them back into their regions of the room. The camera looks
//! at the target with a small random roll. The defaults are tuned so that frames 20
//! apart (at 30 fps) move like a real 3DMatch scan: median about 6-7 degrees and
//! 13-15 cm, tails to about 15 degrees and 30 cm ([`motion_statistics`] measures it).

use anchorreg_geometry::{Se3, So3};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::scene::Scene;
use crate::RgbdError;

/// Parameters of the handheld motion model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryConfig {
    /// Frame rate, frames per second.
    pub fps: f64,
    /// Stationary standard deviation of each horizontal velocity component of the
    /// camera, m/s.
    pub speed_sigma: f64,
    /// Vertical velocity as a fraction of the horizontal one.
    pub vertical_factor: f64,
    /// Correlation time of the camera velocity, seconds.
    pub velocity_time: f64,
    /// Stationary standard deviation of each velocity component of the target, m/s.
    pub target_sigma: f64,
    /// Correlation time of the target velocity, seconds.
    pub target_time: f64,
    /// Stationary standard deviation of the roll angle, radians.
    pub roll_sigma: f64,
    /// Correlation time of the roll angle, seconds.
    pub roll_time: f64,
    /// Least horizontal distance between camera and target, metres.
    pub min_target_distance: f64,
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        Self {
            fps: 30.0,
            speed_sigma: 0.185,
            vertical_factor: 0.35,
            velocity_time: 1.5,
            target_sigma: 0.36,
            target_time: 1.0,
            roll_sigma: 0.05,
            roll_time: 2.0,
            min_target_distance: 1.3,
        }
    }
}

impl TrajectoryConfig {
    fn validate(&self) -> Result<(), RgbdError> {
        let fields = [
            ("fps", self.fps),
            ("velocity_time", self.velocity_time),
            ("target_time", self.target_time),
            ("roll_time", self.roll_time),
        ];
        for (name, v) in fields {
            if !(v.is_finite() && v > 0.0) {
                return Err(RgbdError::InvalidArgument {
                    reason: format!("trajectory {name} must be positive, got {v}"),
                });
            }
        }
        let fields = [
            ("speed_sigma", self.speed_sigma),
            ("vertical_factor", self.vertical_factor),
            ("target_sigma", self.target_sigma),
            ("roll_sigma", self.roll_sigma),
            ("min_target_distance", self.min_target_distance),
        ];
        for (name, v) in fields {
            if !(v.is_finite() && v >= 0.0) {
                return Err(RgbdError::InvalidArgument {
                    reason: format!("trajectory {name} must be non-negative, got {v}"),
                });
            }
        }
        Ok(())
    }
}

/// A point with an OU velocity, kept in a box by a spring.
struct Walker {
    p: Vector3<f64>,
    v: Vector3<f64>,
    sigma: Vector3<f64>,
    a: f64,
    lo: Vector3<f64>,
    hi: Vector3<f64>,
}

impl Walker {
    fn step(&mut self, dt: f64, rng: &mut ChaCha8Rng) {
        let s = (1.0 - self.a * self.a).sqrt();
        for k in 0..3 {
            let n: f64 = StandardNormal.sample(rng);
            self.v[k] = self.a * self.v[k] + self.sigma[k] * s * n;
            // Spring back into the box, and never more than 10 cm outside it.
            let below = self.lo[k] - self.p[k];
            let above = self.p[k] - self.hi[k];
            if below > 0.0 {
                self.v[k] += 4.0 * below * dt;
            } else if above > 0.0 {
                self.v[k] -= 4.0 * above * dt;
            }
            self.p[k] += self.v[k] * dt;
            let (lo, hi) = (self.lo[k] - 0.1, self.hi[k] + 0.1);
            if self.p[k] < lo {
                self.p[k] = lo;
                self.v[k] = self.v[k].max(0.0);
            } else if self.p[k] > hi {
                self.p[k] = hi;
                self.v[k] = self.v[k].min(0.0);
            }
        }
    }
}

/// The camera-to-world pose of a camera at `eye` looking at `target` (camera axes:
/// `x` right, `y` down, `z` forward; world `z` up), rolled by `roll` radians about the
/// optical axis. Fails when the view direction is degenerate (target at the eye or
/// straight above or below it).
pub fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>, roll: f64) -> Result<Se3, RgbdError> {
    let f = target - eye;
    let norm = f.norm();
    if !norm.is_finite() || norm < 1e-9 {
        return Err(RgbdError::InvalidArgument {
            reason: format!("look-at target {target:?} coincides with the eye {eye:?}"),
        });
    }
    let f = f / norm;
    let right = f.cross(&Vector3::z());
    let rn = right.norm();
    if rn < 1e-6 {
        return Err(RgbdError::InvalidArgument {
            reason: format!("look-at direction {f:?} is vertical"),
        });
    }
    let right = right / rn;
    let down = f.cross(&right);
    let (s, c) = roll.sin_cos();
    let r2 = right * c + down * s;
    let d2 = down * c - right * s;
    let m = Matrix3::from_columns(&[r2, d2, f]);
    Ok(Se3::new(So3::from_matrix_unchecked(m), *eye))
}

/// A handheld-like trajectory of `frames` camera-to-world poses `T_wc` through `scene`,
/// deterministic in `seed`.
pub fn handheld(
    scene: &Scene,
    frames: usize,
    seed: u64,
    config: &TrajectoryConfig,
) -> Result<Vec<Se3>, RgbdError> {
    config.validate()?;
    let dt = 1.0 / config.fps;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let to64 = |v: &Vector3<f32>| v.map(f64::from);
    let (clo, chi) = (to64(&scene.camera_region.0), to64(&scene.camera_region.1));
    let (tlo, thi) = (to64(&scene.target_region.0), to64(&scene.target_region.1));
    let uniform = |lo: &Vector3<f64>, hi: &Vector3<f64>, rng: &mut ChaCha8Rng| {
        Vector3::from_fn(|k, _| {
            let u: f64 = rand::Rng::random(rng);
            lo[k] + u * (hi[k] - lo[k])
        })
    };
    let speed = Vector3::new(
        config.speed_sigma,
        config.speed_sigma,
        config.speed_sigma * config.vertical_factor,
    );
    let tspeed = Vector3::new(
        config.target_sigma,
        config.target_sigma,
        0.5 * config.target_sigma,
    );
    let mut cam = Walker {
        p: uniform(&clo, &chi, &mut rng),
        v: Vector3::zeros(),
        sigma: speed,
        a: (-dt / config.velocity_time).exp(),
        lo: clo,
        hi: chi,
    };
    let mut target = Walker {
        p: uniform(&tlo, &thi, &mut rng),
        v: Vector3::zeros(),
        sigma: tspeed,
        a: (-dt / config.target_time).exp(),
        lo: tlo,
        hi: thi,
    };
    let roll_a = (-dt / config.roll_time).exp();
    let mut roll = 0.0f64;
    let warmup = (3.0 * config.velocity_time.max(config.target_time) * config.fps) as usize;
    let mut poses = Vec::with_capacity(frames);
    for k in 0..warmup + frames {
        cam.step(dt, &mut rng);
        target.step(dt, &mut rng);
        // Keep the target far enough for a stable view direction.
        let mut h = target.p - cam.p;
        h.z = 0.0;
        let d = h.norm();
        if d < config.min_target_distance {
            let dir = if d > 1e-6 { h / d } else { Vector3::x() };
            let moved = cam.p + dir * config.min_target_distance;
            target.p.x = moved.x;
            target.p.y = moved.y;
        }
        let n: f64 = StandardNormal.sample(&mut rng);
        roll = roll_a * roll + config.roll_sigma * (1.0 - roll_a * roll_a).sqrt() * n;
        if k >= warmup {
            poses.push(look_at(&cam.p, &target.p, roll)?);
        }
    }
    Ok(poses)
}

/// Motion between frames a fixed gap apart.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MotionStats {
    /// The frame gap.
    pub gap: usize,
    /// Number of frame pairs measured.
    pub pairs: usize,
    /// Median relative rotation angle, degrees.
    pub median_rotation_deg: f64,
    /// Median relative translation, metres.
    pub median_translation_m: f64,
    /// 90th percentile of the rotation angle, degrees.
    pub p90_rotation_deg: f64,
    /// 90th percentile of the translation, metres.
    pub p90_translation_m: f64,
    /// Largest rotation angle, degrees.
    pub max_rotation_deg: f64,
    /// Largest translation, metres.
    pub max_translation_m: f64,
}

/// The rotation angle of `T_ij = inv(T_wc_j) T_wc_i` (degrees) and its translation norm
/// (metres) for every pair `(i, i + gap)` of `poses` (camera-to-world), summarised.
/// Fails when there is no pair.
pub fn motion_statistics(poses: &[Se3], gap: usize) -> Result<MotionStats, RgbdError> {
    if gap == 0 || poses.len() <= gap {
        return Err(RgbdError::InvalidArgument {
            reason: format!(
                "need more than gap = {gap} poses (and gap > 0), got {}",
                poses.len()
            ),
        });
    }
    let mut rot = Vec::with_capacity(poses.len() - gap);
    let mut trans = Vec::with_capacity(poses.len() - gap);
    for i in 0..poses.len() - gap {
        let rel = Se3::relative(&poses[i], &poses[i + gap]);
        let cos = ((rel.rotation.matrix().trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
        rot.push(cos.acos().to_degrees());
        trans.push(rel.translation.norm());
    }
    let summary = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        (q(0.5), q(0.9), v[v.len() - 1])
    };
    let pairs = rot.len();
    let (mr, pr, xr) = summary(rot);
    let (mt, pt, xt) = summary(trans);
    Ok(MotionStats {
        gap,
        pairs,
        median_rotation_deg: mr,
        median_translation_m: mt,
        p90_rotation_deg: pr,
        p90_translation_m: pt,
        max_rotation_deg: xr,
        max_translation_m: xt,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::scene::SceneConfig;
    use approx::assert_relative_eq;

    #[test]
    fn look_at_points_the_optical_axis_at_the_target() {
        let eye = Vector3::new(1.0, 2.0, 1.5);
        let target = Vector3::new(3.0, 1.0, 0.5);
        let pose = look_at(&eye, &target, 0.1).unwrap();
        let r = pose.rotation.matrix();
        assert_relative_eq!((r.transpose() * r), Matrix3::identity(), epsilon = 1e-12);
        assert_relative_eq!(r.determinant(), 1.0, epsilon = 1e-12);
        let in_cam = pose.inverse().transform_point(&target.into());
        assert_relative_eq!(in_cam.x, 0.0, epsilon = 1e-12);
        assert_relative_eq!(in_cam.y, 0.0, epsilon = 1e-12);
        assert!(in_cam.z > 0.0);
        // Without roll the camera's y axis (down) points down in the world.
        let level = look_at(&eye, &Vector3::new(3.0, 2.0, 1.5), 0.0).unwrap();
        assert_relative_eq!(
            level.rotation.matrix().column(1).into_owned(),
            -Vector3::z(),
            epsilon = 1e-12
        );
        assert!(look_at(&eye, &eye, 0.0).is_err());
        assert!(look_at(&eye, &(eye + Vector3::z()), 0.0).is_err());
    }

    #[test]
    fn trajectory_is_deterministic_and_stays_in_the_room() {
        let scene = Scene::generate(
            3,
            &SceneConfig {
                texture_size: 16,
                ..SceneConfig::default()
            },
            None,
        )
        .unwrap();
        let cfg = TrajectoryConfig::default();
        let a = handheld(&scene, 300, 9, &cfg).unwrap();
        let b = handheld(&scene, 300, 9, &cfg).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.len(), 300);
        let (lo, hi) = scene.camera_region;
        for p in &a {
            for k in 0..3 {
                assert!(p.translation[k] >= f64::from(lo[k]) - 0.1 - 1e-9);
                assert!(p.translation[k] <= f64::from(hi[k]) + 0.1 + 1e-9);
            }
        }
        assert!(motion_statistics(&a, 0).is_err());
        assert!(motion_statistics(&a[..5], 20).is_err());
    }
}
