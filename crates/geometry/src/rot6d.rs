//! The continuous 6D rotation representation of Zhou et al. (2019): the first two
//! columns of the rotation matrix, `a = [a_1; a_2]` (column 1 first), mapped back to
//! SO(3) by Gram-Schmidt:
//!
//! `b_1 = a_1 / |a_1|`, `u_2 = a_2 - (b_1 . a_2) b_1`, `b_2 = u_2 / |u_2|`,
//! `b_3 = b_1 x b_2`, `R = [b_1 b_2 b_3]`.
//!
//! [`to_matrix_vjp`] is the backward pass of [`to_matrix`]. Inputs whose first column
//! (or the part of the second orthogonal to it) is shorter than [`MIN_NORM`] are rejected
//! with a typed error, since Gram-Schmidt is undefined there.

use nalgebra::{Matrix3, Vector3, Vector6};

use crate::{GeometryError, So3};

/// The smallest `|a_1|` and `|u_2|` accepted by [`to_matrix`].
pub const MIN_NORM: f64 = 1e-12;

struct Parts {
    a2: Vector3<f64>,
    n1: f64,
    n2: f64,
    b1: Vector3<f64>,
    b2: Vector3<f64>,
}

fn gram_schmidt(a: &Vector6<f64>) -> Result<Parts, GeometryError> {
    if !a.iter().all(|v| v.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "6D rotation",
        });
    }
    let a1: Vector3<f64> = a.fixed_rows::<3>(0).into_owned();
    let a2: Vector3<f64> = a.fixed_rows::<3>(3).into_owned();
    let n1 = a1.norm();
    if n1 < MIN_NORM {
        return Err(GeometryError::InvalidValue {
            what: "|a_1| of the 6D rotation",
            value: n1,
            reason: "first column is (nearly) zero",
        });
    }
    let b1 = a1 / n1;
    let u2 = a2 - b1.dot(&a2) * b1;
    let n2 = u2.norm();
    if n2 < MIN_NORM * a2.norm().max(1.0) {
        return Err(GeometryError::InvalidValue {
            what: "|a_2 - (b_1 . a_2) b_1| of the 6D rotation",
            value: n2,
            reason: "the two columns are (nearly) parallel",
        });
    }
    let b2 = u2 / n2;
    Ok(Parts { a2, n1, n2, b1, b2 })
}

/// The rotation of a 6D vector `[a_1; a_2]` by Gram-Schmidt.
///
/// ```
/// # use anchorreg_geometry::{rot6d, So3};
/// # use approx::assert_relative_eq;
/// # use nalgebra::{Vector3, Vector6};
/// let r = So3::exp(&Vector3::new(0.3, -1.2, 0.4));
/// // Scaling and shearing the columns does not change the result.
/// let mut a = rot6d::from_matrix(&r);
/// a.fixed_rows_mut::<3>(0).scale_mut(2.5);
/// let c0 = a.fixed_rows::<3>(0).into_owned();
/// a.fixed_rows_mut::<3>(3).axpy(0.7, &c0, 1.0);
/// assert_relative_eq!(rot6d::to_matrix(&a).unwrap().matrix(), r.matrix(), epsilon = 1e-12);
/// ```
pub fn to_matrix(a: &Vector6<f64>) -> Result<So3, GeometryError> {
    let p = gram_schmidt(a)?;
    let b3 = p.b1.cross(&p.b2);
    Ok(So3::from_matrix_unchecked(Matrix3::from_columns(&[
        p.b1, p.b2, b3,
    ])))
}

/// The 6D representation of a rotation: its first two columns, column 1 first.
pub fn from_matrix(r: &So3) -> Vector6<f64> {
    let m = r.matrix();
    Vector6::new(
        m[(0, 0)],
        m[(1, 0)],
        m[(2, 0)],
        m[(0, 1)],
        m[(1, 1)],
        m[(2, 1)],
    )
}

