//! Anchor refinement by Levenberg-Marquardt: exact recovery without noise, noise-level
//! residuals with noise, robustness to a bad observation, and typed errors.

use anchorreg_geometry::lm::{
    LmOptions, Observation, RobustLoss, anchor_from_depth, refine_anchor_points,
};
use anchorreg_geometry::{GeometryError, PinholeCamera, Se3, Twist};
use approx::assert_relative_eq;
use nalgebra::{Point2, Point3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

struct Setup {
    cams: Vec<PinholeCamera>,
    poses_cw: Vec<Se3>,
    truth: Vec<Point3<f64>>,
    obs: Vec<Vec<Observation>>,
    init: Vec<Point3<f64>>,
}

/// Five cameras looking at a cloud around z = 3; initial points from noisy depth in
/// frame 0.
fn setup(n: usize, pixel_noise: f64, depth_noise: f64, seed: u64) -> Setup {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cams = vec![PinholeCamera::new(525.0, 525.0, 319.5, 239.5, 640, 480).unwrap(); 5];
    let poses_cw: Vec<Se3> = (0..5)
        .map(|i| {
            let s = i as f64 - 2.0;
            Se3::exp(&Twist::new(
                0.15 * s,
                0.05 * s * s,
                0.02 * s,
                0.01 * s,
                -0.05 * s,
                0.02 * s,
            ))
        })
        .collect();
    let truth: Vec<Point3<f64>> = (0..n)
        .map(|_| {
            Point3::new(
                rng.random_range(-0.8..0.8),
                rng.random_range(-0.6..0.6),
                rng.random_range(2.0..4.0),
            )
        })
        .collect();
    let noise = Normal::new(0.0, pixel_noise.max(1e-300)).unwrap();
    let obs: Vec<Vec<Observation>> = truth
        .iter()
        .map(|x| {
            (0..5)
                .map(|i| {
                    let mut u = cams[i].project(&poses_cw[i].transform_point(x)).unwrap();
                    if pixel_noise > 0.0 {
                        u.x += noise.sample(&mut rng);
                        u.y += noise.sample(&mut rng);
                    }
                    Observation { frame: i, pixel: u }
                })
                .collect()
        })
        .collect();
    let init = truth
        .iter()
        .zip(&obs)
        .map(|(x, o)| {
            let z = poses_cw[0].transform_point(x).z
                * (1.0 + depth_noise * rng.random_range(-1.0..1.0));
            anchor_from_depth(&cams[0], &poses_cw[0], &o[0].pixel, z).unwrap()
        })
        .collect();
    Setup {
        cams,
        poses_cw,
        truth,
        obs,
        init,
    }
}

#[test]
fn recovers_points_exactly_without_pixel_noise() {
    let s = setup(40, 0.0, 0.1, 1);
    let out =
        refine_anchor_points(&s.cams, &s.poses_cw, &s.init, &s.obs, &LmOptions::default()).unwrap();
    assert_eq!(out.converged, 40);
    assert!(out.final_cost < 1e-12 * (1.0 + out.initial_cost));
    for (a, x) in out.anchors.iter().zip(&s.truth) {
        assert_relative_eq!(a.point, *x, epsilon = 1e-7);
        assert!(a.residuals.iter().all(|r| *r < 1e-6));
    }
}

#[test]
fn residuals_drop_to_the_noise_level() {
    let sigma = 0.5;
    let s = setup(60, sigma, 0.1, 2);
    let o = LmOptions {
        robust: RobustLoss::Squared,
        ..LmOptions::default()
    };
    let out = refine_anchor_points(&s.cams, &s.poses_cw, &s.init, &s.obs, &o).unwrap();
    let all: Vec<f64> = out
        .anchors
        .iter()
        .flat_map(|a| a.residuals.iter().copied())
        .collect();
    let rms = (all.iter().map(|r| r * r).sum::<f64>() / all.len() as f64).sqrt();
    // 10 residual dimensions, 3 parameters: E|r|^2 per observation = 2 sigma^2 * 7/10.
    let expected = sigma * (2.0f64 * 0.7).sqrt();
    assert!(
        (rms - expected).abs() < 0.25 * expected,
        "rms {rms} vs {expected}"
    );
    let init_err: f64 = s
        .init
        .iter()
        .zip(&s.truth)
        .map(|(a, b)| (a - b).norm())
        .sum();
    let final_err: f64 = out
        .anchors
        .iter()
        .zip(&s.truth)
        .map(|(a, b)| (a.point - b).norm())
        .sum();
    assert!(final_err < 0.2 * init_err, "{final_err} vs {init_err}");
}

#[test]
fn robust_losses_downweight_a_bad_observation() {
    let mut s = setup(30, 0.2, 0.05, 3);
    for obs in &mut s.obs {
        obs[3].pixel.x += 40.0;
    }
    let err = |o: &LmOptions| -> (f64, f64) {
        let out = refine_anchor_points(&s.cams, &s.poses_cw, &s.init, &s.obs, o).unwrap();
        let e = out
            .anchors
            .iter()
            .zip(&s.truth)
            .map(|(a, b)| (a.point - b).norm())
            .sum::<f64>()
            / 30.0;
        let w = out.anchors.iter().map(|a| a.weights[3]).sum::<f64>() / 30.0;
        (e, w)
    };
    let (plain, _) = err(&LmOptions {
        robust: RobustLoss::Squared,
        ..LmOptions::default()
    });
    let (huber, w_huber) = err(&LmOptions {
        robust: RobustLoss::Huber { delta: 1.0 },
        ..LmOptions::default()
    });
    let (cauchy, w_cauchy) = err(&LmOptions {
        robust: RobustLoss::Cauchy { scale: 1.0 },
        ..LmOptions::default()
    });
    assert!(huber < 0.5 * plain, "huber {huber} plain {plain}");
    assert!(cauchy < 0.2 * plain, "cauchy {cauchy} plain {plain}");
    assert!(w_huber < 0.1 && w_cauchy < 0.01, "{w_huber} {w_cauchy}");
}

#[test]
fn bad_input_is_a_typed_error() {
    let s = setup(3, 0.0, 0.0, 4);
    let o = LmOptions::default();
    let mut few = s.obs.clone();
    few[1].truncate(1);
    assert!(matches!(
        refine_anchor_points(&s.cams, &s.poses_cw, &s.init, &few, &o),
        Err(GeometryError::TooFewObservations {
            anchor: 1,
            found: 1,
            needed: 2
        })
    ));
    let mut bad_frame = s.obs.clone();
    bad_frame[0][0].frame = 9;
    assert!(matches!(
        refine_anchor_points(&s.cams, &s.poses_cw, &s.init, &bad_frame, &o),
        Err(GeometryError::InvalidValue { .. })
    ));
    let mut behind = s.init.clone();
    behind[2] = Point3::new(0.0, 0.0, -5.0);
    assert!(matches!(
        refine_anchor_points(&s.cams, &s.poses_cw, &behind, &s.obs, &o),
        Err(GeometryError::BehindCamera { index: 2, .. })
    ));
    let mut nan = s.obs.clone();
    nan[0][1].pixel = Point2::new(f64::NAN, 0.0);
    assert!(matches!(
        refine_anchor_points(&s.cams, &s.poses_cw, &s.init, &nan, &o),
        Err(GeometryError::NonFiniteAt { .. })
    ));
    assert!(matches!(
        refine_anchor_points(&s.cams, &s.poses_cw[..4], &s.init, &s.obs, &o),
        Err(GeometryError::LengthMismatch { .. })
    ));
    let bad_loss = LmOptions {
        robust: RobustLoss::Huber { delta: -1.0 },
        ..o
    };
    assert!(refine_anchor_points(&s.cams, &s.poses_cw, &s.init, &s.obs, &bad_loss).is_err());
    assert!(anchor_from_depth(&s.cams[0], &s.poses_cw[0], &Point2::new(1.0, 2.0), 0.0).is_err());
}

#[test]
fn joint_refinement_recovers_perturbed_poses() {
    use anchorreg_geometry::lm::refine_anchors_and_poses;
    let s = setup(40, 0.0, 0.05, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mut noisy = s.poses_cw.clone();
    for p in noisy.iter_mut().skip(2) {
        let d =
            Twist::from_fn(|i, _| rng.random_range(-1.0..1.0) * if i < 3 { 0.02 } else { 0.01 });
        *p = p.retract(&d);
    }
    // Frames 0 and 1 fixed: distinct centres remove the scale gauge.
    let o = LmOptions {
        max_iterations: 100,
        ..LmOptions::default()
    };
    let out = refine_anchors_and_poses(&s.cams, &noisy, &s.init, &s.obs, &[0, 1], &o).unwrap();
    assert!(out.converged);
    assert!(out.final_cost < 1e-10, "final cost {}", out.final_cost);
    for (a, b) in out.poses_cw.iter().zip(&s.poses_cw) {
        assert_relative_eq!(a.to_matrix4(), b.to_matrix4(), epsilon = 1e-6);
    }
    for (a, b) in out.points.iter().zip(&s.truth) {
        assert_relative_eq!(*a, *b, epsilon = 1e-6);
    }
    // Point-only refinement with the wrong poses cannot reach zero cost.
    let points_only = refine_anchor_points(&s.cams, &noisy, &s.init, &s.obs, &o).unwrap();
    assert!(points_only.final_cost > 1e3 * out.final_cost.max(1e-12));
    assert!(refine_anchors_and_poses(&s.cams, &noisy, &s.init, &s.obs, &[], &o).is_err());
    assert!(refine_anchors_and_poses(&s.cams, &noisy, &s.init, &s.obs, &[7], &o).is_err());
}
