//! Anchor point learning (paper, Anchor Point Learning / Matching): coarse Sinkhorn
//! matching between every pair of frames, the cycle-consistent multi-matching whose
//! universe points become the anchors, the initial poses from the anchors, and the
//! refinement of the anchors' 3D locations by reprojection error.

use anchorreg_geometry::kabsch::kabsch;
use anchorreg_geometry::lm::{
    LmOptions, Observation, anchor_from_depth, refine_anchor_points, refine_anchors_and_poses,
};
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
use crate::bridge::{HostTensor, Tape};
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

/// How [`extract_anchors`] selects and locates the anchors of a clip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AnchorSelection {
    /// Universe size of the multi-matching factorization (capped at the smallest frame's
    /// cell count).
    pub universe: usize,
    /// Anchors kept at most.
    pub max_anchors: usize,
    /// Views an anchor must be seen in with valid depth: `0` means every view of the clip
    /// (the paper's "visible in every view"); at least 2 either way.
    pub min_views: usize,
    /// Locate each anchor at the fine pixel of its coarse cell whose upsampled descriptor
    /// best matches the anchor's (the paper's "up-sample the feature map and
    /// correspondences"); otherwise at the cell's centre with the cell's depth point.
    pub upsampled: bool,
    /// Seed of the factorization's random start.
    pub seed: u64,
}

/// Cycle-consistent anchors from the coarse plans: multi-matching of the detached inner
/// plans, then the universe points seen with valid depth in at least
/// [`AnchorSelection::min_views`] frames, in universe order, at most
/// [`AnchorSelection::max_anchors`].
///
/// `descriptors` (`[V, D, H/4, W/4]`, unit columns) are the coarse descriptors the plans
/// were computed from; they locate the anchors when [`AnchorSelection::upsampled`] is set.
/// With `upsampled`, an anchor's descriptor is the normalized sum of its cells'
/// descriptors `f_a`; in each frame, of the four fine (1/2) pixels of its cell with
/// valid depth, the one whose bilinearly upsampled descriptor has the largest `<f_a, .>`
/// becomes its pixel, and that pixel's depth point its 3D point.
pub fn extract_anchors(
    coarse: &CoarseMatching,
    clip: &PreparedClip,
    descriptors: &Tensor,
    selection: &AnchorSelection,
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
    let universe = selection.universe.min(*sizes.iter().min().unwrap_or(&1));
    let mut options = MultiMatchOptions::new(universe);
    options.seed = selection.seed;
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
    let locator = if selection.upsampled {
        Some(UpsampledLocator::new(descriptors, clip)?)
    } else {
        None
    };
    let min_views = match selection.min_views {
        0 => views,
        n => n.min(views),
    }
    .max(2);
    let mut candidates: Vec<Locations> = Vec::new();
    for member in members {
        // Only cells with valid depth count as observations.
        let cells: Vec<Option<usize>> = member
            .iter()
            .enumerate()
            .map(|(frame, cell)| cell.filter(|&c| clip.quarter[frame].valid[c]))
            .collect();
        if cells.iter().flatten().count() < min_views {
            continue;
        }
        let located = match &locator {
            Some(locator) => locator.locate(&cells, clip),
            None => centre_locations(&cells, clip),
        };
        if located.1.iter().flatten().count() >= min_views {
            candidates.push(located);
        }
    }
    candidates.truncate(selection.max_anchors);
    let (pixels, points) = candidates.into_iter().unzip();
    Ok(Anchors {
        pixels,
        points,
        cycle_error: matching.cycle_error,
    })
}

type Locations = (Vec<Option<Point2<f64>>>, Vec<Option<[f64; 3]>>);

/// The centre of each observed coarse cell on the half grid (pixel centres at integers:
/// quarter cell `(cu, cv)` covers half pixels `2cu, 2cu + 1`) and the cell's depth point.
fn centre_locations(cells: &[Option<usize>], clip: &PreparedClip) -> Locations {
    let mut pixels = vec![None; cells.len()];
    let mut points = vec![None; cells.len()];
    for (frame, cell) in cells.iter().enumerate() {
        let Some(cell) = *cell else { continue };
        let grid = &clip.quarter[frame];
        let (cu, cv) = ((cell % grid.width) as f64, (cell / grid.width) as f64);
        pixels[frame] = Some(Point2::new(2.0 * cu + 0.5, 2.0 * cv + 0.5));
        points[frame] = Some(grid.points[cell]);
    }
    (pixels, points)
}

