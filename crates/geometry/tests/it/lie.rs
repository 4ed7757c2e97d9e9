//! SO(3) and SE(3): exp/log round trips, group axioms, Jacobians and VJPs against
//! central finite differences over the example sets (near identity and near pi).

use anchorreg_geometry::numdiff::{example_rotation_vectors, example_twists, gradient, jacobian};
use anchorreg_geometry::se3::{self, PoseGrad};
use anchorreg_geometry::so3::{self, So3};
use anchorreg_geometry::{Se3, Twist};
use approx::assert_relative_eq;
use nalgebra::{DMatrix, Matrix3, Point3, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const H: f64 = 1e-6;

fn random_matrix(rng: &mut ChaCha8Rng) -> Matrix3<f64> {
    Matrix3::from_fn(|_, _| rng.random_range(-1.0..1.0))
}

fn random_vec3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0))
}

fn random_pose(rng: &mut ChaCha8Rng) -> Se3 {
    let xi = Vector6::from_fn(|i, _| rng.random_range(-1.0..1.0) * if i < 3 { 2.0 } else { 1.5 });
    Se3::exp(&xi)
}

fn random_grad(rng: &mut ChaCha8Rng) -> PoseGrad {
    PoseGrad {
        d_rotation: random_matrix(rng),
        d_translation: random_vec3(rng),
    }
}

fn pair(g: &PoseGrad, t: &Se3) -> f64 {
    g.d_rotation.component_mul(t.rotation.matrix()).sum() + g.d_translation.dot(&t.translation)
}

/// Wraps the difference of two rotation vectors into the same branch near pi.
fn rot_close(a: &So3, b: &So3, eps: f64) {
    assert_relative_eq!(a.matrix(), b.matrix(), epsilon = eps);
}

mod so3_group {
    use super::*;

    #[test]
    fn hat_vee_round_trip_and_cross_product() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..16 {
            let w = random_vec3(&mut rng);
            let v = random_vec3(&mut rng);
            assert_relative_eq!(so3::vee(&so3::hat(&w)), w, epsilon = 1e-15);
            assert_relative_eq!(so3::hat(&w) * v, w.cross(&v), epsilon = 1e-15);
        }
    }

    #[test]
    fn exp_log_round_trip_on_examples() {
        for w in example_rotation_vectors() {
            let r = So3::exp(&w);
            assert!(So3::from_matrix(*r.matrix()).is_ok());
            assert_relative_eq!(r.log(), w, epsilon = 1e-10);
        }
    }

    #[test]
    fn log_of_a_near_pi_matrix_is_accurate() {
        // Build R directly from the axis-angle formula, not through exp.
        let a = Vector3::new(2.0, -1.0, 0.5).normalize();
        for &theta in &[
            std::f64::consts::PI - 1e-7,
            std::f64::consts::PI - 1e-3,
            3.0,
        ] {
            let k = so3::hat(&a);
            let r = Matrix3::identity() + theta.sin() * k + (1.0 - theta.cos()) * k * k;
            let w = So3::from_matrix_unchecked(r).log();
            assert_relative_eq!(w, theta * a, epsilon = 1e-9);
        }
    }

    #[test]
    fn group_axioms() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..16 {
            let a = So3::exp(&(2.0 * random_vec3(&mut rng)));
            let b = So3::exp(&(2.0 * random_vec3(&mut rng)));
            let c = So3::exp(&(2.0 * random_vec3(&mut rng)));
            rot_close(&((a * b) * c), &(a * (b * c)), 1e-14);
            rot_close(&(a * a.inverse()), &So3::identity(), 1e-14);
            rot_close(&(a * So3::identity()), &a, 0.0);
        }
    }

    #[test]
    fn left_and_right_jacobians_match_finite_differences() {
        for w in example_rotation_vectors() {
            let r = So3::exp(&w);
            // J_r: Log(R^-1 Exp(w + d)) / d
            let jr_fd = jacobian(
                |d| {
                    let wd = w + Vector3::new(d[0], d[1], d[2]);
                    (r.inverse() * So3::exp(&wd)).log().as_slice().to_vec()
                },
                &[0.0; 3],
                H,
            );
            let jl_fd = jacobian(
                |d| {
                    let wd = w + Vector3::new(d[0], d[1], d[2]);
                    (So3::exp(&wd) * r.inverse()).log().as_slice().to_vec()
                },
                &[0.0; 3],
                H,
            );
            let jr = so3::right_jacobian(&w);
            let jl = so3::left_jacobian(&w);
            assert_relative_eq!(
                DMatrix::from_column_slice(3, 3, jr.as_slice()),
                jr_fd,
                epsilon = 1e-8
            );
            assert_relative_eq!(
                DMatrix::from_column_slice(3, 3, jl.as_slice()),
                jl_fd,
                epsilon = 1e-8
            );
        }
    }

    #[test]
    fn exp_vjp_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for w in example_rotation_vectors() {
            let g = random_matrix(&mut rng);
            let analytic = So3::exp_vjp(&w, &g);
            let fd = gradient(
                |x| {
                    g.component_mul(So3::exp(&Vector3::new(x[0], x[1], x[2])).matrix())
                        .sum()
                },
                w.as_slice(),
                H,
            );
            assert_relative_eq!(analytic, Vector3::from_column_slice(&fd), epsilon = 1e-8);
        }
    }

    #[test]
    fn nearest_rotation_rejects_non_finite() {
        let mut m = Matrix3::identity();
        m[(0, 1)] = f64::NAN;
        assert!(So3::from_matrix_nearest(&m).is_err());
        assert!(So3::from_matrix(m).is_err());
    }
}

