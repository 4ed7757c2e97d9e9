//! The projected power-iteration step on the sparse block matrix, and the solver that
//! repeats it.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use super::graph::{ViewGraph, pose_is_finite};
use super::project::{Projection, project_to_so3};
use super::{SyncOptions, SyncSolution};
use crate::{GeometryError, Se3, So3};

/// Graphs with at least this many views compute their rows in parallel.
const PARALLEL_MIN_VIEWS: usize = 64;

/// A pose as a plain rotation matrix and translation: `X_k`, mapping view 0 into view `k`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Rt {
    pub r: Matrix3<f64>,
    pub t: Vector3<f64>,
}

/// `X_k = inv(T_wc_k) * T_wc_0`: `R_k = R_wc_k^T R_wc_0`, `t_k = R_wc_k^T (t_wc_0 - t_wc_k)`.
pub(crate) fn to_gauge_of_view0(t_wc: &[Se3]) -> Vec<Rt> {
    let r0 = *t_wc[0].rotation.matrix();
    let t0 = t_wc[0].translation;
    t_wc.iter()
        .map(|p| {
            let rk_t = p.rotation.matrix().transpose();
            Rt {
                r: rk_t * r0,
                t: rk_t * (t0 - p.translation),
            }
        })
        .collect()
}

/// The row products `(A_j, b_j)` of `L X` (module docs of `sync`).
fn row(graph: &ViewGraph, j: usize, x: &[Rt]) -> (Matrix3<f64>, Vector3<f64>) {
    let s = graph.diagonal_weight();
    let mut a = s * x[j].r;
    let mut b = s * x[j].t;
    for blk in &graph.rows[j] {
        let xi = &x[blk.from];
        a += blk.weight * (blk.rotation * xi.r);
        b += blk.weight * (blk.rotation * xi.t + blk.translation);
    }
    (a, b)
}

/// One step before the gauge fix: the projection of every `A_j` and every `b_j`.
pub(crate) fn raw_step(graph: &ViewGraph, x: &[Rt]) -> (Vec<Projection>, Vec<Vector3<f64>>) {
    let one = |j: usize| {
        let (a, b) = row(graph, j, x);
        (project_to_so3(&a), b)
    };
    if graph.n_views >= PARALLEL_MIN_VIEWS {
        (0..graph.n_views).into_par_iter().map(one).unzip()
    } else {
        (0..graph.n_views).map(one).unzip()
    }
}

/// The gauge fix `Y_j = X'_j inv(X'_0)`: `(R'_j R'_0^T, t'_j - R'_j R'_0^T t'_0)`.
fn regauge(proj: &[Projection], b: &[Vector3<f64>]) -> Vec<Rt> {
    let r0_t = proj[0].rotation.transpose();
    proj.iter()
        .zip(b)
        .map(|(p, bj)| {
            let r = p.rotation * r0_t;
            Rt {
                r,
                t: bj - r * b[0],
            }
        })
        .collect()
}

/// Camera-to-world poses `T_wc_k = inv(X_k)` (with `X_0 = I` these have view 0 at the
/// identity).
fn to_camera_to_world(x: &[Rt]) -> Vec<Se3> {
    x.iter()
        .map(|p| {
            let rt = p.r.transpose();
            Se3::new(So3::from_matrix_unchecked(rt), -(rt * p.t))
        })
        .collect()
}

impl ViewGraph {
    /// The two-view answer: view 0 at the identity, view 1 from the single pairwise pose.
    fn two_view_poses(&self) -> Vec<Se3> {
        let p = &self.edges[0];
        // T_01 maps 0 into 1, so T_wc_1 = inv(T_01); T_10 = inv(T_wc_0) T_wc_1 = T_wc_1.
        let t_wc_1 = if p.i == 0 { p.t_ij.inverse() } else { p.t_ij };
        vec![Se3::identity(), t_wc_1]
    }

    pub(crate) fn check_warm_start(&self, warm: &[Se3]) -> Result<(), GeometryError> {
        if warm.len() != self.n_views {
            return Err(GeometryError::LengthMismatch {
                what: "warm-start poses",
                expected: self.n_views,
                found: warm.len(),
            });
        }
        match warm.iter().position(|p| !pose_is_finite(p)) {
            Some(index) => Err(GeometryError::NonFiniteAt {
                what: "warm-start poses",
                index,
            }),
            None => Ok(()),
        }
    }

    /// One synchronization step warm-started from camera-to-world poses `warm` (any
    /// gauge, one per view); returns camera-to-world poses with view 0 at the identity.
    ///
    /// This is the trainer's update: one projected power-iteration step of the sparse
    /// block matrix, `O(edges)` (module docs of [`crate::sync`]). With two views the
    /// result is the pairwise pose and `warm` is only checked.
    pub fn step(&self, warm: &[Se3]) -> Result<Vec<Se3>, GeometryError> {
        self.check_warm_start(warm)?;
        match self.n_views {
            1 => Ok(vec![Se3::identity()]),
            2 => Ok(self.two_view_poses()),
            _ => {
                let x = to_gauge_of_view0(warm);
                let (proj, b) = raw_step(self, &x);
                Ok(to_camera_to_world(&regauge(&proj, &b)))
            }
        }
    }

    /// Repeats [`ViewGraph::step`] from `init` (camera-to-world poses; the spanning-tree
    /// chaining [`ViewGraph::spanning_tree_poses`] when `None`) until no pose moves by
    /// more than `options.tolerance` or `options.max_iterations` steps have run.
    /// `options.self_weight` is the graph's own, fixed at construction.
    pub fn solve(
        &self,
        init: Option<&[Se3]>,
        options: &SyncOptions,
    ) -> Result<SyncSolution, GeometryError> {
        if let Some(init) = init {
            self.check_warm_start(init)?;
        }
        if self.n_views <= 2 {
            let poses = match self.n_views {
                1 => vec![Se3::identity()],
                _ => self.two_view_poses(),
            };
            return Ok(SyncSolution {
                poses,
                iterations: 0,
                converged: true,
                last_change: 0.0,
            });
        }
        let start = match init {
            Some(p) => p.to_vec(),
            None => self.spanning_tree_poses(),
        };
        let mut x = to_gauge_of_view0(&start);
        let mut iterations = 0;
        let mut last_change = 0.0;
        let mut converged = false;
        while iterations < options.max_iterations {
            let (proj, b) = raw_step(self, &x);
            let y = regauge(&proj, &b);
            last_change = x
                .iter()
                .zip(&y)
                .map(|(p, q)| (p.r - q.r).norm() + (p.t - q.t).norm())
                .fold(0.0, f64::max);
            x = y;
            iterations += 1;
            if last_change <= options.tolerance {
                converged = true;
                break;
            }
        }
        Ok(SyncSolution {
            poses: to_camera_to_world(&x),
            iterations,
            converged,
            last_change,
        })
    }
}
