//! Fine matching (paper, Test Time, steps 2-4): the fine features with the anchor distance
//! embedding, computed only at the pixels the windows read, and the soft-argmax of every
//! coarse match in its window.

use anchorreg_matching::refine::{RefineProblem, soft_argmax, window_correlations};
use anchorreg_network::{AnchorGeometry, FeatureNetwork};
use anchorreg_rgbd::RgbdFrame;
use anchorreg_rgbd::preprocess::center_square;
use tch::Tensor;

use super::{Correspondence, Registrar};
use crate::RegisterError;
use crate::pipeline::clip::{PointGrid, PreparedClip};

/// The refinement windows of one registration, chosen on the host before any fine feature
/// is computed.
pub(super) struct WindowSelection {
    /// Per refined match: centre pixel `(u, v)` and flat index on frame `i`'s 1/2 grid, and
    /// its coarse plan mass.
    kept: Vec<(usize, usize, usize, f64)>,
    /// Flat window pixels on frame `j`'s 1/2 grid, `w^2` per kept match (clamped to the map).
    window_index: Vec<i64>,
    /// `(u, v)` of every window pixel.
    coords: Vec<[f64; 2]>,
    /// Whether a window pixel lies inside the map and has depth.
    valid: Vec<bool>,
}

/// The fine descriptors a registration's windows read ([`Registrar::sparse_descriptors`]).
struct SparseDescriptors {
    /// `[M, D]` row-major: one per kept match, at its centre pixel in frame `i`.
    centres: Vec<f32>,
    /// `[U, D]` row-major: the distinct window pixels of frame `j`.
    targets: Vec<f32>,
    /// `D`.
    channels: usize,
    /// The row of `targets` of every window entry (`M * w^2`).
    window_rows: Vec<usize>,
}

/// Maps a pixel of the preprocessed `size x size` grid of side `grid` back to the
/// original image (centre crop, pixel centres at integers).
fn to_original(frame: &RgbdFrame, grid: usize, u: f64, v: f64) -> [f64; 2] {
    let (x0, y0, side) = center_square(frame.camera.width, frame.camera.height);
    let s = f64::from(side) / grid as f64;
    [
        (u + 0.5) * s - 0.5 + f64::from(x0),
        (v + 0.5) * s - 0.5 + f64::from(y0),
    ]
}

