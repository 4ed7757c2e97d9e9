//! The view graph: validated pairwise poses in sparse block storage.
//!
//! Each view `j` keeps an adjacency list of [`Block`]s, one per incident edge, holding
//! the relative pose that maps the neighbour `i` into `j` (`T_ij` itself for an edge
//! stored as `(i, j)`, its inverse for an edge stored as `(j, i)`) and the normalised
//! weight `w_ji = c_e / ((1 + sigma) d_j)`, where `d_j` is the summed confidence of `j`'s
//! edges and `sigma` the self weight. With the diagonal weight `sigma / (1 + sigma)` every
//! row sums to one. A power-iteration step touches each block once: `O(edges)`.

use nalgebra::{Matrix3, Vector3};

use super::{PairwisePose, SyncOptions};
use crate::{GeometryError, Se3};

/// One off-diagonal block of row `j` of the synchronization matrix.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Block {
    /// The neighbour `i` whose estimate this block carries into `j`.
    pub from: usize,
    /// The edge's position in the input list.
    pub edge: usize,
    /// True when the edge is stored as `(from, j)`, so `rotation`/`translation` are the
    /// edge's own `T_ij`; false when they are its inverse.
    pub forward: bool,
    /// `w_ji = c_e / ((1 + sigma) d_j)`.
    pub weight: f64,
    /// Rotation of the pose mapping `from` into `j`.
    pub rotation: Matrix3<f64>,
    /// Translation of the pose mapping `from` into `j`.
    pub translation: Vector3<f64>,
}

/// Validated pairwise relative poses of `n_views` views, stored as adjacency lists of
/// blocks. Build once per set of pairwise estimates; every synchronization step and VJP
/// reads it.
#[derive(Debug, Clone)]
pub struct ViewGraph {
    pub(crate) n_views: usize,
    pub(crate) edges: Vec<PairwisePose>,
    /// `rows[j]`: the blocks of row `j`.
    pub(crate) rows: Vec<Vec<Block>>,
    /// `d_j`: the summed confidence of view `j`'s edges.
    pub(crate) degree: Vec<f64>,
    /// `sigma`: diagonal weight relative to `d_j`.
    pub(crate) self_weight: f64,
}

impl ViewGraph {
    /// Validates the pairwise poses and builds the block storage.
    ///
    /// Each [`PairwisePose`] holds `T_ij = inv(T_wc_j) * T_wc_i`, mapping camera-`i` points
    /// into camera `j`, and a confidence `c_ij >= 0`; a pair may appear once, in either
    /// direction, and missing pairs are simply absent. Errors: no views; an edge naming a
    /// view `>= n_views` or joining a view to itself; a repeated pair; a non-finite pose or
    /// confidence; a negative confidence; an invalid self weight; views that no chain of
    /// positive-confidence edges joins to view 0 (listed in the error).
    pub fn new(
        n_views: usize,
        edges: &[PairwisePose],
        options: &SyncOptions,
    ) -> Result<Self, GeometryError> {
        if n_views == 0 {
            return Err(GeometryError::EmptyInput { what: "views" });
        }
        let sigma = options.self_weight;
        if !sigma.is_finite() || sigma < 0.0 {
            return Err(GeometryError::InvalidValue {
                what: "self_weight",
                value: sigma,
                reason: "must be finite and >= 0",
            });
        }
        let mut seen = std::collections::HashMap::with_capacity(edges.len());
        for (e, p) in edges.iter().enumerate() {
            if p.i >= n_views || p.j >= n_views || p.i == p.j {
                return Err(GeometryError::InvalidEdge {
                    edge: e,
                    i: p.i,
                    j: p.j,
                    n_views,
                });
            }
            if let Some(first) = seen.insert((p.i.min(p.j), p.i.max(p.j)), e) {
                return Err(GeometryError::DuplicateEdge {
                    first,
                    second: e,
                    i: p.i,
                    j: p.j,
                });
            }
            if !pose_is_finite(&p.t_ij) {
                return Err(GeometryError::NonFiniteAt {
                    what: "pairwise pose",
                    index: e,
                });
            }
            if !p.confidence.is_finite() {
                return Err(GeometryError::NonFiniteAt {
                    what: "pairwise confidence",
                    index: e,
                });
            }
            if p.confidence < 0.0 {
                return Err(GeometryError::InvalidValue {
                    what: "pairwise confidence",
                    value: p.confidence,
                    reason: "confidences must be >= 0",
                });
            }
        }
        check_connected(n_views, edges)?;

        let mut degree = vec![0.0; n_views];
        for p in edges {
            degree[p.i] += p.confidence;
            degree[p.j] += p.confidence;
        }
        let mut rows: Vec<Vec<Block>> = vec![Vec::new(); n_views];
        for (e, p) in edges.iter().enumerate() {
            let r = *p.t_ij.rotation.matrix();
            let t = p.t_ij.translation;
            // Row j receives i through T_ij; row i receives j through T_ij^-1.
            rows[p.j].push(Block {
                from: p.i,
                edge: e,
                forward: true,
                weight: p.confidence / ((1.0 + sigma) * degree[p.j]),
                rotation: r,
                translation: t,
            });
            rows[p.i].push(Block {
                from: p.j,
                edge: e,
                forward: false,
                weight: p.confidence / ((1.0 + sigma) * degree[p.i]),
                rotation: r.transpose(),
                translation: -(r.transpose() * t),
            });
        }
        Ok(Self {
            n_views,
            edges: edges.to_vec(),
            rows,
            degree,
            self_weight: sigma,
        })
    }

