//! The `.log` trajectory format of the Redwood data, Open3D and the 3DMatch benchmark:
//! reading, writing, and the conversion of its two meanings into the workspace's
//! conventions. This module owns the format; the loaders of image sequences do not read
//! it.
//!
//! A file is a list of blocks of five lines: a metadata line of three integers, then a
//! 4x4 matrix written row by row, numbers separated by whitespace (tabs and trailing
//! whitespace, as the 3DMatch toolbox writes them, included):
//!
//! ```text
//! 0   1   57
//!  9.99900000e-01 -1.41000000e-02  1.96000000e-03  4.21000000e-02
//!  1.40900000e-02  9.99890000e-01  4.80000000e-03 -1.06300000e-01
//! -2.03000000e-03 -4.77000000e-03  9.99990000e-01  3.11000000e-02
//!  0.00000000e+00  0.00000000e+00  0.00000000e+00  1.00000000e+00
//! ```
//!
//! Blank lines and lines starting with `#` are skipped, and `\r\n` line ends are read.
//! The matrix must be a rigid motion: finite, last row `0 0 0 1` to within
//! [`LAST_ROW_TOLERANCE`], and a rotation block with `|R^T R - I|_F` and `|det R - 1|`
//! within [`ROTATION_TOLERANCE`] (files print about eight digits; the Redwood page's own
//! example prints six, which [`Se3::from_matrix4`]'s `1e-6` check would reject). The
//! block is projected onto the nearest rotation when a pose is made of it
//! ([`LogEntry::pose`]); [`LogEntry::matrix`] keeps the numbers as read.
//!
//! The file format does not say what its matrices mean; the two uses read here are:
//!
//! - **A camera trajectory** (Redwood, Open3D's `read_pinhole_camera_trajectory` of a
//!   `.log`): block `k` holds the *camera-to-world* pose `T_wc` of frame `k`, mapping a
//!   point from camera coordinates to world coordinates, `p_world = T p_camera`. Open3D's
//!   reader ignores the three integers and keeps the blocks in file order; Open3D's
//!   writer, and the Redwood example, write `k k k+1` (the third number is the frame
//!   number of the depth image, counted from 1). See [`trajectory_from_log`] and
//!   [`log_from_trajectory`].
//! - **Pairwise ground truth** (3DMatch `gt.log`, and the result `.log` files its
//!   evaluation reads): metadata `i j n` names fragment `i`, fragment `j` (`i < j`) and
//!   the number `n` of fragments of the scene; the matrix `M` maps points of fragment `j`
//!   into the coordinates of fragment `i`, `x_i = M x_j` (it aligns the source `j` onto
//!   the target `i`). In the workspace's convention (`T_ij` maps camera-`i` points into
//!   camera `j`, `x_j = T_ij x_i`) that is `T_ji = M`, so `T_ij = M^-1`;
//!   [`pairs_from_gt_log`] and [`gt_log_from_pairs`] convert, and [`PairwiseLogPose`]
//!   holds `T_ij`.
//!
//! Sources: the Redwood format page (<http://redwood-data.org/indoor/fileformat.html>:
//! "the transformation matrix maps a point from its local coordinates ... to the world
//! coordinates"); Open3D's `cpp/open3d/io/file_format/FileLOG.cpp`
//! (`ReadPinholeCameraTrajectoryFromLOG` sets `extrinsic_ = trans.inverse()`, the
//! extrinsic being world-to-camera; `WritePinholeCameraTrajectoryToLOG` writes
//! `"%d %d %d"` with `i, i, i + 1` and the matrix with `%.8f`); the 3DMatch toolbox's
//! `evaluation/geometric-registration/getGtInfoLog.m`, which writes
//! `fragment1Idx fragment2Idx numFragments` and then
//! `relExt = inv(fragment1ExtCam2World) * fragment2ExtCam2World`, the "relative rigid
//! transformation from fragment 2 to fragment 1", which it applies to fragment 2's
//! points to overlay them on fragment 1.
//!
//! Reading a 3DMatch `gt.log` into the workspace's relative poses:
//!
//! ```
//! use std::path::Path;
//! use anchorreg_rgbd::loaders::logfile::{pairs_from_gt_log, parse_log};
//!
//! let text = "0 1 3\n1 0 0 0.5\n0 1 0 0\n0 0 1 0\n0 0 0 1\n";
//! let pairs = pairs_from_gt_log(&parse_log(text, Path::new("gt.log"))?)?;
//! // The file moves fragment 1's points by +0.5 m along x into fragment 0: T_01 is the
//! // inverse, mapping fragment 0's points into fragment 1.
//! assert_eq!((pairs[0].i, pairs[0].j, pairs[0].count), (0, 1, 3));
//! assert!((pairs[0].t_ij.translation.x + 0.5).abs() < 1e-12);
//! # Ok::<(), anchorreg_rgbd::RgbdError>(())
//! ```

