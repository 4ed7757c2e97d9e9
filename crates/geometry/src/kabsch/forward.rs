//! The forward pass: validation, weighted means, cross-covariance and its SVD.

use nalgebra::{Matrix3, Point3, Vector3};

use crate::so3::So3;
use crate::{GeometryError, Se3};

/// Tolerances of [`kabsch_with_options`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KabschOptions {
    /// Input is degenerate when `sigma_2 <= rank_tolerance * sigma_1` for the centred
    /// weighted covariance of either point set or for the cross-covariance `M`.
    pub rank_tolerance: f64,
    /// Backward-pass regularization: the denominators `lambda_a + lambda_b` of the polar
    /// decomposition derivative are clamped from below to `gap_epsilon * sigma_1(M)`.
    pub gap_epsilon: f64,
}

impl Default for KabschOptions {
    fn default() -> Self {
        Self {
            rank_tolerance: 1e-9,
            gap_epsilon: 1e-6,
        }
    }
}

/// The result of [`kabsch`] with the intermediates the backward pass needs.
#[derive(Debug, Clone, PartialEq)]
pub struct KabschSolution {
    /// The relative pose `T_ij`, mapping frame-`i` (source) points into frame `j`.
    pub pose: Se3,
    /// The weighted mean of the source points `mu_x`.
    pub mean_src: Vector3<f64>,
    /// The weighted mean of the destination points `mu_y`.
    pub mean_dst: Vector3<f64>,
    /// The total weight `W`.
    pub total_weight: f64,
    /// `U` of `M = U S V^T`.
    pub u: Matrix3<f64>,
    /// `V` of `M = U S V^T`.
    pub v: Matrix3<f64>,
    /// The singular values `S`, largest first.
    pub singular_values: Vector3<f64>,
    /// Whether the reflection fix flipped the smallest singular direction (`det(U V^T) < 0`).
    /// For planar input (`sigma_3 = 0`) either value may occur; `R` is the same.
    pub reflected: bool,
    /// The options it was computed with.
    pub options: KabschOptions,
}

impl KabschSolution {
    /// The signed singular values `lambda = D S` (the eigenvalues of `R^T M`).
    pub fn signed_singular_values(&self) -> Vector3<f64> {
        let mut l = self.singular_values;
        if self.reflected {
            l[2] = -l[2];
        }
        l
    }
}

/// Weighted Kabsch with default [`KabschOptions`]: the relative pose `T_ij` minimizing
/// `sum_k w_k |T x_k - y_k|^2` for source points `x_k` (frame `i`) and destination
/// points `y_k` (frame `j`). See the [module docs](crate::kabsch).
pub fn kabsch(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: &[f64],
) -> Result<KabschSolution, GeometryError> {
    kabsch_with_options(src, dst, weights, &KabschOptions::default())
}

fn validate(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: &[f64],
) -> Result<f64, GeometryError> {
    if dst.len() != src.len() {
        return Err(GeometryError::LengthMismatch {
            what: "destination points",
            expected: src.len(),
            found: dst.len(),
        });
    }
    if weights.len() != src.len() {
        return Err(GeometryError::LengthMismatch {
            what: "weights",
            expected: src.len(),
            found: weights.len(),
        });
    }
    let mut total = 0.0;
    let mut positive = 0usize;
    for (k, ((x, y), &w)) in src.iter().zip(dst).zip(weights).enumerate() {
        if !x.coords.iter().all(|c| c.is_finite()) {
            return Err(GeometryError::NonFiniteAt {
                what: "source points",
                index: k,
            });
        }
        if !y.coords.iter().all(|c| c.is_finite()) {
            return Err(GeometryError::NonFiniteAt {
                what: "destination points",
                index: k,
            });
        }
        if !w.is_finite() {
            return Err(GeometryError::NonFiniteAt {
                what: "weights",
                index: k,
            });
        }
        if w < 0.0 {
            return Err(GeometryError::NegativeWeight {
                what: "Kabsch weights",
                index: k,
                value: w,
            });
        }
        if w > 0.0 {
            positive += 1;
        }
        total += w;
    }
    if total <= 0.0 {
        return Err(GeometryError::ZeroTotalWeight {
            what: "Kabsch weights",
        });
    }
    if positive < 3 {
        return Err(GeometryError::TooFewPoints {
            what: "positively weighted Kabsch correspondences",
            found: positive,
            needed: 3,
        });
    }
    Ok(total)
}

