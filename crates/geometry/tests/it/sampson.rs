//! The geometric cost: zero on exact matches, agreement with the geometric distance for
//! small offsets, the small-baseline fallback, typed errors, and its VJP against central
//! finite differences (pose entries, pixels and points) in both branches.

use anchorreg_geometry::numdiff::gradient;
use anchorreg_geometry::sampson::{
    CostKind, SampsonOptions, fundamental_matrix, geometric_cost, geometric_cost_matrix,
    geometric_cost_matrix_vjp, geometric_cost_vjp, reprojection_error, sampson_distance,
    sampson_error,
};
use anchorreg_geometry::so3::So3;
use anchorreg_geometry::{GeometryError, PinholeCamera, Se3, Twist};
use approx::assert_relative_eq;
use nalgebra::{Matrix3, Point2, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn cams() -> (PinholeCamera, PinholeCamera) {
    (
        PinholeCamera::new(525.0, 520.0, 319.5, 239.5, 640, 480).unwrap(),
        PinholeCamera::new(480.0, 482.0, 310.0, 245.0, 640, 480).unwrap(),
    )
}

struct Scene {
    x_r: Vec<Point3<f64>>,
    u_r: Vec<Point2<f64>>,
    u_s: Vec<Point2<f64>>,
}

fn scene(t_ij: &Se3, n: usize, noise: f64, seed: u64) -> Scene {
    let (ci, cj) = cams();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let x_r: Vec<_> = (0..n)
        .map(|_| {
            Point3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-0.8..0.8),
                rng.random_range(1.5..4.0),
            )
        })
        .collect();
    let u_r = x_r.iter().map(|p| ci.project(p).unwrap()).collect();
    let u_s = x_r
        .iter()
        .map(|p| {
            let mut u = cj.project(&t_ij.transform_point(p)).unwrap();
            u.x += noise * rng.random_range(-1.0..1.0);
            u.y += noise * rng.random_range(-1.0..1.0);
            u
        })
        .collect();
    Scene { x_r, u_r, u_s }
}

fn pose() -> Se3 {
    Se3::exp(&Twist::new(0.25, -0.05, 0.1, 0.05, -0.15, 0.08))
}

#[test]
fn exact_matches_cost_zero_and_f_is_unit_norm_independent() {
    let (ci, cj) = cams();
    let t = pose();
    let s = scene(&t, 20, 0.0, 1);
    let cost = geometric_cost(
        &t,
        &ci,
        &cj,
        &s.u_r,
        &s.u_s,
        Some(&s.x_r),
        &SampsonOptions::default(),
    )
    .unwrap();
    assert_eq!(cost.kind, CostKind::Sampson);
    for e in &cost.errors {
        assert!(*e < 1e-16, "{e}");
    }
    // Scale invariance: the unnormalized F gives the same error.
    let s2 = scene(&t, 5, 3.0, 2);
    let f0 = fundamental_matrix(&t, &ci, &cj);
    let c = geometric_cost(
        &t,
        &ci,
        &cj,
        &s2.u_r,
        &s2.u_s,
        None,
        &SampsonOptions::default(),
    )
    .unwrap();
    for k in 0..5 {
        assert_relative_eq!(
            sampson_error(&(1e4 * f0), &s2.u_r[k], &s2.u_s[k]),
            c.errors[k],
            max_relative = 1e-10
        );
    }
}