use std::fmt::Write as _;
use std::path::Path;

use anchorreg_geometry::{Se3, So3};
use nalgebra::{Matrix3, Matrix4, Vector3};

use super::read_text;
use crate::RgbdError;
use crate::writer::write_atomic;

/// Largest distance of a matrix's last row from `0 0 0 1` (per entry) that still reads
/// as a rigid motion.
pub const LAST_ROW_TOLERANCE: f64 = 1e-6;

/// Largest `|R^T R - I|_F`, and largest `|det R - 1|`, of a rotation block that still
/// reads as a rotation.
pub const ROTATION_TOLERANCE: f64 = 1e-4;

/// One five-line block of a `.log` file: the three metadata integers and the matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct LogEntry {
    /// The metadata line: `k k k+1` (or anything; ignored) for a trajectory, `i j n` for
    /// 3DMatch pairwise poses.
    pub ids: [i64; 3],
    /// The 4x4 matrix, row-major as written; its meaning is the file's (see the module
    /// docs).
    pub matrix: Matrix4<f64>,
}

impl LogEntry {
    /// A block holding `pose`'s homogeneous matrix.
    pub fn from_pose(ids: [i64; 3], pose: &Se3) -> Self {
        Self {
            ids,
            matrix: pose.to_matrix4(),
        }
    }

    /// The matrix as a rigid motion, its rotation block projected onto the nearest
    /// rotation. Fails with [`RgbdError::InvalidArgument`] naming the ids when the matrix
    /// is not rigid within the module's tolerances (entries read by [`parse_log`] always
    /// are).
    pub fn pose(&self) -> Result<Se3, RgbdError> {
        rigid_motion(&self.matrix).map_err(|(_, reason)| RgbdError::InvalidArgument {
            reason: format!(
                "log block `{} {} {}`: {reason}",
                self.ids[0], self.ids[1], self.ids[2]
            ),
        })
    }
}

/// A pose of a 3DMatch `gt.log` block in the workspace's convention.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairwiseLogPose {
    /// Fragment `i`, the first metadata number (the target the file aligns onto).
    pub i: usize,
    /// Fragment `j`, the second metadata number (the source).
    pub j: usize,
    /// The third metadata number: how many fragments the scene has.
    pub count: usize,
    /// `T_ij`, mapping points of fragment `i` into fragment `j` (`x_j = T_ij x_i`): the
    /// inverse of the file's matrix.
    pub t_ij: Se3,
}

impl PairwiseLogPose {
    /// `T_ji = T_ij^-1`, mapping points of fragment `j` into fragment `i`: the motion the
    /// file's matrix holds.
    pub fn t_ji(&self) -> Se3 {
        self.t_ij.inverse()
    }
}

fn parse_error(path: &Path, line: usize, reason: impl Into<String>) -> RgbdError {
    RgbdError::Parse {
        path: path.to_path_buf(),
        line,
        reason: reason.into(),
    }
}

