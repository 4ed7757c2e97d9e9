//! Registering a sequence frame by frame, and writing the trajectory as a TUM file.
//!
//! [`register_frames`] builds the same view graph as
//! [`Registrar::register_sequence`](crate::register::Registrar::register_sequence): every
//! pair `(k, k + 1)` and `(k, k + 2)`, registered pairwise, then transformation
//! synchronization weighted by the pose confidences (consecutive edges at least `1e-3`,
//! so the chain stays connected). It differs in reading frames on demand (three at a
//! time, so a long sequence is never held in memory) and in reporting each pair to a
//! callback, for a progress bar.
//!
//! The result is camera-to-world `T_wc_k` with frame 0 at the identity; [`rebase`] moves
//! it to start at another pose (e.g. the dataset's first ground-truth pose).
//!
//! A TUM trajectory file has one line `timestamp tx ty tz qx qy qz qw` per frame (scalar
//! last), camera-to-world, with `#` comment lines on top.

use std::collections::VecDeque;
use std::path::Path;

use anchorreg_geometry::Se3;
use anchorreg_geometry::TumPose;
use anchorreg_geometry::quaternion::format_tum_trajectory;
use anchorreg_geometry::sync::{PairwisePose, SyncOptions, synchronize};
use anchorreg_rgbd::RgbdFrame;
use serde::Serialize;

use super::write_atomic;
use crate::TrainerError;
use crate::register::Registrar;

/// One registered pair of a sequence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SequenceEdge {
    /// Source position in the frame list.
    pub i: usize,
    /// Target position in the frame list.
    pub j: usize,
    /// `T_ij`, mapping camera-`i` points into camera `j`.
    #[serde(skip)]
    pub t_ij: Se3,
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
    mut load: impl FnMut(usize) -> Result<RgbdFrame, TrainerError>,
    mut on_pair: impl FnMut(&SequenceEdge),
) -> Result<SequenceResult, TrainerError> {
    if count < 2 {
        return Err(TrainerError::Data {
            reason: format!("a sequence needs at least two frames, got {count}"),
        });
    }
    // The frames `k - 2 ..= k` still needed as sources.
    let mut window: VecDeque<(usize, RgbdFrame)> = VecDeque::with_capacity(3);
    let mut edges = Vec::with_capacity(pair_count(count));
    let mut timestamps = Vec::with_capacity(count);
    for j in 0..count {
        let target = load(j)?;
        timestamps.push(target.timestamp);
        for (i, source) in &window {
            let clock = std::time::Instant::now();
            let r = registrar.register(source, &target)?;
            let edge = SequenceEdge {
                i: *i,
                j,
                t_ij: r.t_ij.to_se3()?,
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
        .map_err(|e| TrainerError::Kernel {
            op: "synchronization".into(),
            reason: e.to_string(),
        })?
        .poses;
    Ok(SequenceResult {
        poses,
        timestamps,
        edges,
    })
}

/// The poses moved so that the first one becomes `first`: `T_wc_k -> first *
/// inv(T_wc_0) * T_wc_k` (relative poses are unchanged).
pub fn rebase(poses: &[Se3], first: &Se3) -> Vec<Se3> {
    let Some(p0) = poses.first() else {
        return Vec::new();
    };
    let shift = *first * p0.inverse();
    poses.iter().map(|p| shift * *p).collect()
}

/// The text of a TUM trajectory file: `#` lines for `comments`, the column names, then one
/// line per pose.
pub fn tum_text(poses: &[TumPose], comments: &[&str]) -> String {
    let mut out = String::new();
    for c in comments {
        for line in c.lines() {
            out.push_str("# ");
            out.push_str(line);
            out.push('\n');
        }
    }
    out.push_str("# timestamp tx ty tz qx qy qz qw (camera-to-world)\n");
    out.push_str(&format_tum_trajectory(poses));
    out
}

/// Writes a TUM trajectory file atomically.
pub fn write_tum_trajectory(
    path: &Path,
    poses: &[TumPose],
    comments: &[&str],
) -> Result<(), TrainerError> {
    if let Some(bad) = poses
        .iter()
        .find(|p| !p.timestamp.is_finite() || !p.pose.to_matrix4().iter().all(|v| v.is_finite()))
    {
        return Err(TrainerError::NonFinite {
            what: format!("trajectory pose at timestamp {}", bad.timestamp),
        });
    }
    write_atomic(path, tum_text(poses, comments).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use anchorreg_geometry::{So3, Twist};
    use approx::assert_relative_eq;
    use nalgebra::Vector3;

    #[test]
    fn the_file_parses_back_with_the_geometry_reader() {
        let poses: Vec<TumPose> = (0..4)
            .map(|k| TumPose {
                timestamp: 0.5 * k as f64,
                pose: Se3::exp(&Twist::new(
                    0.1 * k as f64,
                    0.0,
                    -0.2,
                    0.0,
                    0.3,
                    0.1 * k as f64,
                )),
            })
            .collect();
        let text = tum_text(&poses, &["written by a test", "two\nlines"]);
        assert_eq!(text.lines().filter(|l| l.starts_with('#')).count(), 4);
        let back = anchorreg_geometry::quaternion::parse_tum_trajectory(&text).unwrap();
        assert_eq!(back.len(), 4);
        for (a, b) in back.iter().zip(&poses) {
            assert_relative_eq!(a.timestamp, b.timestamp, epsilon = 1e-6);
            assert_relative_eq!(a.pose.to_matrix4(), b.pose.to_matrix4(), epsilon = 1e-8);
        }
    }

    #[test]
    fn rebasing_keeps_relative_poses() {
        let poses = [
            Se3::identity(),
            Se3::new(
                So3::exp(&Vector3::new(0.0, 0.2, 0.0)),
                Vector3::new(0.3, 0.0, 0.1),
            ),
        ];
        let first = Se3::new(
            So3::exp(&Vector3::new(0.4, 0.0, 0.1)),
            Vector3::new(1.0, 2.0, 3.0),
        );
        let moved = rebase(&poses, &first);
        assert_relative_eq!(moved[0].to_matrix4(), first.to_matrix4(), epsilon = 1e-12);
        assert_relative_eq!(
            Se3::relative(&moved[0], &moved[1]).to_matrix4(),
            Se3::relative(&poses[0], &poses[1]).to_matrix4(),
            epsilon = 1e-12
        );
        assert!(rebase(&[], &first).is_empty());
    }

    #[test]
    fn non_finite_poses_are_not_written() {
        let mut pose = Se3::identity();
        pose.translation.x = f64::NAN;
        let poses = [TumPose {
            timestamp: 1.0,
            pose,
        }];
        let path = std::env::temp_dir().join(format!("anchorreg-traj-{}.txt", std::process::id()));
        assert!(matches!(
            write_tum_trajectory(&path, &poses, &[]),
            Err(TrainerError::NonFinite { .. })
        ));
        assert!(!path.exists());
    }

    #[test]
    fn pair_counts() {
        assert_eq!(pair_count(0), 0);
        assert_eq!(pair_count(1), 0);
        assert_eq!(pair_count(2), 1);
        assert_eq!(pair_count(5), 7);
    }
}
