//! Weighted Kabsch: exact recovery from noiseless points (property test), graceful
//! degradation with noise and outliers, near-pi rotations, and the VJP in the
//! rotation-only and translation-only directions against finite differences.

use anchorreg_geometry::kabsch::{kabsch, weighted_residual};
use anchorreg_geometry::numdiff::{example_twists, gradient};
use anchorreg_geometry::{PoseGrad, Se3, Twist};
use approx::assert_relative_eq;
use nalgebra::{Matrix3, Point3, Vector3};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn cloud(rng: &mut ChaCha8Rng, n: usize) -> Vec<Point3<f64>> {
    (0..n)
        .map(|_| {
            Point3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(0.5..4.0),
            )
        })
        .collect()
}

fn rotation_error_deg(a: &Se3, b: &Se3) -> f64 {
    (a.rotation.inverse() * b.rotation).angle().to_degrees()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn recovers_a_random_transform_from_noiseless_points(
        v in prop::array::uniform3(-3.0f64..3.0),
        w in prop::array::uniform3(-1.8f64..1.8),
        seed in 0u64..1000,
        n in 3usize..40,
    ) {
        let truth = Se3::exp(&Twist::new(v[0], v[1], v[2], w[0], w[1], w[2]));
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let src = cloud(&mut rng, n);
        let dst: Vec<_> = src.iter().map(|p| truth.transform_point(p)).collect();
        let weights: Vec<f64> = (0..n).map(|_| rng.random_range(0.05..3.0)).collect();
        let sol = kabsch(&src, &dst, &weights).unwrap();
        prop_assert!((sol.pose.to_matrix4() - truth.to_matrix4()).norm() < 1e-9);
        // Three points are planar (sigma_3 = 0): then the sign of det(U V^T) is arbitrary
        // and the fix is a no-op on R. Otherwise no reflection must be needed.
        let planar = sol.singular_values[2] <= 1e-9 * sol.singular_values[0];
        prop_assert!(!sol.reflected || planar);
    }
}

#[test]
fn recovers_near_pi_and_near_identity_rotations() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let src = cloud(&mut rng, 30);
    let w = vec![1.0; 30];
    for xi in example_twists() {
        let truth = Se3::exp(&xi);
        let dst: Vec<_> = src.iter().map(|p| truth.transform_point(p)).collect();
        let sol = kabsch(&src, &dst, &w).unwrap();
        assert_relative_eq!(sol.pose.to_matrix4(), truth.to_matrix4(), epsilon = 1e-10);
    }
}

#[test]
fn error_grows_gracefully_with_noise() {
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let truth = Se3::exp(&Twist::new(0.3, -0.2, 0.1, 0.3, 0.5, -0.4));
    let src = cloud(&mut rng, 500);
    let w = vec![1.0; 500];
    let mut previous = 0.0;
    for &sigma in &[1e-4, 1e-3, 1e-2, 5e-2] {
        let noise = Normal::new(0.0, sigma).unwrap();
        let dst: Vec<_> = src
            .iter()
            .map(|p| truth.transform_point(p) + Vector3::from_fn(|_, _| noise.sample(&mut rng)))
            .collect();
        let sol = kabsch(&src, &dst, &w).unwrap();
        let rot = rotation_error_deg(&sol.pose, &truth);
        let trans = (sol.pose.translation - truth.translation).norm();
        // Errors scale like sigma / sqrt(n) times the lever arm: a generous bound.
        assert!(
            rot < 50.0 * sigma.to_degrees() / (500f64).sqrt() + 1e-9,
            "rot {rot} at {sigma}"
        );
        assert!(
            trans < 50.0 * sigma / (500f64).sqrt() * 4.0,
            "trans {trans} at {sigma}"
        );
        assert!(rot >= previous * 0.1);
        previous = rot;
        // The estimate fits at least as well as the truth.
        let fit = weighted_residual(&sol.pose, &src, &dst, &w).unwrap();
        let truth_fit = weighted_residual(&truth, &src, &dst, &w).unwrap();
        assert!(fit <= truth_fit + 1e-12);
    }
}

#[test]
fn outliers_degrade_the_estimate_and_zero_weights_remove_them() {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let truth = Se3::exp(&Twist::new(-0.5, 0.2, 0.4, -0.2, 0.9, 0.1));
    let src = cloud(&mut rng, 200);
    let mut dst: Vec<_> = src.iter().map(|p| truth.transform_point(p)).collect();
    let mut w = vec![1.0; 200];
    for k in 0..10 {
        dst[k * 20] = Point3::new(
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
            3.0,
        );
    }
    let with_outliers = kabsch(&src, &dst, &w).unwrap();
    let rot = rotation_error_deg(&with_outliers.pose, &truth);
    assert!(
        rot > 1e-3 && rot < 30.0,
        "5% outliers moved the rotation by {rot} deg"
    );
    for k in 0..10 {
        w[k * 20] = 0.0;
    }
    let clean = kabsch(&src, &dst, &w).unwrap();
    assert_relative_eq!(clean.pose.to_matrix4(), truth.to_matrix4(), epsilon = 1e-10);
}