mod se3_group {
    use super::*;

    #[test]
    fn exp_log_round_trip_on_examples() {
        for xi in example_twists() {
            let t = Se3::exp(&xi);
            assert_relative_eq!(t.log(), xi, epsilon = 1e-9);
        }
    }

    #[test]
    fn hat_vee_and_matrix_round_trip() {
        for xi in example_twists() {
            assert_relative_eq!(se3::vee(&se3::hat(&xi)), xi, epsilon = 1e-15);
            let t = Se3::exp(&xi);
            let back = Se3::from_matrix4(&t.to_matrix4()).unwrap();
            assert_relative_eq!(back.to_matrix4(), t.to_matrix4(), epsilon = 0.0);
        }
    }

    #[test]
    fn exp_agrees_with_the_matrix_exponential() {
        for xi in example_twists() {
            let m = se3::hat(&xi);
            // Truncated power series; exact enough for |xi| <= 4.
            let mut term = nalgebra::Matrix4::identity();
            let mut sum = term;
            for k in 1..60 {
                term = term * m / k as f64;
                sum += term;
            }
            assert_relative_eq!(Se3::exp(&xi).to_matrix4(), sum, epsilon = 1e-10);
        }
    }

    #[test]
    fn group_axioms_and_relative_pose() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..16 {
            let a = random_pose(&mut rng);
            let b = random_pose(&mut rng);
            let c = random_pose(&mut rng);
            let lhs = ((a * b) * c).to_matrix4();
            assert_relative_eq!(lhs, (a * (b * c)).to_matrix4(), epsilon = 1e-12);
            assert_relative_eq!(
                (a * a.inverse()).to_matrix4(),
                Se3::identity().to_matrix4(),
                epsilon = 1e-12
            );
            // x_j = T_ij x_i with T_ij = inv(T_wc_j) T_wc_i.
            let x_i = Point3::new(0.3, -0.2, 1.5);
            let t_ij = Se3::relative(&a, &b);
            let x_w = a.transform_point(&x_i);
            let x_j = b.inverse().transform_point(&x_w);
            assert_relative_eq!(t_ij * x_i, x_j, epsilon = 1e-12);
            // retract/local round trip
            let xi = a.local(&b);
            assert_relative_eq!(a.retract(&xi).to_matrix4(), b.to_matrix4(), epsilon = 1e-10);
        }
    }

    #[test]
    fn adjoint_conjugates_exp() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for xi in example_twists() {
            let t = random_pose(&mut rng);
            let lhs = t * Se3::exp(&xi) * t.inverse();
            let rhs = Se3::exp(&(t.adjoint() * xi));
            assert_relative_eq!(lhs.to_matrix4(), rhs.to_matrix4(), epsilon = 1e-10);
        }
    }

    #[test]
    fn left_and_right_jacobians_match_finite_differences() {
        for xi in example_twists() {
            let t = Se3::exp(&xi);
            let jr_fd = jacobian(
                |d| {
                    (t.inverse() * Se3::exp(&(xi + Vector6::from_column_slice(d))))
                        .log()
                        .as_slice()
                        .to_vec()
                },
                &[0.0; 6],
                H,
            );
            let jl_fd = jacobian(
                |d| {
                    (Se3::exp(&(xi + Vector6::from_column_slice(d))) * t.inverse())
                        .log()
                        .as_slice()
                        .to_vec()
                },
                &[0.0; 6],
                H,
            );
            let jr = se3::right_jacobian(&xi);
            let jl = se3::left_jacobian(&xi);
            assert_relative_eq!(
                DMatrix::from_column_slice(6, 6, jr.as_slice()),
                jr_fd,
                epsilon = 1e-7
            );
            assert_relative_eq!(
                DMatrix::from_column_slice(6, 6, jl.as_slice()),
                jl_fd,
                epsilon = 1e-7
            );
            let prod = jl * se3::left_jacobian_inverse(&xi);
            assert_relative_eq!(prod, nalgebra::Matrix6::identity(), epsilon = 1e-10);
            let prod = jr * se3::right_jacobian_inverse(&xi);
            assert_relative_eq!(prod, nalgebra::Matrix6::identity(), epsilon = 1e-10);
        }
    }

    #[test]
    fn interpolation_runs_along_the_geodesic_between_two_poses() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..16 {
            let a = random_pose(&mut rng);
            // Rotations up to about 2.6 rad apart, so the geodesic is unique.
            let offset = Vector6::from_fn(|_, _| rng.random_range(-1.5..1.5));
            let b = a.retract(&offset);
            rot_close(&a.interpolate(&b, 0.0).rotation, &a.rotation, 1e-12);
            rot_close(&a.interpolate(&b, 1.0).rotation, &b.rotation, 1e-12);
            assert_relative_eq!(
                a.interpolate(&b, 1.0).translation,
                b.translation,
                epsilon = 1e-12
            );
            // Equal steps in angle: the midpoint is half the angle from both ends.
            let mid = a.interpolate(&b, 0.5);
            let whole = (a.rotation.inverse() * b.rotation).angle();
            let first = (a.rotation.inverse() * mid.rotation).angle();
            let second = (mid.rotation.inverse() * b.rotation).angle();
            assert_relative_eq!(first, 0.5 * whole, epsilon = 1e-12);
            assert_relative_eq!(second, 0.5 * whole, epsilon = 1e-12);
            assert_relative_eq!(
                mid.translation,
                0.5 * (a.translation + b.translation),
                epsilon = 1e-12
            );
        }
    }
}

