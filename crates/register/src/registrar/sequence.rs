//! Registering a sequence frame by frame.
//!
//! [`register_frames`] and [`Registrar::register_sequence`] build one view graph: every
//! pair `(k, k + 1)` and `(k, k + 2)`, registered pairwise, then transformation
//! synchronization weighted by the pose confidences (consecutive edges at least `1e-3`,
//! so the chain stays connected). [`register_frames`] reads frames on demand (three at a
//! time, so a long sequence is never held in memory) and reports each pair to a callback,
//! for a progress bar.
//!
//! The result is camera-to-world `T_wc_k` with frame 0 at the identity;
//! [`crate::export::trajectory::rebase`] moves it to start at another pose (e.g. the
//! dataset's first ground-truth pose).

use std::collections::VecDeque;

use anchorreg_geometry::Se3;
use anchorreg_geometry::TumPose;
use anchorreg_geometry::sync::{PairwisePose, SyncOptions, synchronize};
use anchorreg_rgbd::RgbdFrame;
use serde::Serialize;

use super::{FrameFeatures, Registrar, RegistrationStatus};
use crate::RegisterError;

/// One registered pair of a sequence.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SequenceEdge {
    /// Source position in the frame list.
    pub i: usize,
    /// Target position in the frame list.
    pub j: usize,
    /// `T_ij`, mapping camera-`i` points into camera `j`.
    #[serde(skip)]
    pub t_ij: Se3,
    /// How the pair's pose was reached; a failed pair enters the synchronization with the
    /// identity at the smallest weight (consecutive pairs) or not at all.
    #[serde(flatten)]
    pub status: RegistrationStatus,
    /// Pose confidence of the pair.
    pub confidence: f64,
    /// Inlier fraction of the pair.
    pub inlier_fraction: f64,
    /// Correspondences of the pair.
    pub correspondences: usize,
    /// Seconds the registration took.
    pub seconds: f64,
}

/// A registered sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceResult {
    /// Camera-to-world `T_wc_k`, frame 0 at the identity.
    pub poses: Vec<Se3>,
    /// Timestamp of each frame (seconds, or the frame id where the dataset has no clock).
    pub timestamps: Vec<f64>,
    /// The pairwise registrations, in the order they ran.
    pub edges: Vec<SequenceEdge>,
}

impl SequenceResult {
    /// The trajectory as TUM poses.
    pub fn tum_poses(&self) -> Vec<TumPose> {
        self.timestamps
            .iter()
            .zip(&self.poses)
            .map(|(&timestamp, &pose)| TumPose { timestamp, pose })
            .collect()
    }
}

/// Number of pairs [`register_frames`] registers for `count` frames.
pub fn pair_count(count: usize) -> usize {
    (count.saturating_sub(1)) + count.saturating_sub(2)
}

/// Registers `count` frames, read by `load(k)` for `k = 0..count` in order (each once),
/// and synchronizes the poses; `on_pair` sees every pair when it is done. Needs at least
/// two frames.
pub fn register_frames(
    registrar: &Registrar,
    count: usize,
    mut load: impl FnMut(usize) -> Result<RgbdFrame, RegisterError>,
    mut on_pair: impl FnMut(&SequenceEdge),
) -> Result<SequenceResult, RegisterError> {
    if count < 2 {
        return Err(RegisterError::Data {
            reason: format!("a sequence needs at least two frames, got {count}"),
        });
    }
    // The frames `k - 2 ..= k` still needed as sources, with their features: each frame's
    // backbone and coarse descriptors are computed once for its (up to four) pairs.
    let mut window: VecDeque<(usize, FrameFeatures)> = VecDeque::with_capacity(3);
    let mut edges = Vec::with_capacity(pair_count(count));
    let mut timestamps = Vec::with_capacity(count);
    for j in 0..count {
        let frame = load(j)?;
        timestamps.push(frame.timestamp);
        let target = registrar.frame_features(frame)?;
        for (i, source) in &window {
            let clock = std::time::Instant::now();
            let r = registrar.register_features(source, &target)?;
            let edge = SequenceEdge {
                i: *i,
                j,
                t_ij: r.t_ij,
                status: r.status.clone(),
                confidence: r.confidence,
                inlier_fraction: r.inlier_fraction,
                correspondences: r.correspondences.len(),
                seconds: clock.elapsed().as_secs_f64(),
            };
            on_pair(&edge);
            edges.push(edge);
        }
        window.push_back((j, target));
        if window.len() > 2 {
            window.pop_front();
        }
    }
    let pairwise: Vec<PairwisePose> = edges
        .iter()
        .map(|e| PairwisePose {
            i: e.i,
            j: e.j,
            t_ij: e.t_ij,
            confidence: if e.j == e.i + 1 {
                e.confidence.max(1e-3)
            } else {
                e.confidence
            },
        })
        .collect();
    let poses = synchronize(count, &pairwise, &SyncOptions::default())
        .map_err(RegisterError::geometry("synchronization"))?
        .poses;
    Ok(SequenceResult {
        poses,
        timestamps,
        edges,
    })
}

impl Registrar {
    /// Registers a sequence: every pair `(k, k + 1)` (and `(k, k + 2)` where present)
    /// pairwise, then transformation synchronization weighted by the pose confidences.
    /// Returns camera-to-world poses with frame 0 at the identity; needs two frames or more.
    /// The same as [`register_frames`] over frames already in memory.
    pub fn register_sequence(&self, frames: &[RgbdFrame]) -> Result<Vec<Se3>, RegisterError> {
        register_frames(self, frames.len(), |k| Ok(frames[k].clone()), |_| {})
            .map(|result| result.poses)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_counts() {
        assert_eq!(pair_count(0), 0);
        assert_eq!(pair_count(1), 0);
        assert_eq!(pair_count(2), 1);
        assert_eq!(pair_count(5), 7);
    }
}