#[test]
fn sampson_approximates_the_squared_distance_to_the_epipolar_line() {
    // Moving u_s by delta perpendicular to its epipolar line: the exact geometric error
    // (optimal correction split over both images) is at most delta^2 and close to it
    // when frame i's line is less sensitive.
    let (ci, cj) = cams();
    let t = pose();
    let s = scene(&t, 10, 0.0, 3);
    let f0 = fundamental_matrix(&t, &ci, &cj);
    for k in 0..10 {
        let ur = Vector3::new(s.u_r[k].x, s.u_r[k].y, 1.0);
        let l = f0 * ur;
        let nrm = Vector3::new(l.x, l.y, 0.0).normalize();
        let delta = 1.5;
        let us = Point2::new(s.u_s[k].x + delta * nrm.x, s.u_s[k].y + delta * nrm.y);
        let e = sampson_error(&f0, &s.u_r[k], &us);
        assert!(
            e <= delta * delta * (1.0 + 1e-9) && e > 0.1 * delta * delta,
            "{e}"
        );
        // The signed distance is its root, with the side of the line as its sign.
        let signed = sampson_distance(&f0, &s.u_r[k], &us).unwrap();
        assert_relative_eq!(signed * signed, e, max_relative = 1e-10);
        let mirrored = Point2::new(s.u_s[k].x - delta * nrm.x, s.u_s[k].y - delta * nrm.y);
        assert!(signed * sampson_distance(&f0, &s.u_r[k], &mirrored).unwrap() < 0.0);
    }
}

#[test]
fn small_baseline_falls_back_to_the_reprojection_error() {
    let (ci, cj) = cams();
    let t = Se3::new(
        So3::exp(&Vector3::new(0.0, 0.2, 0.05)),
        Vector3::new(2e-4, 0.0, 0.0),
    );
    let s = scene(&t, 8, 2.0, 4);
    let opts = SampsonOptions::default();
    let cost = geometric_cost(&t, &ci, &cj, &s.u_r, &s.u_s, Some(&s.x_r), &opts).unwrap();
    assert_eq!(cost.kind, CostKind::Reprojection);
    for k in 0..8 {
        let expected = reprojection_error(&t, &cj, &s.x_r[k], &s.u_s[k], opts.min_depth);
        assert_relative_eq!(cost.errors[k], expected);
        assert!(cost.errors[k] <= 2.0 * 2.0 * 2.0 + 1e-9);
    }
    assert!(matches!(
        geometric_cost(&t, &ci, &cj, &s.u_r, &s.u_s, None, &opts),
        Err(GeometryError::InvalidValue { .. })
    ));
}

#[test]
fn dense_matrix_matches_the_pairwise_costs() {
    let (ci, cj) = cams();
    let opts = SampsonOptions::default();
    for t in [
        pose(),
        Se3::new(So3::exp(&Vector3::new(0.1, 0.0, 0.0)), Vector3::zeros()),
    ] {
        let s = scene(&t, 6, 1.0, 5);
        let m =
            geometric_cost_matrix(&t, &ci, &cj, &s.u_r, &s.u_s[..4], Some(&s.x_r), &opts).unwrap();
        assert_eq!(m.errors.len(), 24);
        for r in 0..6 {
            for c in 0..4 {
                let single = geometric_cost(
                    &t,
                    &ci,
                    &cj,
                    &s.u_r[r..r + 1],
                    &s.u_s[c..c + 1],
                    Some(&s.x_r[r..r + 1]),
                    &opts,
                )
                .unwrap();
                assert_eq!(single.kind, m.kind);
                assert_relative_eq!(m.errors[r * 4 + c], single.errors[0], max_relative = 1e-12);
            }
        }
    }
}

