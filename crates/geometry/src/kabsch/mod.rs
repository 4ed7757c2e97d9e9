//! Weighted Kabsch (rigid Procrustes without scale) and its vector-Jacobian product.
//!
//! For correspondences `(x_k, y_k)` with `x_k` a point of frame `i` and `y_k` its match in
//! frame `j`, and weights `w_k >= 0`, [`kabsch`] returns the relative pose
//!
//! `T_ij = argmin_{R, t} sum_k w_k |R x_k + t - y_k|^2`
//!
//! that maps frame-`i` points into frame `j` (`y ~ T_ij x`, the workspace convention).
//! With `W = sum w`, `mu_x = sum w x / W`, `mu_y = sum w y / W` and the weighted
//! cross-covariance `M = sum w (y - mu_y)(x - mu_x)^T = U S V^T`:
//!
//! `R = U D V^T`, `D = diag(1, 1, det(U V^T))` (the reflection fix), `t = mu_y - R mu_x`.
//!
//! Degenerate input returns a typed error, never NaN: mismatched lengths, non-finite
//! values, negative weights, an all-zero weight vector, fewer than three positively
//! weighted points, or a centred weighted covariance of either point set (or `M` itself)
//! whose second singular value is below [`KabschOptions::rank_tolerance`] times the first
//! (collinear or coincident points, where the rotation about the line is undetermined).
//!
//! The backward pass ([`KabschSolution::vjp`]) is derived through the polar decomposition
//! in `vjp.rs`; see there for the equations and the regularization of small singular-value
//! gaps.
//!
//! ```
//! # use anchorreg_geometry::{kabsch::kabsch, Se3, Twist};
//! # use approx::assert_relative_eq;
//! # use nalgebra::Point3;
//! let truth = Se3::exp(&Twist::new(0.1, -0.4, 0.3, 0.2, -0.5, 1.0));
//! let src = vec![
//!     Point3::new(0.0, 0.0, 1.0),
//!     Point3::new(1.0, 0.0, 2.0),
//!     Point3::new(0.0, 1.0, 1.5),
//!     Point3::new(-1.0, 0.5, 3.0),
//! ];
//! let dst: Vec<_> = src.iter().map(|p| truth.transform_point(p)).collect();
//! let w = [1.0, 0.5, 2.0, 1.0];
//! let sol = kabsch(&src, &dst, &w).unwrap();
//! assert_relative_eq!(sol.pose.to_matrix4(), truth.to_matrix4(), epsilon = 1e-12);
//! ```

mod forward;
mod vjp;

