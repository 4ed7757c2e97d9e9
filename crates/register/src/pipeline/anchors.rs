//! Anchor point learning (paper, Anchor Point Learning / Matching): coarse Sinkhorn
//! matching between every pair of frames, the cycle-consistent multi-matching whose
//! universe points become the anchors, the initial poses from the anchors, and the
//! refinement of the anchors' 3D locations by reprojection error.

use anchorreg_geometry::kabsch::kabsch;
use anchorreg_geometry::lm::{LmOptions, Observation, anchor_from_depth, refine_anchor_points};
use anchorreg_geometry::sync::{PairwisePose, SyncOptions, synchronize};
use anchorreg_geometry::{PinholeCamera, Se3};
use anchorreg_matching::multimatch::{
    DensePairwise, MultiMatchOptions, Sparsify, multi_match_dense,
};
use anchorreg_matching::sinkhorn::{BackwardOptions, SinkhornOptions};
use nalgebra::{Point2, Point3};
use tch::{Kind, Tensor};

use super::clip::{PointGrid, PreparedClip};
use crate::RegisterError;
use crate::bridge::Tape;
use crate::kernels::SinkhornOp;

/// The coarse soft matchings of every pair `i < j` of a clip.
pub struct CoarseMatching {
    /// `(i, j, plan)`: the augmented Sinkhorn plan `[N_i + 1, N_j + 1]` (with gradient).
    pub plans: Vec<(usize, usize, Tensor)>,
}

/// Relative residual of the conjugate-gradient solve in the coarse Sinkhorn's backward
/// pass: about the rounding of the `f32` plan it is solved on (the default, `1e-10`, is
/// for `f64` plans).
pub const COARSE_BACKWARD_TOLERANCE: f64 = 1e-6;

/// Coarse matching: scores `S_ij = <f_i, f_j> / tau` between the unit descriptors of the
/// 1/4-resolution cells, Sinkhorn with the learned dustbin score, in `f32`: each of the
/// plan's passes streams `(N_i + 1)(N_j + 1)` entries, 67 MB at 4096 cells a frame.
pub fn coarse_matching(
    tape: &mut Tape,
    descriptors: &Tensor,
    temperature: &Tensor,
    dustbin: &Tensor,
    iterations: usize,
) -> Result<CoarseMatching, RegisterError> {
    let size = descriptors.size();
    let (v, d) = (size[0], size[1]);
    let flat = descriptors.view([v, d, -1]).transpose(1, 2); // [V, N, D]
    let options = SinkhornOptions::to_tolerance(1e-6, iterations);
    // A backward residual below the f32 plan's own rounding buys nothing.
    let backward = BackwardOptions {
        tolerance: COARSE_BACKWARD_TOLERANCE,
        ..BackwardOptions::default()
    };
    let mut plans = Vec::new();
    for i in 0..v {
        for j in (i + 1)..v {
            let scores = flat.get(i).matmul(&flat.get(j).transpose(0, 1)) / temperature;
            let plan = tape
                .apply(
                    Box::new(SinkhornOp::<f32>::with_backward(options, backward)),
                    &[&scores, dustbin],
                )?
                .remove(0);
            plans.push((i as usize, j as usize, plan));
        }
    }
    Ok(CoarseMatching { plans })
}

/// The inner `[N_i, N_j]` block of an augmented plan (without the dustbins).
pub fn inner(plan: &Tensor) -> Tensor {
    let s = plan.size();
    plan.narrow(0, 0, s[0] - 1).narrow(1, 0, s[1] - 1)
}

/// The anchors of a clip: universe points of the multi-matching with valid depth.
#[derive(Debug, Clone)]
pub struct Anchors {
    /// Per anchor, per frame: its pixel on the 1/2-resolution grid, where observed.
    pub pixels: Vec<Vec<Option<Point2<f64>>>>,
    /// Per anchor, per frame: its 3D point in that frame's camera coordinates.
    pub points: Vec<Vec<Option<[f64; 3]>>>,
    /// The multi-matching's cycle error (fraction of input mass it rejects).
    pub cycle_error: f64,
}

impl Anchors {
    /// Number of anchors.
    pub fn len(&self) -> usize {
        self.pixels.len()
    }

    /// Whether there is no anchor.
    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }

    /// Anchors observed in both frames `i` and `j`.
    pub fn shared(&self, i: usize, j: usize) -> Vec<usize> {
        (0..self.len())
            .filter(|&a| self.points[a][i].is_some() && self.points[a][j].is_some())
            .collect()
    }
}