/// Checks a matrix is a rigid motion and makes the pose. On failure returns the row
/// (0..4) at fault and the reason.
fn rigid_motion(m: &Matrix4<f64>) -> Result<Se3, (usize, String)> {
    if let Some(k) = m.iter().position(|v| !v.is_finite()) {
        // nalgebra iterates column-major.
        let (row, col) = (k % 4, k / 4);
        return Err((
            row,
            format!("entry ({row}, {col}) = {} is not finite", m[(row, col)]),
        ));
    }
    let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if last
        .iter()
        .zip([0.0, 0.0, 0.0, 1.0])
        .any(|(a, b)| (a - b).abs() > LAST_ROW_TOLERANCE)
    {
        return Err((
            3,
            format!(
                "last row must be 0 0 0 1 (to {LAST_ROW_TOLERANCE:e}), found {} {} {} {}",
                last[0], last[1], last[2], last[3]
            ),
        ));
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let orthogonality = (r.transpose() * r - Matrix3::identity()).norm();
    let det = r.determinant();
    if orthogonality > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
        return Err((
            0,
            format!(
                "rotation block is not a rotation to {ROTATION_TOLERANCE:e} \
                 (|R^T R - I| = {orthogonality:.3e}, det R = {det:.6})"
            ),
        ));
    }
    let rotation = So3::from_matrix_nearest(&r).map_err(|e| (0, e.to_string()))?;
    let translation = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Ok(Se3::new(rotation, translation))
}

/// Reads the blocks of a `.log` file's text; `path` is for messages only. Every error is
/// [`RgbdError::Parse`] naming the file and the 1-based line: a metadata line without
/// exactly three integers, a matrix row without exactly four numbers, a value that is not
/// a number or not finite, a last row that is not `0 0 0 1`, a rotation block that is not
/// a rotation (see the module docs for the tolerances), a last block cut short. A text
/// without blocks reads as an empty list.
pub fn parse_log(text: &str, path: &Path) -> Result<Vec<LogEntry>, RgbdError> {
    let mut lines = text.lines().enumerate().filter_map(|(index, line)| {
        let trimmed = line.trim();
        (!trimmed.is_empty() && !trimmed.starts_with('#')).then_some((index + 1, trimmed))
    });
    let mut entries = Vec::new();
    while let Some((meta_line, meta)) = lines.next() {
        let tokens: Vec<&str> = meta.split_whitespace().collect();
        if tokens.len() != 3 {
            return Err(parse_error(
                path,
                meta_line,
                format!(
                    "expected a metadata line of 3 integers, found {} values `{meta}`",
                    tokens.len()
                ),
            ));
        }
        let mut ids = [0i64; 3];
        for (id, token) in ids.iter_mut().zip(&tokens) {
            *id = token.parse().map_err(|_| {
                parse_error(
                    path,
                    meta_line,
                    format!("metadata value `{token}` is not an integer"),
                )
            })?;
        }
        let mut matrix = Matrix4::zeros();
        let mut row_lines = [0usize; 4];
        for row in 0..4 {
            let Some((line_no, line)) = lines.next() else {
                return Err(parse_error(
                    path,
                    meta_line,
                    format!(
                        "the block `{meta}` starting here is cut short: the file ends after \
                         {row} of its 4 matrix rows"
                    ),
                ));
            };
            row_lines[row] = line_no;
            let tokens: Vec<&str> = line.split_whitespace().collect();
            if tokens.len() != 4 {
                return Err(parse_error(
                    path,
                    line_no,
                    format!(
                        "expected matrix row {} of the block `{meta}` (line {meta_line}) to \
                         have 4 numbers, found {}",
                        row + 1,
                        tokens.len()
                    ),
                ));
            }
            for (col, token) in tokens.iter().enumerate() {
                let value: f64 = token.parse().map_err(|_| {
                    parse_error(path, line_no, format!("`{token}` is not a number"))
                })?;
                if !value.is_finite() {
                    return Err(parse_error(
                        path,
                        line_no,
                        format!("value `{token}` (column {}) is not finite", col + 1),
                    ));
                }
                matrix[(row, col)] = value;
            }
        }
        if let Err((row, reason)) = rigid_motion(&matrix) {
            let reason = if row == 0 {
                format!(
                    "{reason} in the block `{meta}` (rows on lines {}-{})",
                    row_lines[0], row_lines[2]
                )
            } else {
                format!("{reason} in the block `{meta}`")
            };
            return Err(parse_error(path, row_lines[row], reason));
        }
        entries.push(LogEntry { ids, matrix });
    }
    Ok(entries)
}

