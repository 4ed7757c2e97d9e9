//! Registration metrics against hand-computed cases.

use anchorreg_geometry::metrics::{
    DEFAULT_TOP_K, PoseError, aligned_chamfer_distance, chamfer_distance, correspondence_errors,
    pose_error, rotation_error_deg, summarize, summarize_pose_errors, translation_error_cm,
};
use anchorreg_geometry::{GeometryError, PinholeCamera, Se3, So3};
use approx::assert_relative_eq;
use nalgebra::{Matrix3, Point3, Vector3};

/// Rotation by `angle` radians about the unit axis `axis` (Rodrigues, written out here so
/// the tests do not depend on the crate's own `Exp`).
fn rot(axis: Vector3<f64>, angle: f64) -> So3 {
    let a = axis.normalize();
    let k = Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0);
    So3::from_matrix_unchecked(Matrix3::identity() + angle.sin() * k + (1.0 - angle.cos()) * k * k)
}

mod pose_errors {
    use super::*;

    #[test]
    fn rotation_error_is_the_relative_angle() {
        let axis = Vector3::new(1.0, 2.0, -0.5);
        let base = rot(Vector3::new(0.3, -1.0, 0.2), 1.1);
        for deg in [0.0, 1.0, 5.0, 45.0, 90.0, 179.0, 180.0] {
            let est = rot(axis, f64::to_radians(deg)) * base;
            let err = rotation_error_deg(&est, &base).unwrap();
            // acos loses half the digits next to 0 and 180 degrees (about 1e-6 degrees).
            assert_relative_eq!(err, deg, epsilon = 1e-5);
        }
    }

    #[test]
    fn rotation_error_clamps_rounding_past_one() {
        // A trace slightly above 3 from rounding must give 0, not NaN.
        let r = So3::from_matrix_unchecked(Matrix3::identity() * (1.0 + 1e-12));
        assert_eq!(rotation_error_deg(&r, &So3::identity()).unwrap(), 0.0);
    }

    #[test]
    fn translation_error_is_in_centimetres() {
        let err = translation_error_cm(&Vector3::new(0.03, 0.04, 0.0), &Vector3::zeros()).unwrap();
        assert_relative_eq!(err, 5.0, epsilon = 1e-12);
    }

    #[test]
    fn pose_error_combines_both() {
        let gt = Se3::new(rot(Vector3::z(), 0.2), Vector3::new(1.0, 0.0, 0.0));
        let est = Se3::new(
            rot(Vector3::z(), 0.2 + 10f64.to_radians()),
            Vector3::new(1.0, 0.1, 0.0),
        );
        let e = pose_error(&est, &gt).unwrap();
        assert_relative_eq!(e.rotation_deg, 10.0, epsilon = 1e-9);
        assert_relative_eq!(e.translation_cm, 10.0, epsilon = 1e-9);
    }

    #[test]
    fn non_finite_poses_are_rejected() {
        let bad = So3::from_matrix_unchecked(Matrix3::from_element(f64::NAN));
        assert!(matches!(
            rotation_error_deg(&bad, &So3::identity()),
            Err(GeometryError::NonFinite { .. })
        ));
        assert!(matches!(
            translation_error_cm(&Vector3::new(f64::INFINITY, 0.0, 0.0), &Vector3::zeros()),
            Err(GeometryError::NonFinite { .. })
        ));
    }
}

mod summaries {
    use super::*;

    #[test]
    fn mean_median_and_accuracy_by_hand() {
        // Sorted: 0.5 4 5 9 12 50 -> median (5 + 9) / 2 = 7; mean 80.5 / 6.
        let s = summarize(&[12.0, 0.5, 50.0, 5.0, 9.0, 4.0], &[5.0, 10.0, 45.0]).unwrap();
        assert_eq!(s.count, 6);
        assert_relative_eq!(s.mean, 80.5 / 6.0, epsilon = 1e-12);
        assert_relative_eq!(s.median, 7.0);
        // `<=`: the error equal to 5 counts as accurate at 5.
        let pct: Vec<f64> = s.accuracy.iter().map(|a| a.percent).collect();
        assert_relative_eq!(pct[0], 300.0 / 6.0, epsilon = 1e-12);
        assert_relative_eq!(pct[1], 400.0 / 6.0, epsilon = 1e-12);
        assert_relative_eq!(pct[2], 500.0 / 6.0, epsilon = 1e-12);
    }

    #[test]
    fn odd_count_median() {
        let s = summarize(&[3.0, 1.0, 2.0], &[]).unwrap();
        assert_relative_eq!(s.median, 2.0);
        assert!(s.accuracy.is_empty());
    }

