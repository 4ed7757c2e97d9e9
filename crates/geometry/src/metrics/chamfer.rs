//! Chamfer distance between point clouds.
//!
//! With `d(p, Q) = min_{q in Q} |p - q|` (Euclidean, not squared):
//!
//! - `source_to_target = mean_{p in P} d(p, Q)`,
//! - `target_to_source = mean_{q in Q} d(q, P)`,
//! - `symmetric = (source_to_target + target_to_source) / 2`.
//!
//! `symmetric` is the number this crate calls *the* chamfer distance; it is in the
//! clouds' unit (metres for depth back-projections). Implementations that report the sum
//! of the two directed means, or squared distances (PyTorch3D's default), differ by a
//! factor of two or in kind; [`ChamferDistance`] keeps both directed terms so any of
//! them can be rebuilt. UR&R evaluates the chamfer distance of the *aligned* clouds:
//! [`aligned_chamfer_distance`] first maps the source cloud into the target camera.

use nalgebra::Point3;
use rayon::prelude::*;
use serde::Serialize;

use super::kdtree::KdTree3;
use crate::{GeometryError, Se3};

/// Queries at or below this count run sequentially.
const PARALLEL_MIN_QUERIES: usize = 4096;

/// The two directed chamfer terms and their mean.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ChamferDistance {
    /// Mean distance from each source point to its nearest target point.
    pub source_to_target: f64,
    /// Mean distance from each target point to its nearest source point.
    pub target_to_source: f64,
    /// `(source_to_target + target_to_source) / 2`.
    pub symmetric: f64,
}

/// The chamfer distance between `source` and `target` (module docs give the definition).
/// Rejects empty and non-finite clouds.
///
/// ```
/// # use anchorreg_geometry::metrics::chamfer_distance;
/// # use nalgebra::Point3;
/// let a = [Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0)];
/// let b = [Point3::new(0.0, 0.5, 0.0)];
/// let cd = chamfer_distance(&a, &b).unwrap();
/// approx::assert_relative_eq!(cd.source_to_target, (0.5 + 1.25f64.sqrt()) / 2.0);
/// approx::assert_relative_eq!(cd.target_to_source, 0.5);
/// ```
pub fn chamfer_distance(
    source: &[Point3<f64>],
    target: &[Point3<f64>],
) -> Result<ChamferDistance, GeometryError> {
    let source_tree = KdTree3::new(source).map_err(|e| rename(e, "chamfer source cloud"))?;
    let target_tree = KdTree3::new(target).map_err(|e| rename(e, "chamfer target cloud"))?;
    let source_to_target = mean_nearest(&target_tree, source);
    let target_to_source = mean_nearest(&source_tree, target);
    Ok(ChamferDistance {
        source_to_target,
        target_to_source,
        symmetric: 0.5 * (source_to_target + target_to_source),
    })
}

/// The chamfer distance between `T_ij * source` and `target`, where `t_ij` is a relative
/// pose `T_ij = inv(T_wc_j) * T_wc_i` mapping the source camera `i` into the target
/// camera `j` (an estimate, to score a registration).
pub fn aligned_chamfer_distance(
    source: &[Point3<f64>],
    target: &[Point3<f64>],
    t_ij: &Se3,
) -> Result<ChamferDistance, GeometryError> {
    if t_ij.to_matrix4().iter().any(|v| !v.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "alignment pose",
        });
    }
    let moved: Vec<Point3<f64>> = source.iter().map(|p| t_ij.transform_point(p)).collect();
    chamfer_distance(&moved, target)
}

fn mean_nearest(tree: &KdTree3, queries: &[Point3<f64>]) -> f64 {
    let sum: f64 = if queries.len() > PARALLEL_MIN_QUERIES {
        // Collect then sum in order, so the result does not depend on the thread count.
        let d: Vec<f64> = queries.par_iter().map(|q| tree.nearest(q).1).collect();
        d.iter().sum()
    } else {
        queries.iter().map(|q| tree.nearest(q).1).sum()
    };
    sum / queries.len() as f64
}

fn rename(e: GeometryError, what: &'static str) -> GeometryError {
    match e {
        GeometryError::EmptyInput { .. } => GeometryError::EmptyInput { what },
        GeometryError::NonFiniteAt { index, .. } => GeometryError::NonFiniteAt { what, index },
        other => other,
    }
}