fn sorted_singular_values(m: &Matrix3<f64>) -> [f64; 3] {
    let s = m.singular_values();
    let mut v = [s[0], s[1], s[2]];
    v.sort_by(|a, b| b.total_cmp(a));
    v
}

fn check_rank(m: &Matrix3<f64>, what: &'static str, tol: f64) -> Result<(), GeometryError> {
    let s = sorted_singular_values(m);
    if s[0].is_nan() || s[0] <= 0.0 || s[1] <= tol * s[0] {
        return Err(GeometryError::DegeneratePoints {
            what,
            singular_values: s,
        });
    }
    Ok(())
}

/// Weighted Kabsch with explicit tolerances. See [`kabsch`].
pub fn kabsch_with_options(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: &[f64],
    options: &KabschOptions,
) -> Result<KabschSolution, GeometryError> {
    let total_weight = validate(src, dst, weights)?;
    let mut sx = Vector3::zeros();
    let mut sy = Vector3::zeros();
    for ((x, y), &w) in src.iter().zip(dst).zip(weights) {
        sx += w * x.coords;
        sy += w * y.coords;
    }
    let mean_src = sx / total_weight;
    let mean_dst = sy / total_weight;
    // Second pass on centred points: no cancellation for clouds far from the origin.
    let mut m = Matrix3::zeros();
    let mut cx = Matrix3::zeros();
    let mut cy = Matrix3::zeros();
    for ((x, y), &w) in src.iter().zip(dst).zip(weights) {
        let a = x.coords - mean_src;
        let b = y.coords - mean_dst;
        m += (w * b) * a.transpose();
        cx += (w * a) * a.transpose();
        cy += (w * b) * b.transpose();
    }
    let tol = options.rank_tolerance;
    check_rank(&cx, "centred weighted covariance of the source points", tol)?;
    check_rank(
        &cy,
        "centred weighted covariance of the destination points",
        tol,
    )?;
    check_rank(&m, "weighted cross-covariance", tol)?;

    let svd = m.svd(true, true);
    let (Some(u0), Some(v_t0)) = (svd.u, svd.v_t) else {
        return Err(GeometryError::DecompositionFailed {
            what: "SVD of the Kabsch cross-covariance",
        });
    };
    // Sort descending so the reflection fix flips the smallest singular direction.
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    let mut u = Matrix3::zeros();
    let mut v = Matrix3::zeros();
    let mut s = Vector3::zeros();
    for (dst_col, &k) in order.iter().enumerate() {
        u.set_column(dst_col, &u0.column(k));
        v.set_column(dst_col, &v_t0.row(k).transpose());
        s[dst_col] = svd.singular_values[k];
    }
    let reflected = (u * v.transpose()).determinant() < 0.0;
    let mut d = Matrix3::identity();
    if reflected {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * v.transpose();
    if r.iter().any(|c| !c.is_finite()) {
        return Err(GeometryError::DecompositionFailed {
            what: "SVD of the Kabsch cross-covariance",
        });
    }
    let rotation = So3::from_matrix_unchecked(r);
    let translation = mean_dst - r * mean_src;
    Ok(KabschSolution {
        pose: Se3::new(rotation, translation),
        mean_src,
        mean_dst,
        total_weight,
        u,
        v,
        singular_values: s,
        reflected,
        options: *options,
    })
}

/// The weighted residual `sum_k w_k |T x_k - y_k|^2` of a pose (no validation beyond
/// lengths).
pub fn weighted_residual(
    pose: &Se3,
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: &[f64],
) -> Result<f64, GeometryError> {
    if dst.len() != src.len() || weights.len() != src.len() {
        return Err(GeometryError::LengthMismatch {
            what: "residual inputs",
            expected: src.len(),
            found: dst.len().min(weights.len()),
        });
    }
    Ok(src
        .iter()
        .zip(dst)
        .zip(weights)
        .map(|((x, y), &w)| w * (pose.transform_point(x) - y).norm_squared())
        .sum())
}