mod se3_vjp {
    use super::*;

    fn pose_from(x: &[f64]) -> Se3 {
        // 12 raw numbers: row-major R (unconstrained) then t.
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

    fn grad_params(g: &PoseGrad) -> Vec<f64> {
        let mut v: Vec<f64> = g.d_rotation.transpose().as_slice().to_vec();
        v.extend_from_slice(g.d_translation.as_slice());
        v
    }

    fn assert_slices(a: &[f64], b: &[f64], eps: f64) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert_relative_eq!(x, y, epsilon = eps);
        }
    }

    #[test]
    fn exp_vjp_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for xi in example_twists() {
            let g = random_grad(&mut rng);
            let analytic = Se3::exp_vjp(&xi, &g);
            let fd = gradient(
                |x| pair(&g, &Se3::exp(&Twist::from_column_slice(x))),
                xi.as_slice(),
                H,
            );
            assert_slices(analytic.as_slice(), &fd, 1e-7);
        }
    }

    #[test]
    fn retract_vjp_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for xi in example_twists() {
            let t = random_pose(&mut rng);
            let g = random_grad(&mut rng);
            let (g_t, g_xi) = t.retract_vjp(&xi, &g);
            let fd_xi = gradient(
                |x| pair(&g, &t.retract(&Twist::from_column_slice(x))),
                xi.as_slice(),
                H,
            );
            assert_slices(g_xi.as_slice(), &fd_xi, 1e-7);
            let fd_t = gradient(
                |x| pair(&g, &pose_from(x).retract(&xi)),
                &pose_params(&t),
                H,
            );
            assert_slices(&grad_params(&g_t), &fd_t, 1e-7);
        }
    }

    #[test]
    fn inverse_and_point_vjps_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..8 {
            let t = random_pose(&mut rng);
            let g = random_grad(&mut rng);
            let fd = gradient(|x| pair(&g, &pose_from(x).inverse()), &pose_params(&t), H);
            assert_slices(&grad_params(&t.inverse_vjp(&g)), &fd, 1e-7);

            let p = Point3::from(random_vec3(&mut rng));
            let dy = random_vec3(&mut rng);
            let (g_t, g_p) = t.transform_point_vjp(&p, &dy);
            let fd_t = gradient(
                |x| pose_from(x).transform_point(&p).coords.dot(&dy),
                &pose_params(&t),
                H,
            );
            assert_slices(&grad_params(&g_t), &fd_t, 1e-7);
            let fd_p = gradient(
                |x| {
                    t.transform_point(&Point3::new(x[0], x[1], x[2]))
                        .coords
                        .dot(&dy)
                },
                p.coords.as_slice(),
                H,
            );
            assert_slices(g_p.as_slice(), &fd_p, 1e-7);
        }
    }

    #[test]
    fn right_tangent_gradient_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        for _ in 0..8 {
            let t = random_pose(&mut rng);
            let g = random_grad(&mut rng);
            let fd = gradient(
                |x| pair(&g, &t.retract(&Twist::from_column_slice(x))),
                &[0.0; 6],
                H,
            );
            assert_slices(g.right_tangent(&t).as_slice(), &fd, 1e-7);
        }
    }
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    fn twist_strategy() -> impl Strategy<Value = Twist> {
        // Rotation vectors up to just below pi in norm, translations up to 5 m.
        (
            prop::array::uniform3(-5.0f64..5.0),
            prop::array::uniform3(-1.0f64..1.0),
            0.0f64..(std::f64::consts::PI - 1e-6),
        )
            .prop_filter("non-zero axis", |(_, a, _)| {
                Vector3::new(a[0], a[1], a[2]).norm() > 1e-3
            })
            .prop_map(|(v, a, theta)| {
                let axis = Vector3::new(a[0], a[1], a[2]).normalize();
                se3::twist(&Vector3::new(v[0], v[1], v[2]), &(theta * axis))
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn se3_exp_log_round_trip(xi in twist_strategy()) {
            let back = Se3::exp(&xi).log();
            prop_assert!((back - xi).norm() < 1e-8 * (1.0 + xi.norm()), "{back} vs {xi}");
        }

        #[test]
        fn so3_log_exp_round_trip(xi in twist_strategy()) {
            let r = So3::exp(&se3::omega(&xi));
            let again = So3::exp(&r.log());
            prop_assert!((again.matrix() - r.matrix()).norm() < 1e-12);
        }

        #[test]
        fn group_axioms_hold(a in twist_strategy(), b in twist_strategy(), c in twist_strategy()) {
            let (ta, tb, tc) = (Se3::exp(&a), Se3::exp(&b), Se3::exp(&c));
            let assoc = ((ta * tb) * tc).to_matrix4() - (ta * (tb * tc)).to_matrix4();
            prop_assert!(assoc.norm() < 1e-10);
            let inv = (ta * ta.inverse()).to_matrix4() - nalgebra::Matrix4::identity();
            prop_assert!(inv.norm() < 1e-12);
            let inv_prod =
                (ta * tb).inverse().to_matrix4() - (tb.inverse() * ta.inverse()).to_matrix4();
            prop_assert!(inv_prod.norm() < 1e-10);
            // Exp(-xi) is the inverse of Exp(xi); the adjoint is a homomorphism.
            let neg = (Se3::exp(&-a) * ta).to_matrix4() - nalgebra::Matrix4::identity();
            prop_assert!(neg.norm() < 1e-12);
            let adj = (ta * tb).adjoint() - ta.adjoint() * tb.adjoint();
            prop_assert!(adj.norm() < 1e-10);
        }

        #[test]
        fn retract_then_local_is_the_identity(a in twist_strategy(), xi in twist_strategy()) {
            let t = Se3::exp(&a);
            let back = t.local(&t.retract(&xi));
            prop_assert!((back - xi).norm() < 1e-8 * (1.0 + xi.norm()));
        }
    }
}
