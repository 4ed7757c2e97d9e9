//! Coarse matching (paper, Test Time, step 1): scores of the 1/4-resolution descriptors,
//! Sinkhorn with slack, and the mutual best matches of the plan, which play the role of
//! the anchors at test time.

use anchorreg_matching::candidates::{BlockCandidates, DescriptorGrid, candidate_scores};
use anchorreg_matching::similarity::similarity_scores;
use anchorreg_matching::sinkhorn::sparse::{sparse_mutual_best, sparse_sinkhorn};
use anchorreg_matching::sinkhorn::{
    SinkhornOptions, SinkhornProblem, sinkhorn_into_with_mutual_best,
};
use tch::{Kind, Tensor};

use super::RegistrarConfig;
use crate::RegisterError;
use crate::pipeline::clip::PointGrid;

/// Stopping tolerance of the coarse Sinkhorn (relative row-marginal violation); the plan
/// is computed in `f32`, whose rounding allows no tighter test.
pub const COARSE_TOLERANCE: f64 = 1e-5;

/// The coarse matching's `m x n` buffers (67 MB each at 256 x 256 input), kept between
/// registrations so that their pages are not faulted in again for every pair.
#[derive(Debug, Default)]
pub(super) struct CoarseScratch {
    scores: Vec<f32>,
    plan: Vec<f32>,
}

/// Coarse matching of the two frames: scores `<f_i, f_j> / tau` of the unit descriptors,
/// Sinkhorn with slack (fast path, `f32`; over candidate pairs only with
/// `coarse_candidate_blocks`), mutual best matches of the inner block with
/// plan mass at least `match_threshold` and depth in both cells, strongest first, at most
/// `max_matches`. Returns `(cell in i, cell in j, plan mass)`.
pub(super) fn coarse_matches(
    scratch: &mut CoarseScratch,
    descriptors: &Tensor,
    temperature: f64,
    dustbin: f64,
    qi: &PointGrid,
    qj: &PointGrid,
    cfg: &RegistrarConfig,
) -> Result<Vec<(usize, usize, f64)>, RegisterError> {
    let size = descriptors.size();
    let (d, cells) = (size[1], size[2] * size[3]);
    let cells = usize::try_from(cells).unwrap_or(0);
    let d = usize::try_from(d).unwrap_or(0);
    let (m, n) = (qi.points.len(), qj.points.len());
    if (m, n) != (cells, cells) {
        return Err(RegisterError::Data {
            reason: format!("coarse grids of {m} and {n} cells for descriptor maps of {cells}"),
        });
    }
    let options = SinkhornOptions::to_tolerance(COARSE_TOLERANCE, cfg.coarse_iterations.max(1));
    let matches = match cfg.coarse_candidate_blocks {
        Some(per_block) => {
            let (h, w) = (
                usize::try_from(size[2]).unwrap_or(0),
                usize::try_from(size[3]).unwrap_or(0),
            );
            // The candidates read each cell's descriptor as a row: [2, h, w, D].
            let rows = to_host(&descriptors.permute([0, 2, 3, 1]))?;
            let (frame_i, frame_j) = rows.split_at(d * cells);
            let grid = |values| DescriptorGrid {
                values,
                height: h,
                width: w,
            };
            let sparse = candidate_scores(
                grid(frame_i),
                grid(frame_j),
                d,
                (1.0 / temperature) as f32,
                BlockCandidates {
                    block: 2,
                    per_block,
                },
            )
            .map_err(RegisterError::matching("coarse candidates"))?;
            let plan = sparse_sinkhorn(&sparse, dustbin as f32, &options)
                .map_err(RegisterError::matching("coarse sparse sinkhorn"))?;
            sparse_mutual_best(&sparse, &plan, cfg.match_threshold)
                .map_err(RegisterError::matching("coarse sparse mutual best"))?
        }
        None => {
            // Only the descriptors (2 x D x cells) cross to the host; the m x n scores
            // are written straight into the buffer the Sinkhorn reads.
            let host = to_host(descriptors)?;
            let (frame_i, frame_j) = host.split_at(d * cells);
            dense_mutual_best(
                scratch,
                frame_i,
                frame_j,
                d,
                cells,
                temperature,
                dustbin,
                &options,
                cfg.match_threshold,
            )?
        }
    };
    let mut matches: Vec<(usize, usize, f64)> = matches
        .into_iter()
        .filter(|&(r, s, _)| qi.valid[r] && qj.valid[s])
        .collect();
    matches.sort_by(|a, b| b.2.total_cmp(&a.2));
    matches.truncate(cfg.max_matches);
    Ok(matches)
}

/// The values of `tensor` on the host, in its logical order, as `f32`.
fn to_host(tensor: &Tensor) -> Result<Vec<f32>, RegisterError> {
    Vec::<f32>::try_from(
        tensor
            .to_device(tch::Device::Cpu)
            .to_kind(Kind::Float)
            .contiguous()
            .view([-1]),
    )
    .map_err(RegisterError::torch("coarse descriptors to host"))
}

/// The all-pairs plan's mutual best matches (the paper's coarse matching), the scores
/// and the plan in the scratch buffers.
#[allow(clippy::too_many_arguments)]
fn dense_mutual_best(
    scratch: &mut CoarseScratch,
    frame_i: &[f32],
    frame_j: &[f32],
    d: usize,
    cells: usize,
    temperature: f64,
    dustbin: f64,
    options: &SinkhornOptions,
    threshold: f64,
) -> Result<Vec<(usize, usize, f64)>, RegisterError> {
    let scores = &mut scratch.scores;
    similarity_scores(
        frame_i,
        frame_j,
        d,
        cells,
        cells,
        (1.0 / temperature) as f32,
        scores,
    )
    .map_err(RegisterError::matching("coarse scores"))?;
    let problem = SinkhornProblem::new(scores, cells, cells, dustbin as f32);
    // The mutual best matches come out of the pass that writes the plan.
    let (plan, matches) = sinkhorn_into_with_mutual_best(
        &problem,
        options,
        std::mem::take(&mut scratch.plan),
        threshold,
    )
    .map_err(RegisterError::matching("coarse sinkhorn"))?;
    scratch.plan = plan.plan;
    Ok(matches)
}