/// The coarse descriptors on the host, for locating anchors at fine pixels.
struct UpsampledLocator {
    /// `[V][D][H4 * W4]` row-major.
    values: Vec<f32>,
    dim: usize,
    width: usize,
    height: usize,
}

impl UpsampledLocator {
    fn new(descriptors: &Tensor, clip: &PreparedClip) -> Result<Self, RegisterError> {
        let size = descriptors.size();
        let (width, height) = (clip.quarter[0].width, clip.quarter[0].height);
        if size.len() != 4
            || size[0] as usize != clip.views()
            || size[2] as usize != height
            || size[3] as usize != width
        {
            return Err(RegisterError::Shape {
                what: "coarse descriptors for anchor location".into(),
                expected: vec![clip.views() as i64, -1, height as i64, width as i64],
                got: size,
            });
        }
        Ok(Self {
            values: HostTensor::<f32>::from_tensor(descriptors)?.data,
            dim: size[1] as usize,
            width,
            height,
        })
    }

    /// Descriptor entry `d` of coarse cell `(x, y)` of `frame`, with the border clamped.
    fn at(&self, frame: usize, d: usize, x: i64, y: i64) -> f64 {
        let x = x.clamp(0, self.width as i64 - 1) as usize;
        let y = y.clamp(0, self.height as i64 - 1) as usize;
        let plane = self.width * self.height;
        self.values[(frame * self.dim + d) * plane + y * self.width + x] as f64
    }

    /// The bilinearly upsampled descriptor (half-pixel centres, as `align_corners =
    /// false`) at half pixel `(hx, hy)`: coarse coordinate `(h + 0.5) / 2 - 0.5`.
    fn upsampled(&self, frame: usize, hx: usize, hy: usize) -> Vec<f64> {
        let (cx, cy) = (hx as f64 / 2.0 - 0.25, hy as f64 / 2.0 - 0.25);
        let (x0, y0) = (cx.floor(), cy.floor());
        let (fx, fy) = (cx - x0, cy - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        (0..self.dim)
            .map(|d| {
                let top =
                    (1.0 - fx) * self.at(frame, d, x0, y0) + fx * self.at(frame, d, x0 + 1, y0);
                let bottom = (1.0 - fx) * self.at(frame, d, x0, y0 + 1)
                    + fx * self.at(frame, d, x0 + 1, y0 + 1);
                (1.0 - fy) * top + fy * bottom
            })
            .collect()
    }

    fn locate(&self, cells: &[Option<usize>], clip: &PreparedClip) -> Locations {
        let mut anchor = vec![0.0f64; self.dim];
        for (frame, cell) in cells.iter().enumerate() {
            let Some(cell) = *cell else { continue };
            let (x, y) = ((cell % self.width) as i64, (cell / self.width) as i64);
            for (d, a) in anchor.iter_mut().enumerate() {
                *a += self.at(frame, d, x, y);
            }
        }
        let norm = anchor.iter().map(|a| a * a).sum::<f64>().sqrt().max(1e-12);
        anchor.iter_mut().for_each(|a| *a /= norm);
        let mut pixels = vec![None; cells.len()];
        let mut points = vec![None; cells.len()];
        for (frame, cell) in cells.iter().enumerate() {
            let Some(cell) = *cell else { continue };
            let half = &clip.half[frame];
            let (cu, cv) = (cell % self.width, cell / self.width);
            let mut best: Option<(f64, usize, usize)> = None;
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (hx, hy) = (2 * cu + dx, 2 * cv + dy);
                if hx >= half.width || hy >= half.height || !half.valid[hy * half.width + hx] {
                    continue;
                }
                let score: f64 = self
                    .upsampled(frame, hx, hy)
                    .iter()
                    .zip(&anchor)
                    .map(|(u, a)| u * a)
                    .sum();
                if best.is_none_or(|(b, ..)| score > b) {
                    best = Some((score, hx, hy));
                }
            }
            if let Some((_, hx, hy)) = best {
                pixels[frame] = Some(Point2::new(hx as f64, hy as f64));
                points[frame] = Some(half.points[hy * half.width + hx]);
            }
        }
        (pixels, points)
    }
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
        let Some((observations, initial)) = depth_start(anchors, a, &cameras, &poses_cw) else {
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
        write_back(
            anchors,
            a,
            &observations,
            &poses_cw,
            &refined.anchors[0].point,
        );
    }
    unrefined
}