    #[test]
    fn pose_summary_uses_protocol_thresholds_and_serializes() {
        let errors = [
            PoseError {
                rotation_deg: 2.0,
                translation_cm: 30.0,
            },
            PoseError {
                rotation_deg: 20.0,
                translation_cm: 7.0,
            },
        ];
        let s = summarize_pose_errors(&errors).unwrap();
        let thresholds: Vec<f64> = s
            .rotation_deg
            .accuracy
            .iter()
            .map(|a| a.threshold)
            .collect();
        assert_eq!(thresholds, vec![5.0, 10.0, 45.0]);
        let thresholds: Vec<f64> = s
            .translation_cm
            .accuracy
            .iter()
            .map(|a| a.threshold)
            .collect();
        assert_eq!(thresholds, vec![5.0, 10.0, 25.0]);
        let rot: Vec<f64> = s.rotation_deg.accuracy.iter().map(|a| a.percent).collect();
        assert_eq!(rot, vec![50.0, 50.0, 100.0]);
        let tr: Vec<f64> = s
            .translation_cm
            .accuracy
            .iter()
            .map(|a| a.percent)
            .collect();
        assert_eq!(tr, vec![0.0, 50.0, 50.0]);
        assert_relative_eq!(s.translation_cm.mean, 18.5);
        fn is_serialize<T: serde::Serialize>(_: &T) {}
        is_serialize(&s);
    }

    #[test]
    fn empty_and_nan_are_rejected() {
        assert!(matches!(
            summarize(&[], &[1.0]),
            Err(GeometryError::EmptyInput { .. })
        ));
        assert!(matches!(
            summarize(&[1.0, f64::NAN], &[1.0]),
            Err(GeometryError::NonFiniteAt { index: 1, .. })
        ));
        assert!(matches!(
            summarize(&[1.0], &[f64::NAN]),
            Err(GeometryError::NonFiniteAt { index: 0, .. })
        ));
    }
}

mod correspondences {
    use super::*;

    fn camera() -> PinholeCamera {
        PinholeCamera::new(100.0, 100.0, 50.0, 40.0, 100, 80).unwrap()
    }

    #[test]
    fn errors_by_hand_under_a_translation() {
        // T_ij = pure translation by (0.1, 0, 0): x_j = x_i + (0.1, 0, 0).
        let t = Se3::new(So3::identity(), Vector3::new(0.1, 0.0, 0.0));
        let source = vec![
            Point3::new(0.0, 0.0, 1.0),
            Point3::new(0.0, 0.0, 2.0),
            Point3::new(0.0, 0.0, 1.0),
        ];
        // Exact; 3 cm off along x at depth 2 (1.5 px); 0.5 cm off along z at depth 1.
        let target = vec![
            Point3::new(0.1, 0.0, 1.0),
            Point3::new(0.13, 0.0, 2.0),
            Point3::new(0.1, 0.0, 1.005),
        ];
        let conf = [0.9, 0.8, 0.7];
        let s =
            correspondence_errors(&source, &target, &conf, &t, &camera(), DEFAULT_TOP_K).unwrap();
        assert_eq!(s.evaluated, 3);
        assert_eq!(s.behind_camera, 0);
        assert_relative_eq!(s.error_3d_cm.mean, (0.0 + 3.0 + 0.5) / 3.0, epsilon = 1e-9);
        let in3d: Vec<f64> = s.error_3d_cm.accuracy.iter().map(|a| a.percent).collect();
        assert_relative_eq!(in3d[0], 200.0 / 3.0, epsilon = 1e-9);
        assert_relative_eq!(in3d[1], 100.0, epsilon = 1e-9);
        // 2D: 0, 100 * 0.03 / 2 = 1.5 px, and 100 * 0.1 * (1 - 1/1.005) px.
        let e3 = 100.0 * 0.1 * (1.0 - 1.0 / 1.005);
        let s2 = s.error_2d_px.unwrap();
        assert_relative_eq!(s2.mean, (1.5 + e3) / 3.0, epsilon = 1e-9);
        let in2d: Vec<f64> = s2.accuracy.iter().map(|a| a.percent).collect();
        assert_relative_eq!(in2d[0], 200.0 / 3.0, epsilon = 1e-9);
        assert_relative_eq!(in2d[1], 100.0, epsilon = 1e-9);
    }

    #[test]
    fn only_the_top_k_most_confident_count() {
        let t = Se3::identity();
        let source = vec![Point3::new(0.0, 0.0, 1.0); 4];
        let target = vec![
            Point3::new(0.0, 0.0, 1.0),
            Point3::new(0.5, 0.0, 1.0),
            Point3::new(0.0, 0.0, 1.0),
            Point3::new(0.5, 0.0, 1.0),
        ];
        // The two exact matches are the most confident.
        let conf = [0.9, 0.1, 0.8, 0.2];
        let s = correspondence_errors(&source, &target, &conf, &t, &camera(), 2).unwrap();
        assert_eq!(s.evaluated, 2);
        assert_eq!(s.error_3d_cm.mean, 0.0);
        let s = correspondence_errors(&source, &target, &conf, &t, &camera(), 3).unwrap();
        assert_relative_eq!(s.error_3d_cm.mean, 50.0 / 3.0, epsilon = 1e-9);
    }