impl Registrar {
    /// The anchors of the distance embedding and of the inner iterations: the strongest
    /// `max_embedding_anchors` coarse matches.
    pub(super) fn anchor_matches<'m>(
        &self,
        matches: &'m [(usize, usize, f64)],
    ) -> &'m [(usize, usize, f64)] {
        &matches[..matches.len().min(self.config.max_embedding_anchors)]
    }

    /// The anchor points of the distance embedding, `[2, K, 3]`: the depth points of the
    /// strongest `max_embedding_anchors` matches in each frame.
    fn embedding_anchors(
        &self,
        prepared: &PreparedClip,
        matches: &[(usize, usize, f64)],
    ) -> Tensor {
        let (qi, qj) = (&prepared.quarter[0], &prepared.quarter[1]);
        let anchors = self.anchor_matches(matches);
        let k = anchors.len();
        let mut points = Vec::with_capacity(2 * k * 3);
        for frame in 0..2 {
            for &(r, s, _) in anchors {
                let p = if frame == 0 {
                    qi.points[r]
                } else {
                    qj.points[s]
                };
                points.extend(p.map(|c| c as f32));
            }
        }
        Tensor::from_slice(&points).view([2, k as i64, 3])
    }

    /// The geometry of the distance embedding on the 1/2-resolution grids, against
    /// `anchors` ([`Self::embedding_anchors`]); `None` where the network has no embedding.
    fn embedding_geometry<'a>(
        &self,
        net: &FeatureNetwork,
        prepared: &'a PreparedClip,
        anchors: &'a Tensor,
    ) -> Option<AnchorGeometry<'a>> {
        net.attention()
            .uses_distance_embedding()
            .then_some(AnchorGeometry {
                points: &prepared.half_points,
                point_valid: Some(&prepared.half_valid),
                anchors,
                anchor_valid: None,
            })
    }

    /// The fine descriptor maps `[2, D, S/2, S/2]`: `Z` over the full 1/2-resolution map
    /// (as in training), with the distance embedding measured against the anchor matches.
    pub(super) fn fine_descriptors(
        &self,
        net: &FeatureNetwork,
        prepared: &PreparedClip,
        features: &Tensor,
        matches: &[(usize, usize, f64)],
    ) -> Result<Tensor, RegisterError> {
        let anchors = self.embedding_anchors(prepared, matches);
        let geometry = self.embedding_geometry(net, prepared, &anchors);
        let fine = net.refine(features, geometry.as_ref())?;
        Ok(net.fine_descriptors(&fine)?)
    }

    /// Fine descriptors `[P, D]` at the centre pixels of frame `i` and `[U, D]` at the
    /// distinct window pixels of frame `j` only ([`FeatureNetwork::fine_descriptors_at`]:
    /// the same values as the rows of [`Self::fine_descriptors`]), both as host `f32` rows;
    /// `window_rows` maps every window entry to its row.
    fn sparse_descriptors(
        &self,
        net: &FeatureNetwork,
        prepared: &PreparedClip,
        features: &Tensor,
        matches: &[(usize, usize, f64)],
        windows: &WindowSelection,
    ) -> Result<SparseDescriptors, RegisterError> {
        let length = prepared.half[1].width * prepared.half[1].height;
        let mut row_of = vec![usize::MAX; length];
        let mut distinct = Vec::new();
        let window_rows: Vec<usize> = windows
            .window_index
            .iter()
            .map(|&p| {
                let slot = &mut row_of[p as usize];
                if *slot == usize::MAX {
                    *slot = distinct.len();
                    distinct.push(p);
                }
                *slot
            })
            .collect();
        let anchors = self.embedding_anchors(prepared, matches);
        let geometry = self.embedding_geometry(net, prepared, &anchors);
        let descriptors = net.fine_descriptors_at(
            features,
            geometry.as_ref(),
            &[windows.kept.iter().map(|k| k.2 as i64).collect(), distinct],
        )?;
        let channels = descriptors[0].size()[1];
        let rows = |t: &Tensor| {
            Vec::<f32>::try_from(t.to_device(tch::Device::Cpu).contiguous().view([-1]))
                .map_err(RegisterError::torch("fine descriptors to host"))
        };
        Ok(SparseDescriptors {
            centres: rows(&descriptors[0])?,
            targets: rows(&descriptors[1])?,
            channels: usize::try_from(channels).unwrap_or(0),
            window_rows,
        })
    }

    /// The windows of the matches whose centre has depth and whose window holds a pixel
    /// with depth (host side, before any feature is computed).
    pub(super) fn select_windows(
        &self,
        prepared: &PreparedClip,
        matches: &[(usize, usize, f64)],
    ) -> WindowSelection {
        let cfg = &self.config;
        let (qi, qj) = (&prepared.quarter[0], &prepared.quarter[1]);
        let (hi, hj) = (&prepared.half[0], &prepared.half[1]);
        let fine_pixel =
            |grid: &PointGrid, cell: usize| (2 * (cell % grid.width), 2 * (cell / grid.width));
        let half = (cfg.window / 2) as i64;
        let w2 = cfg.window * cfg.window;
        let mut selection = WindowSelection {
            kept: Vec::with_capacity(matches.len()),
            window_index: Vec::with_capacity(matches.len() * w2),
            coords: Vec::with_capacity(matches.len() * w2),
            valid: Vec::with_capacity(matches.len() * w2),
        };
        for &(r, s, mass) in matches {
            let (ur, vr) = fine_pixel(qi, r);
            let (us, vs) = fine_pixel(qj, s);
            let centre = vr * hi.width + ur;
            if !hi.valid[centre] {
                continue;
            }
            let start = selection.valid.len();
            for dv in -half..=half {
                for du in -half..=half {
                    let (u, v) = (us as i64 + du, vs as i64 + dv);
                    let inside =
                        u >= 0 && v >= 0 && (u as usize) < hj.width && (v as usize) < hj.height;
                    let (cu, cv) = (
                        u.clamp(0, hj.width as i64 - 1) as usize,
                        v.clamp(0, hj.height as i64 - 1) as usize,
                    );
                    let index = cv * hj.width + cu;
                    selection.window_index.push(index as i64);
                    selection.coords.push([cu as f64, cv as f64]);
                    selection.valid.push(inside && hj.valid[index]);
                }
            }
            if !selection.valid[start..].iter().any(|v| *v) {
                selection.window_index.truncate(start);
                selection.coords.truncate(start);
                selection.valid.truncate(start);
                continue;
            }
            selection.kept.push((ur, vr, centre, mass));
        }
        selection
    }

    /// Soft-argmax refinement of every match in one batch: the centre features of frame
    /// `i` and the `w x w` window features of frame `j`, computed at those pixels only, are
    /// correlated by one batched matrix product, so only the `M x w^2` correlations are
    /// copied to the host, where the soft-argmax of each window runs.
    pub(super) fn refine_matches(
        &self,
        net: &FeatureNetwork,
        prepared: &PreparedClip,
        features: &Tensor,
        matches: &[(usize, usize, f64)],
        selection: &WindowSelection,
        temperature: f64,
        source: &RgbdFrame,
        target: &RgbdFrame,
    ) -> Result<Vec<Correspondence>, RegisterError> {
        let (hi, hj) = (&prepared.half[0], &prepared.half[1]);
        let w2 = self.config.window * self.config.window;
        let kept = &selection.kept;
        if kept.is_empty() {
            return Ok(Vec::new());
        }
        let (coords, valid) = (&selection.coords, &selection.valid);
        // [M, D] centres and [U, D] distinct window pixels; the M x w^2 correlations are
        // one dot product each, without gathering the M x w^2 x D windows.
        let descriptors = self.sparse_descriptors(net, prepared, features, matches, selection)?;
        let correlation = window_correlations(
            &descriptors.centres,
            &descriptors.targets,
            &descriptors.window_rows,
            descriptors.channels,
            w2,
        )
        .map_err(RegisterError::matching("window correlations"))?;
        let mut out = Vec::with_capacity(kept.len());
        for (k, &(ur, vr, centre, mass)) in kept.iter().enumerate() {
            let window = k * w2..(k + 1) * w2;
            // The correlations enter as one-channel window features against a unit centre,
            // so the soft-argmax's score is `<Z_i(r^), Z_j(p)> / tau` as before batching.
            let problem = RefineProblem {
                centre: &[1.0],
                window: &correlation[window.clone()],
                coords: &coords[window.clone()],
                valid: Some(&valid[window]),
            };
            let Ok(refined) = soft_argmax(&problem, temperature) else {
                continue;
            };
            let [u, v] = refined.position;
            let nearest = (v.round() as usize).min(hj.height - 1) * hj.width
                + (u.round() as usize).min(hj.width - 1);
            if !hj.valid[nearest] {
                continue;
            }
            let z = hj.points[nearest][2];
            let y = hj.camera.backproject(u, v, z);
            out.push(Correspondence {
                source_pixel: to_original(source, hi.width, ur as f64, vr as f64),
                target_pixel: to_original(target, hj.width, u, v),
                source_point: hi.points[centre],
                target_point: [y.x, y.y, y.z],
                confidence: (mass * refined.sharpness).clamp(0.0, 1.0),
            });
        }
        out.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
        Ok(out)
    }
}