/// Anchor `a`'s observations and its world point back-projected from the depth of its
/// first observation, or `None` when it has none or that depth is unusable.
fn depth_start(
    anchors: &Anchors,
    a: usize,
    cameras: &[PinholeCamera],
    poses_cw: &[Se3],
) -> Option<(Vec<Observation>, Point3<f64>)> {
    let observations: Vec<Observation> = anchors.pixels[a]
        .iter()
        .enumerate()
        .filter_map(|(frame, px)| px.map(|pixel| Observation { frame, pixel }))
        .collect();
    let first = observations.first()?;
    let p = anchors.points[a][first.frame]?;
    let start = anchor_from_depth(
        &cameras[first.frame],
        &poses_cw[first.frame],
        &first.pixel,
        p[2],
    )
    .ok()?;
    Some((observations, start))
}

/// Writes the world point `world` of anchor `a` into each observing frame's camera
/// coordinates, where it lies in front of the camera.
fn write_back(
    anchors: &mut Anchors,
    a: usize,
    observations: &[Observation],
    poses_cw: &[Se3],
    world: &Point3<f64>,
) {
    for obs in observations {
        let x = poses_cw[obs.frame].transform_point(world);
        if x.z > 0.0 {
            anchors.points[a][obs.frame] = Some([x.x, x.y, x.z]);
        }
    }
}