/// The vector-Jacobian product of [`to_matrix`]: given `G = dL/dR` (Euclidean, 3x3),
/// returns `dL/da`.
///
/// With `g_k` the columns of `G`: `g_b1 = g_1 + b_2 x g_3`, `g_b2 = g_2 + g_3 x b_1`,
/// `g_u2 = (I - b_2 b_2^T) g_b2 / |u_2|`, `dL/da_2 = (I - b_1 b_1^T) g_u2`,
/// `g_b1 -= (b_1 . g_u2) a_2 + (b_1 . a_2) g_u2`, `dL/da_1 = (I - b_1 b_1^T) g_b1 / |a_1|`.
pub fn to_matrix_vjp(
    a: &Vector6<f64>,
    d_rotation: &Matrix3<f64>,
) -> Result<Vector6<f64>, GeometryError> {
    let p = gram_schmidt(a)?;
    let g1: Vector3<f64> = d_rotation.column(0).into_owned();
    let g2: Vector3<f64> = d_rotation.column(1).into_owned();
    let g3: Vector3<f64> = d_rotation.column(2).into_owned();
    let mut gb1 = g1 + p.b2.cross(&g3);
    let gb2 = g2 + g3.cross(&p.b1);
    let gu2 = (gb2 - p.b2 * p.b2.dot(&gb2)) / p.n2;
    let ga2 = gu2 - p.b1 * p.b1.dot(&gu2);
    gb1 -= p.b1.dot(&gu2) * p.a2 + p.b1.dot(&p.a2) * gu2;
    let ga1 = (gb1 - p.b1 * p.b1.dot(&gb1)) / p.n1;
    Ok(Vector6::new(ga1.x, ga1.y, ga1.z, ga2.x, ga2.y, ga2.z))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numdiff::{example_rotation_vectors, gradient};
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn round_trip_on_examples() {
        for w in example_rotation_vectors() {
            let r = So3::exp(&w);
            let back = to_matrix(&from_matrix(&r)).unwrap();
            assert_relative_eq!(back.matrix(), r.matrix(), epsilon = 1e-14);
        }
    }

    #[test]
    fn output_is_a_rotation_for_random_input() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        for _ in 0..32 {
            let a = Vector6::from_fn(|_, _| rng.random_range(-2.0..2.0));
            let r = to_matrix(&a).unwrap();
            assert!(So3::from_matrix(*r.matrix()).is_ok());
        }
    }

    #[test]
    fn vjp_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(32);
        for w in example_rotation_vectors() {
            // Perturb the exact columns so the Gram-Schmidt projections are active.
            let a =
                from_matrix(&So3::exp(&w)) + Vector6::from_fn(|_, _| rng.random_range(-0.3..0.3));
            let g = Matrix3::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let analytic = to_matrix_vjp(&a, &g).unwrap();
            let fd = gradient(
                |x| {
                    g.component_mul(to_matrix(&Vector6::from_column_slice(x)).unwrap().matrix())
                        .sum()
                },
                a.as_slice(),
                1e-6,
            );
            assert_relative_eq!(analytic, Vector6::from_column_slice(&fd), epsilon = 1e-8);
        }
    }

    #[test]
    fn degenerate_input_is_a_typed_error() {
        let zero_first = Vector6::new(0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
        assert!(matches!(
            to_matrix(&zero_first),
            Err(GeometryError::InvalidValue { .. })
        ));
        let parallel = Vector6::new(1.0, 2.0, 3.0, 2.0, 4.0, 6.0);
        assert!(matches!(
            to_matrix(&parallel),
            Err(GeometryError::InvalidValue { .. })
        ));
        let nan = Vector6::new(f64::NAN, 0.0, 0.0, 0.0, 1.0, 0.0);
        assert!(matches!(
            to_matrix(&nan),
            Err(GeometryError::NonFinite { .. })
        ));
    }
}