    /// The number of views.
    pub fn n_views(&self) -> usize {
        self.n_views
    }

    /// The pairwise poses, as given.
    pub fn edges(&self) -> &[PairwisePose] {
        &self.edges
    }

    /// The diagonal weight `sigma / (1 + sigma)` of every row.
    pub(crate) fn diagonal_weight(&self) -> f64 {
        self.self_weight / (1.0 + self.self_weight)
    }

    /// Camera-to-world poses (view 0 at the identity) chained along a maximum-confidence
    /// spanning tree grown from view 0 (Prim's algorithm). Exact for consistent pairwise
    /// poses; the cold start of [`ViewGraph::solve`].
    pub fn spanning_tree_poses(&self) -> Vec<Se3> {
        let n = self.n_views;
        // x[k]: the pose mapping view 0 into view k, i.e. inv(T_wc_k) with T_wc_0 = I.
        let mut x: Vec<Option<Se3>> = vec![None; n];
        x[0] = Some(Se3::identity());
        let mut heap = std::collections::BinaryHeap::new();
        let frontier = |heap: &mut std::collections::BinaryHeap<HeapItem>, i: usize| {
            // Row i's blocks name each neighbour of i; the edge tells the direction.
            for b in &self.rows[i] {
                let c = self.edges[b.edge].confidence;
                if c > 0.0 {
                    heap.push(HeapItem {
                        confidence: c,
                        from: i,
                        to: b.from,
                        edge: b.edge,
                    });
                }
            }
        };
        frontier(&mut heap, 0);
        while let Some(item) = heap.pop() {
            if x[item.to].is_some() {
                continue;
            }
            let p = &self.edges[item.edge];
            // The pose mapping `from` into `to`.
            let rel = if p.i == item.from {
                p.t_ij
            } else {
                p.t_ij.inverse()
            };
            let x_from = x[item.from].unwrap_or_else(Se3::identity);
            x[item.to] = Some(rel * x_from);
            frontier(&mut heap, item.to);
        }
        // Connectivity was checked at construction, so every view is reached.
        x.into_iter()
            .map(|p| p.unwrap_or_else(Se3::identity).inverse())
            .collect()
    }
}

#[derive(Debug, Clone, Copy)]
struct HeapItem {
    confidence: f64,
    from: usize,
    to: usize,
    edge: usize,
}

impl PartialEq for HeapItem {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == std::cmp::Ordering::Equal
    }
}
impl Eq for HeapItem {}
impl PartialOrd for HeapItem {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for HeapItem {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        // Highest confidence first; ties by edge index for determinism.
        self.confidence
            .total_cmp(&other.confidence)
            .then_with(|| other.edge.cmp(&self.edge))
    }
}

pub(crate) fn pose_is_finite(p: &Se3) -> bool {
    p.rotation.matrix().iter().all(|v| v.is_finite()) && p.translation.iter().all(|v| v.is_finite())
}

/// Errors with the views that positive-confidence edges do not join to view 0.
fn check_connected(n_views: usize, edges: &[PairwisePose]) -> Result<(), GeometryError> {
    let mut parent: Vec<usize> = (0..n_views).collect();
    fn find(parent: &mut [usize], mut a: usize) -> usize {
        while parent[a] != a {
            parent[a] = parent[parent[a]];
            a = parent[a];
        }
        a
    }
    for p in edges.iter().filter(|p| p.confidence > 0.0) {
        let (a, b) = (find(&mut parent, p.i), find(&mut parent, p.j));
        if a != b {
            parent[a] = b;
        }
    }
    let root = find(&mut parent, 0);
    let isolated: Vec<usize> = (0..n_views)
        .filter(|&k| find(&mut parent, k) != root)
        .collect();
    if isolated.is_empty() {
        Ok(())
    } else {
        Err(GeometryError::DisconnectedViews { isolated })
    }
}