#[test]
fn vjp_of_a_registration_loss_matches_finite_differences() {
    // L = sum_k w_k |T(x_k) - y_k|^2 evaluated at the Kabsch pose, differentiated only
    // through the pose (the paper's registration loss with the pose held as a function).
    let mut rng = ChaCha8Rng::seed_from_u64(24);
    let truth = Se3::exp(&Twist::new(0.1, 0.2, 0.3, 2.9, 0.1, -0.1));
    let src = cloud(&mut rng, 12);
    let dst: Vec<_> = src
        .iter()
        .map(|p| {
            truth.transform_point(p) + Vector3::from_fn(|_, _| 0.05 * rng.random_range(-1.0..1.0))
        })
        .collect();
    let w: Vec<f64> = (0..12).map(|_| rng.random_range(0.2..1.5)).collect();
    let probe: Vec<_> = cloud(&mut rng, 4);
    let loss = |pose: &Se3| -> f64 {
        probe
            .iter()
            .map(|p| pose.transform_point(p).coords.norm_squared())
            .sum()
    };
    let sol = kabsch(&src, &dst, &w).unwrap();
    let mut g = PoseGrad::zeros();
    for p in &probe {
        let y = sol.pose.transform_point(p).coords;
        let (gp, _) = sol.pose.transform_point_vjp(p, &(2.0 * y));
        g += gp;
    }
    let grad = sol.vjp(&src, &dst, &w, &g).unwrap();
    let fd_w = gradient(|x| loss(&kabsch(&src, &dst, x).unwrap().pose), &w, 1e-6);
    for k in 0..12 {
        assert_relative_eq!(grad.d_weights[k], fd_w[k], epsilon = 1e-6);
    }
    let flat: Vec<f64> = dst.iter().flat_map(|p| p.coords.iter().copied()).collect();
    let fd_dst = gradient(
        |x| {
            let d: Vec<_> = (0..12)
                .map(|k| Point3::new(x[3 * k], x[3 * k + 1], x[3 * k + 2]))
                .collect();
            loss(&kabsch(&src, &d, &w).unwrap().pose)
        },
        &flat,
        1e-6,
    );
    for k in 0..12 {
        for c in 0..3 {
            assert_relative_eq!(grad.d_dst[k][c], fd_dst[3 * k + c], epsilon = 1e-6);
        }
    }
}

#[test]
fn vjp_matches_finite_differences_over_the_example_rotations() {
    // dL/dw for a generic linear loss, at near-identity and near-pi relative rotations.
    let mut rng = ChaCha8Rng::seed_from_u64(25);
    let src = cloud(&mut rng, 6);
    let w: Vec<f64> = (0..6).map(|_| rng.random_range(0.3..1.5)).collect();
    for xi in example_twists() {
        let truth = Se3::exp(&xi);
        let dst: Vec<_> = src
            .iter()
            .map(|p| {
                truth.transform_point(p)
                    + Vector3::from_fn(|_, _| 0.02 * rng.random_range(-1.0..1.0))
            })
            .collect();
        let g = PoseGrad {
            d_rotation: Matrix3::from_fn(|_, _| rng.random_range(-1.0..1.0)),
            d_translation: Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)),
        };
        let pair = |p: &Se3| {
            g.d_rotation.component_mul(p.rotation.matrix()).sum()
                + g.d_translation.dot(&p.translation)
        };
        let sol = kabsch(&src, &dst, &w).unwrap();
        let grad = sol.vjp(&src, &dst, &w, &g).unwrap();
        let fd_w = gradient(|x| pair(&kabsch(&src, &dst, x).unwrap().pose), &w, 1e-6);
        for k in 0..6 {
            assert_relative_eq!(grad.d_weights[k], fd_w[k], epsilon = 1e-6);
        }
        let flat: Vec<f64> = src.iter().flat_map(|p| p.coords.iter().copied()).collect();
        let fd_src = gradient(
            |x| {
                let s: Vec<_> = (0..6)
                    .map(|k| Point3::new(x[3 * k], x[3 * k + 1], x[3 * k + 2]))
                    .collect();
                pair(&kabsch(&s, &dst, &w).unwrap().pose)
            },
            &flat,
            1e-6,
        );
        for k in 0..6 {
            for c in 0..3 {
                assert_relative_eq!(grad.d_src[k][c], fd_src[3 * k + c], epsilon = 1e-6);
            }
        }
    }
}

#[test]
fn gradient_stays_finite_at_a_repeated_signed_singular_value() {
    // A planar source mirrored onto itself: det(U V^T) < 0 and sigma_2 = sigma_3 is
    // approached; the clamp keeps the gradient finite.
    let src = vec![
        Point3::new(1.0, 0.0, 0.0),
        Point3::new(-1.0, 0.0, 0.0),
        Point3::new(0.0, 1.0, 0.0),
        Point3::new(0.0, -1.0, 0.0),
        Point3::new(0.0, 0.0, 1.0),
        Point3::new(0.0, 0.0, -1.0),
    ];
    let dst: Vec<_> = src.iter().map(|p| -p).collect();
    let w = vec![1.0; 6];
    let sol = kabsch(&src, &dst, &w).unwrap();
    let g = PoseGrad {
        d_rotation: Matrix3::from_fn(|r, c| (r + 2 * c) as f64 - 2.0),
        d_translation: Vector3::new(1.0, -1.0, 0.5),
    };
    let grad = sol.vjp(&src, &dst, &w, &g).unwrap();
    assert!(
        grad.d_src
            .iter()
            .chain(&grad.d_dst)
            .all(|v| v.iter().all(|c| c.is_finite()))
    );
    assert!(grad.d_weights.iter().all(|c| c.is_finite()));
    assert!((sol.pose.rotation.matrix().determinant() - 1.0).abs() < 1e-12);
}