#[test]
fn bad_input_is_a_typed_error() {
    let (ci, cj) = cams();
    let t = pose();
    let s = scene(&t, 4, 0.0, 6);
    let o = SampsonOptions::default();
    assert!(matches!(
        geometric_cost(&t, &ci, &cj, &s.u_r, &s.u_s[..3], None, &o),
        Err(GeometryError::LengthMismatch { .. })
    ));
    assert!(matches!(
        geometric_cost(&t, &ci, &cj, &s.u_r, &s.u_s, Some(&s.x_r[..2]), &o),
        Err(GeometryError::LengthMismatch { .. })
    ));
    let mut bad = s.u_s.clone();
    bad[1].x = f64::NAN;
    assert!(matches!(
        geometric_cost(&t, &ci, &cj, &s.u_r, &bad, None, &o),
        Err(GeometryError::NonFiniteAt { index: 1, .. })
    ));
    let nan_pose = Se3::new(t.rotation, Vector3::new(f64::NAN, 0.0, 0.0));
    assert!(matches!(
        geometric_cost(&nan_pose, &ci, &cj, &s.u_r, &s.u_s, None, &o),
        Err(GeometryError::NonFinite { .. })
    ));
    assert!(matches!(
        geometric_cost_vjp(&t, &ci, &cj, &s.u_r, &s.u_s, None, &o, &[1.0; 3]),
        Err(GeometryError::LengthMismatch { .. })
    ));
}

fn pose_from(x: &[f64]) -> Se3 {
    Se3::new(
        So3::from_matrix_unchecked(Matrix3::from_row_slice(&x[..9])),
        Vector3::new(x[9], x[10], x[11]),
    )
}

fn pose_params(t: &Se3) -> Vec<f64> {
    let mut v: Vec<f64> = t.rotation.matrix().transpose().as_slice().to_vec();
    v.extend_from_slice(t.translation.as_slice());
    v
}

fn check_vjp(t: &Se3, s: &Scene, seed: u64) {
    let (ci, cj) = cams();
    let o = SampsonOptions::default();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = s.u_r.len();
    let g: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let loss = |t: &Se3, ur: &[Point2<f64>], us: &[Point2<f64>], x: &[Point3<f64>]| -> f64 {
        let c = geometric_cost(t, &ci, &cj, ur, us, Some(x), &o).unwrap();
        c.errors.iter().zip(&g).map(|(e, g)| e * g).sum()
    };
    let grad = geometric_cost_vjp(t, &ci, &cj, &s.u_r, &s.u_s, Some(&s.x_r), &o, &g).unwrap();
    let scale = 1.0 + grad.pose.d_rotation.norm() + grad.pose.d_translation.norm();
    let fd_pose = gradient(
        |x| loss(&pose_from(x), &s.u_r, &s.u_s, &s.x_r),
        &pose_params(t),
        1e-7,
    );
    for k in 0..9 {
        let (r, c) = (k / 3, k % 3);
        assert_relative_eq!(
            grad.pose.d_rotation[(r, c)],
            fd_pose[k],
            epsilon = 1e-5 * scale
        );
    }
    for k in 0..3 {
        assert_relative_eq!(
            grad.pose.d_translation[k],
            fd_pose[9 + k],
            epsilon = 1e-5 * scale
        );
    }
    let flat2 = |p: &[Point2<f64>]| p.iter().flat_map(|q| [q.x, q.y]).collect::<Vec<_>>();
    let un2 = |x: &[f64]| {
        (0..n)
            .map(|k| Point2::new(x[2 * k], x[2 * k + 1]))
            .collect::<Vec<_>>()
    };
    let fd_ur = gradient(|x| loss(t, &un2(x), &s.u_s, &s.x_r), &flat2(&s.u_r), 1e-5);
    let fd_us = gradient(|x| loss(t, &s.u_r, &un2(x), &s.x_r), &flat2(&s.u_s), 1e-5);
    let flat3: Vec<f64> = s
        .x_r
        .iter()
        .flat_map(|p| p.coords.iter().copied())
        .collect();
    let fd_x = gradient(
        |x| {
            loss(
                t,
                &s.u_r,
                &s.u_s,
                &(0..n)
                    .map(|k| Point3::new(x[3 * k], x[3 * k + 1], x[3 * k + 2]))
                    .collect::<Vec<_>>(),
            )
        },
        &flat3,
        1e-6,
    );
    for k in 0..n {
        for c in 0..2 {
            assert_relative_eq!(grad.d_u_r[k][c], fd_ur[2 * k + c], epsilon = 1e-6);
            assert_relative_eq!(grad.d_u_s[k][c], fd_us[2 * k + c], epsilon = 1e-6);
        }
        for c in 0..3 {
            assert_relative_eq!(grad.d_x_r[k][c], fd_x[3 * k + c], epsilon = 1e-4);
        }
    }
}