/// Refines the anchors' 3D locations together with the poses of views `1..` (view 0
/// holds the gauge) by robust reprojection error: bundle adjustment over every anchor
/// with a depth start (geometry crate's [`refine_anchors_and_poses`]). The paper
/// optimizes the anchor locations by reprojection error in each outer iteration; the
/// poses are refined with them so that the anchors' pose estimate enters the pixel
/// matching already consistent with them.
///
/// The result is kept only when the robust cost fell and every pose and point is finite;
/// otherwise (or when the adjustment fails) the points are refined with the poses fixed
/// ([`refine_anchors`]). Returns the anchors left unrefined and whether the poses were
/// replaced.
pub fn refine_anchors_and_poses_of_clip(
    anchors: &mut Anchors,
    grids: &[PointGrid],
    poses_wc: &mut [Se3],
) -> (usize, bool) {
    let cameras: Vec<PinholeCamera> = grids.iter().map(|g| g.camera).collect();
    let poses_cw: Vec<Se3> = poses_wc.iter().map(Se3::inverse).collect();
    let mut included = Vec::new();
    let mut initial = Vec::new();
    let mut observations = Vec::new();
    for a in 0..anchors.len() {
        let Some((obs, start)) = depth_start(anchors, a, &cameras, &poses_cw) else {
            continue;
        };
        if obs.len() < 2 {
            continue;
        }
        included.push(a);
        initial.push(start);
        observations.push(obs);
    }
    let adjusted = refine_anchors_and_poses(
        &cameras,
        &poses_cw,
        &initial,
        &observations,
        &[0],
        &LmOptions::default(),
    )
    .ok()
    .filter(|r| {
        r.final_cost <= r.initial_cost
            && r.points
                .iter()
                .all(|p| p.coords.iter().all(|c| c.is_finite()))
            && r.poses_cw.iter().all(|t| {
                t.translation.iter().all(|c| c.is_finite())
                    && t.rotation.matrix().iter().all(|c| c.is_finite())
            })
    });
    let Some(adjusted) = adjusted else {
        return (refine_anchors(anchors, grids, poses_wc), false);
    };
    for (world, (&a, obs)) in adjusted
        .points
        .iter()
        .zip(included.iter().zip(&observations))
    {
        write_back(anchors, a, obs, &adjusted.poses_cw, world);
    }
    for (wc, cw) in poses_wc.iter_mut().zip(&adjusted.poses_cw) {
        *wc = cw.inverse();
    }
    (anchors.len() - included.len(), true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use anchorreg_geometry::PinholeCamera;
    use tch::Device;

    /// A clip of `views` frames with 4x4 coarse and 8x8 fine grids, every pixel at depth
    /// 1 m except where `invalid_fine` says.
    fn clip(views: usize, invalid_fine: &[(usize, usize, usize)]) -> PreparedClip {
        let grid = |size: usize| PointGrid {
            width: size,
            height: size,
            camera: PinholeCamera::new(4.0, 4.0, size as f64 / 2.0, size as f64 / 2.0, 8, 8)
                .unwrap(),
            points: (0..size * size)
                .map(|k| [(k % size) as f64, (k / size) as f64, 1.0])
                .collect(),
            valid: vec![true; size * size],
        };
        let mut half = vec![grid(8); views];
        for &(frame, x, y) in invalid_fine {
            half[frame].valid[y * 8 + x] = false;
        }
        PreparedClip {
            images: Tensor::zeros([views as i64, 3, 16, 16], (Kind::Float, Device::Cpu)),
            half_points: Tensor::zeros([views as i64, 3, 8, 8], (Kind::Float, Device::Cpu)),
            half_valid: Tensor::ones([views as i64, 8, 8], (Kind::Bool, Device::Cpu)),
            half,
            quarter: vec![grid(4); views],
            gt_poses: None,
        }
    }

    #[test]
    fn the_upsampled_descriptor_is_libtorch_bilinear_without_aligned_corners() {
        let clip = clip(2, &[]);
        let descriptors = Tensor::rand([2, 3, 4, 4], (Kind::Float, Device::Cpu));
        let locator = UpsampledLocator::new(&descriptors, &clip).unwrap();
        let reference = descriptors.upsample_bilinear2d([8, 8], false, None, None);
        for (frame, hx, hy) in [(0, 0, 0), (0, 3, 5), (1, 7, 7), (1, 4, 1)] {
            let ours = locator.upsampled(frame, hx, hy);
            for (d, value) in ours.iter().enumerate() {
                let want = reference.double_value(&[frame as i64, d as i64, hy as i64, hx as i64]);
                assert!((value - want).abs() < 1e-6, "{frame} {hx} {hy} {d}");
            }
        }
    }

    #[test]
    fn an_anchor_lands_on_the_fine_pixel_its_descriptor_matches_best() {
        // Two-dimensional descriptors: cell (1, 1) and its right and lower neighbours
        // hold e1, every other cell e2, in both frames. Of cell (1, 1)'s fine pixels,
        // (3, 3) interpolates between e1 cells only, so it matches e1 best.
        let mut values = vec![0f32; 2 * 2 * 16];
        for frame in 0..2 {
            for cell in 0..16 {
                let e1 = matches!(cell, 5 | 6 | 9 | 10);
                let d = if e1 { 0 } else { 1 };
                values[(frame * 2 + d) * 16 + cell] = 1.0;
            }
        }
        let descriptors = Tensor::from_slice(&values).view([2, 2, 4, 4]);
        let cells = [Some(5), Some(5)];
        let all_valid = clip(2, &[]);
        let locator = UpsampledLocator::new(&descriptors, &all_valid).unwrap();
        let (pixels, points) = locator.locate(&cells, &all_valid);
        for frame in 0..2 {
            assert_eq!(pixels[frame], Some(Point2::new(3.0, 3.0)));
            assert_eq!(points[frame], Some([3.0, 3.0, 1.0]));
        }
        // Without depth at (3, 3) in frame 1, that frame takes the next best pixel,
        // (3, 2) or (2, 3) (equal scores: the first in scan order).
        let hole = clip(2, &[(1, 3, 3)]);
        let (pixels, _) = locator.locate(&cells, &hole);
        assert_eq!(pixels[0], Some(Point2::new(3.0, 3.0)));
        assert_eq!(pixels[1], Some(Point2::new(3.0, 2.0)));
        // The centre convention for comparison: the cell's centre on the fine grid.
        let (centres, _) = centre_locations(&cells, &all_valid);
        assert_eq!(centres[0], Some(Point2::new(2.5, 2.5)));
    }

    #[test]
    fn descriptors_of_another_grid_are_a_shape_error() {
        let clip = clip(2, &[]);
        let wrong = Tensor::zeros([2, 3, 5, 4], (Kind::Float, Device::Cpu));
        assert!(matches!(
            UpsampledLocator::new(&wrong, &clip),
            Err(RegisterError::Shape { .. })
        ));
    }
}