/// Cycle-consistent anchors from the coarse plans: multi-matching of the detached inner
/// plans, then the universe points seen in the most frames, with valid depth where seen,
/// at most `max_anchors`.
pub fn extract_anchors(
    coarse: &CoarseMatching,
    clip: &PreparedClip,
    universe: usize,
    max_anchors: usize,
    seed: u64,
) -> Result<Anchors, RegisterError> {
    let views = clip.views();
    let sizes: Vec<usize> = clip.quarter.iter().map(|g| g.points.len()).collect();
    let dense: Vec<Vec<f64>> = coarse
        .plans
        .iter()
        .map(|(_, _, plan)| {
            let block = inner(&plan.detach())
                .to_kind(Kind::Double)
                .contiguous()
                .view([-1]);
            Vec::<f64>::try_from(&block).map_err(RegisterError::torch("coarse plan to host"))
        })
        .collect::<Result<_, _>>()?;
    let pairs: Vec<DensePairwise<'_>> = coarse
        .plans
        .iter()
        .zip(&dense)
        .map(|((i, j, _), values)| DensePairwise {
            i: *i,
            j: *j,
            values,
        })
        .collect();
    let mut options = MultiMatchOptions::new(universe.min(*sizes.iter().min().unwrap_or(&1)));
    options.seed = seed;
    let matching = multi_match_dense(&sizes, &pairs, Sparsify::default(), &options)
        .map_err(RegisterError::matching("multi-matching"))?;

    let mut members: Vec<Vec<Option<usize>>> = vec![vec![None; views]; matching.universe_size];
    for (frame, assignment) in matching.assignments.iter().enumerate() {
        for (cell, id) in assignment.iter().enumerate() {
            if let Some(id) = id {
                members[*id][frame] = Some(cell);
            }
        }
    }
    let mut pixels = Vec::new();
    let mut points = Vec::new();
    for member in members {
        let mut px = vec![None; views];
        let mut pt = vec![None; views];
        for (frame, cell) in member.iter().enumerate() {
            let Some(cell) = cell else { continue };
            let grid = &clip.quarter[frame];
            if !grid.valid[*cell] {
                continue;
            }
            let (cu, cv) = ((cell % grid.width) as f64, (cell / grid.width) as f64);
            // The centre of quarter cell (cu, cv) on the half grid (pixel centres at integers).
            px[frame] = Some(Point2::new(2.0 * cu + 0.5, 2.0 * cv + 0.5));
            pt[frame] = Some(grid.points[*cell]);
        }
        if pt.iter().filter(|p| p.is_some()).count() >= 2 {
            pixels.push(px);
            points.push(pt);
        }
        if pixels.len() == max_anchors {
            break;
        }
    }
    Ok(Anchors {
        pixels,
        points,
        cycle_error: matching.cycle_error,
    })
}

/// What [`poses_from_anchors`] estimated, with the pairs it could not use counted.
#[derive(Debug, Clone, PartialEq)]
pub struct AnchorPoses {
    /// Camera-to-world poses, view 0 at the identity.
    pub poses_wc: Vec<Se3>,
    /// Pairs whose shared anchors gave a Kabsch pose.
    pub pairs_posed: usize,
    /// Pairs with fewer than 3 shared anchors or a degenerate Kabsch.
    pub pairs_skipped: usize,
    /// Whether the synchronization succeeded; when it did not (no pair posed, or a
    /// degenerate graph), every pose is the identity.
    pub synchronized: bool,
}

/// Camera-to-world poses from the anchors alone: Kabsch on the shared anchors of every
/// pair with at least 3 of them (confidence: their number), then synchronization. Views
/// the anchors do not connect keep the identity relative to view 0; the counts say how
/// many pairs were left out and whether the synchronization fell back to identities.
pub fn poses_from_anchors(anchors: &Anchors, views: usize) -> AnchorPoses {
    let mut edges = Vec::new();
    let mut pairs_skipped = 0;
    for i in 0..views {
        for j in (i + 1)..views {
            let shared = anchors.shared(i, j);
            if shared.len() < 3 {
                pairs_skipped += 1;
                continue;
            }
            let src: Vec<Point3<f64>> = shared
                .iter()
                .map(|&a| Point3::from(anchors.points[a][i].unwrap_or_default()))
                .collect();
            let dst: Vec<Point3<f64>> = shared
                .iter()
                .map(|&a| Point3::from(anchors.points[a][j].unwrap_or_default()))
                .collect();
            match kabsch(&src, &dst, &vec![1.0; src.len()]) {
                Ok(solution) => edges.push(PairwisePose {
                    i,
                    j,
                    t_ij: solution.pose,
                    confidence: shared.len() as f64,
                }),
                Err(_) => pairs_skipped += 1,
            }
        }
    }
    let pairs_posed = edges.len();
    let (poses_wc, synchronized) = match synchronize(views, &edges, &SyncOptions::default()) {
        Ok(sync) => (sync.poses, true),
        Err(_) => (vec![Se3::identity(); views], false),
    };
    AnchorPoses {
        poses_wc,
        pairs_posed,
        pairs_skipped,
        synchronized,
    }
}

/// Refines the anchors' 3D locations by robust reprojection error over the frames that
/// observe them, with the poses `poses_wc` held fixed (geometry crate's
/// Levenberg-Marquardt), and writes the refined points back in every observing frame's
/// camera coordinates. Anchors the solver rejects keep their depth points; returns how
/// many did.
pub fn refine_anchors(anchors: &mut Anchors, grids: &[PointGrid], poses_wc: &[Se3]) -> usize {
    let mut unrefined = 0;
    let cameras: Vec<PinholeCamera> = grids.iter().map(|g| g.camera).collect();
    let poses_cw: Vec<Se3> = poses_wc.iter().map(Se3::inverse).collect();
    for a in 0..anchors.len() {
        let observations: Vec<Observation> = anchors.pixels[a]
            .iter()
            .enumerate()
            .filter_map(|(frame, px)| px.map(|pixel| Observation { frame, pixel }))
            .collect();
        let Some(first) = observations.first() else {
            unrefined += 1;
            continue;
        };
        let Some(p) = anchors.points[a][first.frame] else {
            unrefined += 1;
            continue;
        };
        let Ok(initial) = anchor_from_depth(
            &cameras[first.frame],
            &poses_cw[first.frame],
            &first.pixel,
            p[2],
        ) else {
            unrefined += 1;
            continue;
        };
        let Ok(refined) = refine_anchor_points(
            &cameras,
            &poses_cw,
            &[initial],
            std::slice::from_ref(&observations),
            &LmOptions::default(),
        ) else {
            unrefined += 1;
            continue;
        };
        let world = refined.anchors[0].point;
        for obs in &observations {
            let x = poses_cw[obs.frame].transform_point(&world);
            if x.z > 0.0 {
                anchors.points[a][obs.frame] = Some([x.x, x.y, x.z]);
            }
        }
    }
    unrefined
}