#[test]
fn sampson_vjp_matches_finite_differences() {
    let t = pose();
    check_vjp(&t, &scene(&t, 6, 4.0, 7), 8);
    // Near-pi relative rotation with a long baseline.
    let t2 = Se3::new(
        So3::exp(&Vector3::new(0.0, std::f64::consts::PI - 1e-3, 0.0)),
        Vector3::new(0.5, 0.1, 6.0),
    );
    let (_, cj) = cams();
    let mut s = scene(&Se3::identity(), 6, 0.0, 9);
    // Points in front of both cameras: frame j looks back at them from behind.
    s.u_s = s
        .x_r
        .iter()
        .map(|p| {
            let q = t2.transform_point(p);
            let mut u = cj.project(&q).unwrap();
            u.x += 2.0;
            u
        })
        .collect();
    check_vjp(&t2, &s, 10);
}

#[test]
fn reprojection_vjp_matches_finite_differences() {
    let t = Se3::new(
        So3::exp(&Vector3::new(0.05, -0.1, 0.02)),
        Vector3::new(1e-4, -2e-4, 0.0),
    );
    check_vjp(&t, &scene(&t, 6, 3.0, 11), 12);
}

#[test]
fn dense_matrix_vjp_matches_finite_differences() {
    let (ci, cj) = cams();
    let o = SampsonOptions::default();
    let small = Se3::new(
        So3::exp(&Vector3::new(0.1, 0.0, 0.0)),
        Vector3::new(1e-4, 0.0, 0.0),
    );
    for t in [pose(), small] {
        let s = scene(&t, 4, 2.0, 13);
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let g: Vec<f64> = (0..12).map(|_| rng.random_range(-1.0..1.0)).collect();
        let us = &s.u_s[..3];
        let loss = |t: &Se3, ur: &[Point2<f64>], us: &[Point2<f64>]| -> f64 {
            let c = geometric_cost_matrix(t, &ci, &cj, ur, us, Some(&s.x_r), &o).unwrap();
            c.errors.iter().zip(&g).map(|(e, g)| e * g).sum()
        };
        let grad =
            geometric_cost_matrix_vjp(&t, &ci, &cj, &s.u_r, us, Some(&s.x_r), &o, &g).unwrap();
        assert_eq!(
            (grad.d_u_r.len(), grad.d_u_s.len(), grad.d_x_r.len()),
            (4, 3, 4)
        );
        let scale = 1.0 + grad.pose.d_rotation.norm() + grad.pose.d_translation.norm();
        let fd = gradient(|x| loss(&pose_from(x), &s.u_r, us), &pose_params(&t), 1e-7);
        for k in 0..3 {
            assert_relative_eq!(
                grad.pose.d_translation[k],
                fd[9 + k],
                epsilon = 1e-5 * scale
            );
        }
        let flat: Vec<f64> = us.iter().flat_map(|q| [q.x, q.y]).collect();
        let fd_us = gradient(
            |x| {
                loss(
                    &t,
                    &s.u_r,
                    &(0..3)
                        .map(|k| Point2::new(x[2 * k], x[2 * k + 1]))
                        .collect::<Vec<_>>(),
                )
            },
            &flat,
            1e-5,
        );
        for k in 0..3 {
            for c in 0..2 {
                assert_relative_eq!(grad.d_u_s[k][c], fd_us[2 * k + c], epsilon = 1e-6);
            }
        }
    }
    assert!(matches!(
        geometric_cost_matrix_vjp(&pose(), &ci, &cj, &[], &[], None, &o, &[1.0]),
        Err(GeometryError::LengthMismatch { .. })
    ));
}