/// Reads a `.log` file (see [`parse_log`]); a file that cannot be read is
/// [`RgbdError::Io`] naming it.
pub fn read_log(path: &Path) -> Result<Vec<LogEntry>, RgbdError> {
    parse_log(&read_text(path)?, path)
}

/// The text of a `.log` file as Open3D writes one: `i j k` on one line, then the four
/// matrix rows with eight decimals, values separated by single spaces, `\n` line ends.
pub fn format_log(entries: &[LogEntry]) -> String {
    let mut out = String::with_capacity(entries.len() * 200);
    for entry in entries {
        let [a, b, c] = entry.ids;
        let _ = writeln!(out, "{a} {b} {c}");
        for row in 0..4 {
            let m = &entry.matrix;
            let _ = writeln!(
                out,
                "{:.8} {:.8} {:.8} {:.8}",
                m[(row, 0)],
                m[(row, 1)],
                m[(row, 2)],
                m[(row, 3)]
            );
        }
    }
    out
}

/// Writes a `.log` file ([`format_log`]) atomically through
/// [`crate::writer::write_atomic`].
pub fn write_log(path: &Path, entries: &[LogEntry]) -> Result<(), RgbdError> {
    write_atomic(path, format_log(entries).as_bytes())
}

/// The camera-to-world poses `T_wc` of a trajectory log, one per block in file order (the
/// metadata is ignored, as Open3D ignores it). Fails like [`LogEntry::pose`].
pub fn trajectory_from_log(entries: &[LogEntry]) -> Result<Vec<Se3>, RgbdError> {
    entries.iter().map(LogEntry::pose).collect()
}

/// A trajectory log of camera-to-world poses `T_wc`, frame `k` with the metadata
/// `k k k+1` that Open3D's writer (and the Redwood example) uses.
pub fn log_from_trajectory(poses: &[Se3]) -> Vec<LogEntry> {
    poses
        .iter()
        .enumerate()
        .map(|(k, pose)| {
            let k = k as i64;
            LogEntry::from_pose([k, k, k + 1], pose)
        })
        .collect()
}

/// Reads a trajectory log file into camera-to-world poses (see [`trajectory_from_log`]).
pub fn read_trajectory_log(path: &Path) -> Result<Vec<Se3>, RgbdError> {
    trajectory_from_log(&read_log(path)?)
}

/// The relative poses of a 3DMatch `gt.log` (or of a result log in its convention), in
/// the workspace's direction: block `i j n` with matrix `M` (`x_i = M x_j`) becomes
/// `T_ij = M^-1`. A negative metadata number is [`RgbdError::InvalidArgument`] naming the
/// block; a matrix that is not rigid fails like [`LogEntry::pose`].
pub fn pairs_from_gt_log(entries: &[LogEntry]) -> Result<Vec<PairwiseLogPose>, RgbdError> {
    entries
        .iter()
        .enumerate()
        .map(|(k, entry)| {
            let [i, j, count] = entry.ids.map(usize::try_from);
            let (Ok(i), Ok(j), Ok(count)) = (i, j, count) else {
                let [a, b, c] = entry.ids;
                return Err(RgbdError::InvalidArgument {
                    reason: format!(
                        "gt.log block {k} `{a} {b} {c}`: fragment numbers and the fragment \
                         count must not be negative"
                    ),
                });
            };
            let t_ji = entry.pose()?;
            Ok(PairwiseLogPose {
                i,
                j,
                count,
                t_ij: t_ji.inverse(),
            })
        })
        .collect()
}

/// Blocks of a `gt.log`-convention file from relative poses: `i j count`, then the
/// matrix `T_ji = T_ij^-1` (mapping fragment `j`'s points into fragment `i`). The inverse
/// of [`pairs_from_gt_log`]; write the result with [`write_log`].
pub fn gt_log_from_pairs(pairs: &[PairwiseLogPose]) -> Vec<LogEntry> {
    pairs
        .iter()
        .map(|p| LogEntry::from_pose([p.i as i64, p.j as i64, p.count as i64], &p.t_ji()))
        .collect()
}