pub use forward::{KabschOptions, KabschSolution, kabsch, kabsch_with_options, weighted_residual};
pub use vjp::KabschGrad;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numdiff::gradient;
    use crate::{GeometryError, PoseGrad, Se3, Twist};
    use approx::assert_relative_eq;
    use nalgebra::{Matrix3, Point3, Vector3};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn cloud(rng: &mut ChaCha8Rng, n: usize) -> Vec<Point3<f64>> {
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(1.0..3.0),
                )
            })
            .collect()
    }

    fn loss(sol: &KabschSolution, g: &PoseGrad) -> f64 {
        g.d_rotation.component_mul(sol.pose.rotation.matrix()).sum()
            + g.d_translation.dot(&sol.pose.translation)
    }

    fn check_vjp(src: &[Point3<f64>], dst: &[Point3<f64>], w: &[f64], g: &PoseGrad, eps: f64) {
        let sol = kabsch(src, dst, w).unwrap();
        let grad = sol.vjp(src, dst, w, g).unwrap();
        let n = src.len();
        let flat = |pts: &[Point3<f64>]| {
            pts.iter()
                .flat_map(|p| p.coords.iter().copied())
                .collect::<Vec<_>>()
        };
        let unflat = |x: &[f64]| {
            (0..n)
                .map(|k| Point3::new(x[3 * k], x[3 * k + 1], x[3 * k + 2]))
                .collect::<Vec<_>>()
        };
        let fd_src = gradient(
            |x| loss(&kabsch(&unflat(x), dst, w).unwrap(), g),
            &flat(src),
            1e-6,
        );
        let fd_dst = gradient(
            |x| loss(&kabsch(src, &unflat(x), w).unwrap(), g),
            &flat(dst),
            1e-6,
        );
        let fd_w = gradient(|x| loss(&kabsch(src, dst, x).unwrap(), g), w, 1e-6);
        for k in 0..n {
            for c in 0..3 {
                assert_relative_eq!(grad.d_src[k][c], fd_src[3 * k + c], epsilon = eps);
                assert_relative_eq!(grad.d_dst[k][c], fd_dst[3 * k + c], epsilon = eps);
            }
            assert_relative_eq!(grad.d_weights[k], fd_w[k], epsilon = eps);
        }
    }

    #[test]
    fn vjp_matches_finite_differences_for_noisy_points() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let truth = Se3::exp(&Twist::new(0.2, 0.1, -0.3, 0.4, -1.0, 0.7));
        for _ in 0..4 {
            let src = cloud(&mut rng, 7);
            let dst: Vec<_> = src
                .iter()
                .map(|p| {
                    truth.transform_point(p)
                        + Vector3::from_fn(|_, _| 0.1 * rng.random_range(-1.0..1.0))
                })
                .collect();
            let w: Vec<f64> = (0..7).map(|_| rng.random_range(0.1..2.0)).collect();
            let g = PoseGrad {
                d_rotation: Matrix3::from_fn(|_, _| rng.random_range(-1.0..1.0)),
                d_translation: Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)),
            };
            check_vjp(&src, &dst, &w, &g, 1e-6);
        }
    }

    #[test]
    fn vjp_matches_finite_differences_with_the_reflection_fix_active() {
        // Destination mirrored: det(U V^T) < 0, the fix flips the smallest direction.
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let src = cloud(&mut rng, 6);
        let dst: Vec<_> = src
            .iter()
            .map(|p| Point3::new(-p.x, p.y, p.z + 0.3 * p.x * p.y))
            .collect();
        let w = vec![1.0, 0.7, 1.2, 0.3, 2.0, 1.0];
        let sol = kabsch(&src, &dst, &w).unwrap();
        assert!(sol.reflected);
        let g = PoseGrad {
            d_rotation: Matrix3::from_fn(|_, _| rng.random_range(-1.0..1.0)),
            d_translation: Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)),
        };
        check_vjp(&src, &dst, &w, &g, 1e-5);
    }

    #[test]
    fn zero_weight_points_get_no_point_gradient() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let src = cloud(&mut rng, 5);
        let dst: Vec<_> = src
            .iter()
            .map(|p| p + Vector3::new(0.1, 0.0, 0.0))
            .collect();
        let w = vec![1.0, 0.0, 1.0, 1.0, 1.0];
        let sol = kabsch(&src, &dst, &w).unwrap();
        let g = PoseGrad {
            d_rotation: Matrix3::identity(),
            d_translation: Vector3::x(),
        };
        let grad = sol.vjp(&src, &dst, &w, &g).unwrap();
        assert_eq!(grad.d_src[1], Vector3::zeros());
        assert_eq!(grad.d_dst[1], Vector3::zeros());
    }

    #[test]
    fn typed_errors_for_bad_input() {
        let src = vec![
            Point3::new(0.0, 0.0, 1.0),
            Point3::new(1.0, 0.0, 1.0),
            Point3::new(0.0, 1.0, 1.0),
        ];
        let dst = src.clone();
        assert!(matches!(
            kabsch(&src, &dst[..2], &[1.0; 3]),
            Err(GeometryError::LengthMismatch { .. })
        ));
        assert!(matches!(
            kabsch(&src, &dst, &[1.0; 2]),
            Err(GeometryError::LengthMismatch { .. })
        ));
        assert!(matches!(
            kabsch(&src, &dst, &[0.0; 3]),
            Err(GeometryError::ZeroTotalWeight { .. })
        ));
        assert!(matches!(
            kabsch(&src, &dst, &[1.0, -1.0, 1.0]),
            Err(GeometryError::NegativeWeight { index: 1, .. })
        ));
        assert!(matches!(
            kabsch(&src, &dst, &[1.0, 0.0, 1.0]),
            Err(GeometryError::TooFewPoints { found: 2, .. })
        ));
        let mut bad = src.clone();
        bad[2].y = f64::NAN;
        assert!(matches!(
            kabsch(&bad, &dst, &[1.0; 3]),
            Err(GeometryError::NonFiniteAt { index: 2, .. })
        ));
        assert!(matches!(
            kabsch(&src, &dst, &[1.0, f64::INFINITY, 1.0]),
            Err(GeometryError::NonFiniteAt { .. })
        ));
        let line: Vec<_> = (0..5)
            .map(|k| Point3::new(k as f64, 2.0 * k as f64, 1.0))
            .collect();
        assert!(matches!(
            kabsch(&line, &line, &[1.0; 5]),
            Err(GeometryError::DegeneratePoints { .. })
        ));
        let same = vec![Point3::new(1.0, 2.0, 3.0); 4];
        assert!(matches!(
            kabsch(&same, &same, &[1.0; 4]),
            Err(GeometryError::DegeneratePoints { .. })
        ));
    }
}