    #[test]
    fn points_behind_the_target_camera_are_2d_outliers() {
        // A half turn about y puts the source point behind camera j.
        let t = Se3::new(rot(Vector3::y(), std::f64::consts::PI), Vector3::zeros());
        let source = vec![Point3::new(0.0, 0.0, 1.0), Point3::new(0.0, 0.0, -1.0)];
        let target = vec![Point3::new(0.0, 0.0, 1.0), Point3::new(0.0, 0.0, 1.0)];
        let s = correspondence_errors(&source, &target, &[1.0, 1.0], &t, &camera(), 10).unwrap();
        assert_eq!(s.behind_camera, 1);
        let s2 = s.error_2d_px.unwrap();
        assert_eq!(s2.count, 1);
        assert_relative_eq!(s2.mean, 0.0, epsilon = 1e-9);
        // The unprojectable one counts against the inlier percentage.
        assert_relative_eq!(s2.accuracy[2].percent, 50.0);
        assert_relative_eq!(s.error_3d_cm.accuracy[0].percent, 50.0);
    }

    #[test]
    fn bad_input_is_rejected() {
        let p = vec![Point3::new(0.0, 0.0, 1.0)];
        let t = Se3::identity();
        assert!(matches!(
            correspondence_errors(&[], &[], &[], &t, &camera(), 5),
            Err(GeometryError::EmptyInput { .. })
        ));
        assert!(matches!(
            correspondence_errors(&p, &p, &[1.0, 2.0], &t, &camera(), 5),
            Err(GeometryError::LengthMismatch { .. })
        ));
        assert!(matches!(
            correspondence_errors(&p, &p, &[f64::NAN], &t, &camera(), 5),
            Err(GeometryError::NonFiniteAt { .. })
        ));
        let bad = vec![Point3::new(0.0, f64::NAN, 1.0)];
        assert!(matches!(
            correspondence_errors(&p, &bad, &[1.0], &t, &camera(), 5),
            Err(GeometryError::NonFiniteAt {
                what: "target points",
                index: 0
            })
        ));
        assert!(matches!(
            correspondence_errors(&p, &p, &[1.0], &t, &camera(), 0),
            Err(GeometryError::InvalidValue { .. })
        ));
    }
}

mod chamfer {
    use super::*;

    #[test]
    fn hand_computed_clouds() {
        let a = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 2.0, 0.0),
        ];
        let b = [Point3::new(0.0, 0.0, 0.1), Point3::new(1.0, 0.0, -0.3)];
        let cd = chamfer_distance(&a, &b).unwrap();
        // a -> b: 0.1, 0.3, dist((0,2,0), (0,0,0.1)) = sqrt(4.01).
        assert_relative_eq!(
            cd.source_to_target,
            (0.1 + 0.3 + 4.01f64.sqrt()) / 3.0,
            epsilon = 1e-12
        );
        assert_relative_eq!(cd.target_to_source, 0.2, epsilon = 1e-12);
        assert_relative_eq!(
            cd.symmetric,
            0.5 * (cd.source_to_target + cd.target_to_source)
        );
        let rev = chamfer_distance(&b, &a).unwrap();
        assert_relative_eq!(rev.symmetric, cd.symmetric, epsilon = 1e-15);
    }

    #[test]
    fn aligned_clouds_with_the_true_pose_have_zero_chamfer() {
        let t = Se3::new(
            rot(Vector3::new(1.0, 1.0, 0.0), 0.7),
            Vector3::new(0.2, -0.1, 0.5),
        );
        let source: Vec<Point3<f64>> = (0..5000)
            .map(|k| {
                let f = k as f64;
                Point3::new((f * 0.37).sin(), (f * 0.11).cos(), 0.001 * f)
            })
            .collect();
        let target: Vec<Point3<f64>> = source.iter().map(|p| t.transform_point(p)).collect();
        let cd = aligned_chamfer_distance(&source, &target, &t).unwrap();
        assert!(cd.symmetric < 1e-12, "{cd:?}");
        let off = aligned_chamfer_distance(&source, &target, &Se3::identity()).unwrap();
        assert!(off.symmetric > 0.01);
    }

    #[test]
    fn empty_and_nan_clouds_are_rejected() {
        let a = [Point3::new(0.0, 0.0, 0.0)];
        assert!(matches!(
            chamfer_distance(&a, &[]),
            Err(GeometryError::EmptyInput {
                what: "chamfer target cloud"
            })
        ));
        let bad = [Point3::new(0.0, 0.0, f64::NAN)];
        assert!(matches!(
            chamfer_distance(&bad, &a),
            Err(GeometryError::NonFiniteAt {
                what: "chamfer source cloud",
                index: 0
            })
        ));
    }
}
