//! Writing a registered sequence's trajectory as a TUM file.
//!
//! [`rebase`] moves a registered trajectory
//! ([`crate::registrar::register_frames`]) to start at another pose (e.g. the dataset's
//! first ground-truth pose).
//!
//! A TUM trajectory file has one line `timestamp tx ty tz qx qy qz qw` per frame (scalar
//! last), camera-to-world, with `#` comment lines on top.

use std::path::Path;

use anchorreg_geometry::Se3;
use anchorreg_geometry::TumPose;
use anchorreg_geometry::quaternion::format_tum_trajectory;

use crate::RegisterError;
use anchorreg_rgbd::writer::write_atomic;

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
) -> Result<(), RegisterError> {
    if let Some(bad) = poses
        .iter()
        .find(|p| !p.timestamp.is_finite() || !p.pose.to_matrix4().iter().all(|v| v.is_finite()))
    {
        return Err(RegisterError::NonFinite {
            what: format!("trajectory pose at timestamp {}", bad.timestamp),
        });
    }
    Ok(write_atomic(path, tum_text(poses, comments).as_bytes())?)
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
            Err(RegisterError::NonFinite { .. })
        ));
        assert!(!path.exists());
    }
}