/// Reads a 3DMatch `gt.log` file into relative poses `T_ij` (see [`pairs_from_gt_log`]).
pub fn read_gt_log(path: &Path) -> Result<Vec<PairwiseLogPose>, RgbdError> {
    pairs_from_gt_log(&read_log(path)?)
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use approx::assert_relative_eq;
    use nalgebra::Point3;

    use super::*;

    /// A Redwood / Open3D trajectory: the example of the Redwood format page (six
    /// significant digits, as published), space separated.
    const REDWOOD: &str = "\
0 0 1
1.0000000000 0.0000000000 0.0000000000 2.0000000000
0.0000000000 1.0000000000 0.0000000000 2.0000000000
0.0000000000 0.0000000000 1.0000000000 -0.3000000000
0.0000000000 0.0000000000 0.0000000000 1.0000000000
1 1 2
0.9999880000 0.0000308668 0.0049181000 1.9996200000
-0.0000884184 0.9999320000 0.0117022000 1.9770400000
-0.0049174000 -0.0117024000 0.9999190000 -0.3004860000
0.0000000000 0.0000000000 0.0000000000 1.0000000000
2 2 3
0.9999540000 -0.0000789780 0.0096394000 1.9993500000
-0.0001493510 0.9997200000 0.0236841000 1.9535300000
-0.0096385700 -0.0236844000 0.9996730000 -0.3015860000
0.0000000000 0.0000000000 0.0000000000 1.0000000000
";

    /// A 3DMatch `gt.log` excerpt in the toolbox's layout (`%d\t %d\t %d\t` and
    /// `%15.8e\t` with trailing tabs), `\r\n` line ends and a blank line between blocks.
    /// The first matrix is a rotation of 0.1 rad about z with a translation, the second a
    /// rotation of 0.2 rad about x.
    const GT_LOG: &str = "0\t 1\t 3\t\r\n  \
9.95004165e-01\t -9.98334166e-02\t  0.00000000e+00\t  4.21000000e-01\t\r\n  \
9.98334166e-02\t  9.95004165e-01\t  0.00000000e+00\t -1.06300000e-01\t\r\n  \
0.00000000e+00\t  0.00000000e+00\t  1.00000000e+00\t  3.11000000e-02\t\r\n  \
0.00000000e+00\t  0.00000000e+00\t  0.00000000e+00\t  1.00000000e+00\t\r\n\
\r\n\
0\t 2\t 3\t\r\n  \
1.00000000e+00\t  0.00000000e+00\t  0.00000000e+00\t -2.50000000e-01\t\r\n  \
0.00000000e+00\t  9.80066578e-01\t -1.98669331e-01\t  0.00000000e+00\t\r\n  \
0.00000000e+00\t  1.98669331e-01\t  9.80066578e-01\t  1.20000000e+00\t\r\n  \
0.00000000e+00\t  0.00000000e+00\t  0.00000000e+00\t  1.00000000e+00\t\r\n";

    fn p() -> &'static Path {
        Path::new("scene/gt.log")
    }

    /// The parse error of `text`, checked to name the file and `line`; returns the reason.
    fn error_at(text: &str, line: usize) -> String {
        let err = parse_log(text, p()).expect_err("a parse error");
        let message = err.to_string();
        let RgbdError::Parse {
            path,
            line: found,
            reason,
        } = err
        else {
            panic!("expected a parse error, got {message}");
        };
        assert_eq!(path, p());
        assert_eq!(found, line, "{reason}");
        assert!(message.contains("scene/gt.log"), "{message}");
        assert!(message.contains(&format!("line {line}")), "{message}");
        reason
    }

    #[test]
    fn redwood_trajectory_reads_as_camera_to_world() {
        let entries = parse_log(REDWOOD, p()).unwrap();
        assert_eq!(entries.len(), 3);
        assert_eq!(entries[1].ids, [1, 1, 2]);
        assert_eq!(entries[2].matrix[(1, 3)], 1.95353);
        let poses = trajectory_from_log(&entries).unwrap();
        // Frame 0 sits at (2, 2, -0.3) in the world: its camera centre maps there.
        let centre = poses[0].transform_point(&Point3::origin());
        assert_relative_eq!(centre, Point3::new(2.0, 2.0, -0.3));
        // Projected rotations stay within the printed digits.
        let r = poses[1].rotation.matrix();
        assert_relative_eq!(r.transpose() * r, Matrix3::identity(), epsilon = 1e-12);
        assert_relative_eq!(r[(0, 2)], 0.0049181, epsilon = 1e-5);
        // Open3D's ids `k k k+1` are what we write.
        let written = log_from_trajectory(&poses);
        assert_eq!(written[2].ids, [2, 2, 3]);
        let again = trajectory_from_log(&parse_log(&format_log(&written), p()).unwrap()).unwrap();
        for (a, b) in poses.iter().zip(&again) {
            assert_relative_eq!(a.to_matrix4(), b.to_matrix4(), epsilon = 1e-8);
        }
    }

    #[test]
    fn gt_log_converts_to_t_ij() {
        let entries = parse_log(GT_LOG, p()).unwrap();
        assert_eq!(entries.len(), 2);
        assert_eq!(entries[0].ids, [0, 1, 3]);
        assert_eq!(entries[1].ids, [0, 2, 3]);
        let pairs = pairs_from_gt_log(&entries).unwrap();
        assert_eq!((pairs[0].i, pairs[0].j, pairs[0].count), (0, 1, 3));
        // The file's matrix maps fragment j's points into fragment i: x_i = M x_j.
        let x_1 = Point3::new(0.3, -0.2, 1.5);
        let m = entries[0].matrix;
        let x_0 = Point3::from_homogeneous(m * x_1.to_homogeneous()).unwrap();
        // T_01 maps fragment 0's points into fragment 1: it undoes M.
        assert_relative_eq!(pairs[0].t_ij.transform_point(&x_0), x_1, epsilon = 1e-7);
        assert_relative_eq!(pairs[0].t_ji().to_matrix4(), m, epsilon = 1e-7);
        // Two fragments with world poses: T_ij is Se3::relative, the file holds its
        // inverse (the toolbox's inv(T_wc_i) * T_wc_j).
        let t_wc_0 = Se3::new(
            So3::from_matrix_nearest(&Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0))
                .unwrap(),
            Vector3::new(1.0, 2.0, 0.5),
        );
        let t_wc_1 = Se3::new(So3::identity(), Vector3::new(-0.5, 0.0, 2.0));
        let file = LogEntry::from_pose([0, 1, 2], &(t_wc_0.inverse() * t_wc_1));
        let pair = pairs_from_gt_log(&[file]).unwrap()[0];
        assert_relative_eq!(
            pair.t_ij.to_matrix4(),
            Se3::relative(&t_wc_0, &t_wc_1).to_matrix4(),
            epsilon = 1e-12
        );
        // And back: the written blocks are the file's.
        let back = gt_log_from_pairs(&pairs);
        assert_eq!(back[1].ids, [0, 2, 3]);
        assert_relative_eq!(back[1].matrix, entries[1].matrix, epsilon = 1e-8);
    }

    #[test]
    fn files_round_trip_through_write_and_read() {
        let dir = std::env::temp_dir().join(format!("anchorreg-logfile-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path: PathBuf = dir.join("gt.log");
        let entries = parse_log(GT_LOG, p()).unwrap();
        write_log(&path, &entries).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("0 1 3\n0.9950041"), "{text}");
        let read = read_log(&path).unwrap();
        assert_eq!(read.len(), 2);
        for (a, b) in entries.iter().zip(&read) {
            assert_eq!(a.ids, b.ids);
            assert_relative_eq!(a.matrix, b.matrix, epsilon = 5e-9);
        }
        assert_eq!(read_gt_log(&path).unwrap()[1].j, 2);
        let traj = dir.join("trajectory.log");
        std::fs::write(&traj, REDWOOD).unwrap();
        assert_eq!(read_trajectory_log(&traj).unwrap().len(), 3);
        match read_log(&dir.join("missing.log")) {
            Err(RgbdError::Io { path, .. }) => assert!(path.ends_with("missing.log")),
            other => panic!("{other:?}"),
        }
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(parse_log("\n# nothing\n\n", p()).unwrap().is_empty());
    }

    const IDENTITY_ROWS: &str = "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n";

    #[test]
    fn malformed_files_name_the_file_and_line() {
        // Metadata: wrong count, not integers.
        let reason = error_at(&format!("0 1\n{IDENTITY_ROWS}"), 1);
        assert!(reason.contains("3 integers"), "{reason}");
        let reason = error_at(&format!("0 1 3\n{IDENTITY_ROWS}\n0 2 x\n"), 7);
        assert!(reason.contains("`x` is not an integer"), "{reason}");
        let reason = error_at(&format!("0 1.5 3\n{IDENTITY_ROWS}"), 1);
        assert!(reason.contains("`1.5`"), "{reason}");
        // Rows: wrong count, not a number, not finite.
        let reason = error_at("0 1 3\n1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n", 3);
        assert!(reason.contains("4 numbers, found 3"), "{reason}");
        let reason = error_at("0 1 3\n1 0 0 0\n0 1 0 0 0\n0 0 1 0\n0 0 0 1\n", 3);
        assert!(reason.contains("found 5"), "{reason}");
        let reason = error_at("# header\n0 1 3\n1 0 0 0\n0 1 0 0\n0 0 1 abc\n0 0 0 1\n", 5);
        assert!(reason.contains("`abc` is not a number"), "{reason}");
        let reason = error_at("0 1 3\r\n1 0 0 nan\r\n0 1 0 0\r\n0 0 1 0\r\n0 0 0 1\r\n", 2);
        assert!(
            reason.contains("`nan`") && reason.contains("not finite"),
            "{reason}"
        );
        let reason = error_at("0 1 3\n1 0 0 0\n0 1 0 -inf\n0 0 1 0\n0 0 0 1\n", 3);
        assert!(reason.contains("`-inf`"), "{reason}");
        // Last row.
        let reason = error_at("0 1 3\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1e-5 1\n", 5);
        assert!(reason.contains("0 0 0 1"), "{reason}");
        // A last row off by less than the tolerance reads.
        assert!(parse_log("0 1 3\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1e-7 1\n", p()).is_ok());
        // Rotation block: scaled, reflected, rounded too coarsely.
        let reason = error_at("0 1 3\n1.01 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", 2);
        assert!(reason.contains("not a rotation"), "{reason}");
        assert!(reason.contains("lines 2-4"), "{reason}");
        error_at("0 1 3\n-1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", 2);
        error_at(
            "\n\n0 1 3\n0.99 -0.1 0 0\n0.1 0.99 0 0\n0 0 1 0\n0 0 0 1\n",
            4,
        );
        // A truncated last block names its metadata line.
        let text = format!("0 1 3\n{IDENTITY_ROWS}0 2 3\n1 0 0 0\n0 1 0 0\n");
        let reason = error_at(&text, 6);
        assert!(reason.contains("after 2 of its 4"), "{reason}");
        let reason = error_at(&format!("{GT_LOG}0 2 3\n"), 12);
        assert!(reason.contains("after 0 of its 4"), "{reason}");
    }

    #[test]
    fn entries_not_from_a_file_are_checked() {
        let mut bad = LogEntry::from_pose([0, 1, 2], &Se3::identity());
        bad.matrix[(0, 0)] = 2.0;
        match trajectory_from_log(&[bad.clone()]) {
            Err(RgbdError::InvalidArgument { reason }) => {
                assert!(reason.contains("`0 1 2`"), "{reason}")
            }
            other => panic!("{other:?}"),
        }
        let negative = LogEntry::from_pose([-1, 1, 2], &Se3::identity());
        match pairs_from_gt_log(&[negative]) {
            Err(RgbdError::InvalidArgument { reason }) => {
                assert!(reason.contains("`-1 1 2`"), "{reason}")
            }
            other => panic!("{other:?}"),
        }
    }
}
