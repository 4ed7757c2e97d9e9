//! SE(3) transformation synchronization of `N` views from confidence-weighted pairwise
//! relative poses, in SyncMatch's homogeneous block formulation, and its
//! vector-Jacobian product.
//!
//! # The block matrix
//!
//! For edges `e = (i, j)` with relative pose `T_ij = inv(T_wc_j) * T_wc_i` (camera `i`
//! into camera `j`) and confidence `c_e >= 0`, let `d_j = sum_{e ~ j} c_e` and fix a self
//! weight `sigma` (default `1/2`, SyncMatch's diagonal of half the summed confidences).
//! The `4N x 4N` block matrix `L` has the row-stochastic blocks
//!
//! `L_jj = sigma / (1 + sigma) I`, `L_ji = c_e / ((1 + sigma) d_j) T_ij`
//!
//! (with `T_ji = inv(T_ij)` for the reverse direction). If the pairwise poses are
//! consistent, `T_ij = X_j inv(X_i)` with `X_k = inv(T_wc_k)`, the stacked `X` is a fixed
//! point: `L X = X`. Its top-left `3 x 3` blocks form the rotation block matrix, whose
//! top-3 eigenvectors are the classical spectral rotation synchronization; its last
//! column averages translations: with `X_i = (R_i, t_i)`,
//!
//! `A_j = sigma' R_j + sum_i w_ji R_ij R_i`, `b_j = sigma' t_j + sum_i w_ji (R_ij t_i + t_ij)`
//!
//! (`sigma' = sigma / (1 + sigma)`, `w_ji = c_e / ((1 + sigma) d_j)`), so the fixed point of
//! the translation part is the Jacobi iteration of the weighted least-squares translations
//! given the rotations.
//!
//! # One step
//!
//! SyncMatch raises the dense `L` to the power `2^10` by repeated squaring (`O(N^3)` per
//! squaring) and reads one block column. This module instead runs the projected power
//! iteration on the sparse `L`, warm-started from the current absolute poses, which costs
//! `O(edges)` per step — the form the trainer needs, one step per inner iteration:
//!
//! 1. `X_k = inv(T_wc_k) * T_wc_0` (the warm start in the gauge of view 0);
//! 2. `(A_j, b_j)` as above, from the adjacency lists of [`ViewGraph`];
//! 3. `R'_j = Proj_SO(3)(A_j)` (SVD with the reflection fix), `t'_j = b_j`; since the rows
//!    of `L` sum to one the homogeneous mass stays 1 and SyncMatch's division by it is
//!    the identity;
//! 4. the gauge is fixed again with view 0 at the identity and the result returned as
//!    camera-to-world poses: `R_wc_j = R'_0 R'_j^T`, `t_wc_j = t'_0 - R'_0 R'_j^T t'_j`.
//!
//! [`ViewGraph::solve`] repeats the step to convergence from a maximum-confidence
//! spanning-tree chaining ([`ViewGraph::spanning_tree_poses`]), exact for consistent
//! input. Two views fall back to the pairwise pose, as in SyncMatch. The dense spectral
//! solution with faer's self-adjoint eigendecomposition lives in [`mod@reference`], as a
//! check and a benchmark baseline. On long sparse sequences the power iteration needs
//! `O(N^2)` steps to converge; [`ViewGraph::solve_spectral`] ([`spectral`]) computes the
//! same spectral solution with sparse Cholesky factorizations instead.
//!
//! # Gradients
//!
//! [`ViewGraph::step_vjp`] pulls Euclidean gradients of the output poses ([`PoseGrad`]:
//! `dL/dR` treating `R` as an unconstrained 3x3 matrix, and `dL/dt`) back to the pairwise
//! poses, the confidences and the warm start; see [`vjp`] for the equations.
//!
//! [`PoseGrad`]: crate::se3::PoseGrad

mod graph;
pub(crate) mod power;
mod project;
pub mod reference;
pub mod spectral;
pub mod vjp;

pub use graph::ViewGraph;
pub use vjp::StepGradients;

use crate::{GeometryError, Se3};

/// One pairwise measurement of the view graph.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairwisePose {
    /// The source view.
    pub i: usize,
    /// The target view.
    pub j: usize,
    /// The relative pose `T_ij = inv(T_wc_j) * T_wc_i`, mapping camera-`i` points into
    /// camera `j`.
    pub t_ij: Se3,
    /// Confidence `c_ij >= 0`; zero removes the edge's influence (but keeps its gradient).
    pub confidence: f64,
}

/// Settings of the synchronization.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyncOptions {
    /// `sigma`: the diagonal weight of each row relative to the view's summed
    /// confidences. SyncMatch's `1/2` by default; it keeps the iteration from oscillating
    /// on bipartite graphs such as chains.
    pub self_weight: f64,
    /// Most power-iteration steps [`ViewGraph::solve`] runs.
    pub max_iterations: usize,
    /// [`ViewGraph::solve`] stops once no view's pose moves by more than this in a step
    /// (`|dR|_F + |dt|`, in the gauge of view 0).
    pub tolerance: f64,
}

impl Default for SyncOptions {
    fn default() -> Self {
        Self {
            self_weight: 0.5,
            max_iterations: 100,
            tolerance: 1e-10,
        }
    }
}

/// The result of [`ViewGraph::solve`].
#[derive(Debug, Clone, PartialEq)]
pub struct SyncSolution {
    /// Camera-to-world poses `T_wc_k`, with view 0 at the identity.
    pub poses: Vec<Se3>,
    /// Power-iteration steps run.
    pub iterations: usize,
    /// Whether the last step moved every pose by at most the tolerance.
    pub converged: bool,
    /// The largest pose change of the last step (0 when no step ran).
    pub last_change: f64,
}

/// Synchronizes `n_views` views from pairwise poses (`T_ij` maps camera `i` into camera
/// `j`) with the default cold start: builds the [`ViewGraph`] and calls
/// [`ViewGraph::solve`].
///
/// ```
/// # use anchorreg_geometry::{Se3, So3};
/// # use anchorreg_geometry::sync::{PairwisePose, SyncOptions, synchronize};
/// # use nalgebra::{Matrix3, Vector3};
/// let rz = So3::from_matrix(Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)).unwrap();
/// let t_wc = [
///     Se3::identity(),
///     Se3::new(rz, Vector3::new(1.0, 0.0, 0.0)),
///     Se3::new(rz * rz, Vector3::new(1.0, 1.0, 0.0)),
/// ];
/// let edges: Vec<PairwisePose> = [(0, 1), (1, 2), (0, 2)]
///     .iter()
///     .map(|&(i, j)| PairwisePose { i, j, t_ij: Se3::relative(&t_wc[i], &t_wc[j]), confidence: 1.0 })
///     .collect();
/// let sol = synchronize(3, &edges, &SyncOptions::default()).unwrap();
/// for (est, gt) in sol.poses.iter().zip(&t_wc) {
///     approx::assert_relative_eq!(est.to_matrix4(), gt.to_matrix4(), epsilon = 1e-12);
/// }
/// ```
pub fn synchronize(
    n_views: usize,
    edges: &[PairwisePose],
    options: &SyncOptions,
) -> Result<SyncSolution, GeometryError> {
    ViewGraph::new(n_views, edges, options)?.solve(None, options)
}
