//! Parsers of the datasets' small text files: 4x4 pose matrices, 3x3 and 4x4 intrinsics,
//! TUM file lists (`timestamp filename`) and TUM trajectories
//! (`timestamp tx ty tz qx qy qz qw`).
//!
//! Every parser takes the text and the path it came from (for messages only), never
//! panics, and reports the 1-based line of the first bad token.

use std::path::Path;

use anchorreg_geometry::{Se3, So3};
use nalgebra::{Matrix3, Matrix4, Quaternion, UnitQuaternion, Vector3};

use crate::RgbdError;

/// Largest `|R^T R - I|_F` of a pose's rotation block that is still read as a rotation
/// (datasets print poses with about six significant digits); the block is then projected
/// onto SO(3).
pub const ROTATION_TOLERANCE: f64 = 1e-3;

fn parse_error(path: &Path, line: usize, reason: impl Into<String>) -> RgbdError {
    RgbdError::Parse {
        path: path.to_path_buf(),
        line,
        reason: reason.into(),
    }
}

/// Splits a line into tokens at whitespace and commas.
fn tokens(line: &str) -> impl Iterator<Item = &str> {
    line.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
}

/// Parses one number; `inf`, `-inf` and `nan` are accepted (callers decide what a
/// non-finite value means).
fn number(token: &str, path: &Path, line: usize) -> Result<f64, RgbdError> {
    token
        .parse::<f64>()
        .map_err(|_| parse_error(path, line, format!("`{token}` is not a number")))
}

/// Reads exactly `expected` numbers (any line structure), skipping blank lines and
/// lines starting with `#`.
pub fn parse_numbers(text: &str, path: &Path, expected: usize) -> Result<Vec<f64>, RgbdError> {
    let mut values = Vec::with_capacity(expected);
    let mut last_line = 0;
    for (index, line) in text.lines().enumerate() {
        if line.trim_start().starts_with('#') {
            continue;
        }
        for token in tokens(line) {
            last_line = index + 1;
            if values.len() == expected {
                return Err(parse_error(
                    path,
                    last_line,
                    format!("more than {expected} numbers"),
                ));
            }
            values.push(number(token, path, last_line)?);
        }
    }
    if values.len() != expected {
        return Err(parse_error(
            path,
            last_line.max(1),
            format!("expected {expected} numbers, found {}", values.len()),
        ));
    }
    Ok(values)
}

/// Reads a 4x4 matrix written row by row (non-finite entries allowed).
pub fn parse_matrix4(text: &str, path: &Path) -> Result<Matrix4<f64>, RgbdError> {
    let v = parse_numbers(text, path, 16)?;
    Ok(Matrix4::from_row_slice(&v))
}

/// Turns a 4x4 camera-to-world matrix into a pose.
///
/// Returns `Ok(None)` when any entry is non-finite: ScanNet marks frames without a
/// tracked pose with `-inf`, and the loaders drop such frames. A finite matrix must be
/// rigid: last row `[0 0 0 1]` (to `1e-4`) and a rotation block with
/// `|R^T R - I|_F < ROTATION_TOLERANCE` and `det R > 0`; the block is then projected onto
/// the nearest rotation, `R = U V^T` from the SVD `R = U S V^T`.
pub fn pose_from_matrix(m: &Matrix4<f64>, path: &Path) -> Result<Option<Se3>, RgbdError> {
    if m.iter().any(|v| !v.is_finite()) {
        return Ok(None);
    }
    let last = m.fixed_view::<1, 4>(3, 0);
    let expected_last = [0.0, 0.0, 0.0, 1.0];
    if last
        .iter()
        .zip(expected_last)
        .any(|(a, b)| (a - b).abs() > 1e-4)
    {
        return Err(parse_error(
            path,
            4,
            format!("last row of a rigid motion must be 0 0 0 1, found {last}"),
        ));
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let rotation = project_to_rotation(&r).map_err(|reason| parse_error(path, 1, reason))?;
    let rotation = So3::from_matrix(rotation).map_err(|source| RgbdError::Geometry {
        context: format!("pose in {}", path.display()),
        source,
    })?;
    let translation = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Ok(Some(Se3::new(rotation, translation)))
}

/// Projects a nearly orthonormal matrix onto SO(3), rejecting matrices that are not
/// nearly a rotation.
fn project_to_rotation(r: &Matrix3<f64>) -> Result<Matrix3<f64>, String> {
    let orthogonality = (r.transpose() * r - Matrix3::identity()).norm();
    let det = r.determinant();
    if orthogonality.is_nan() || orthogonality >= ROTATION_TOLERANCE || det <= 0.0 {
        return Err(format!(
            "rotation block is not a rotation (|R^T R - I| = {orthogonality:.3e}, det = {det:.6})"
        ));
    }
    let svd = r.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err("SVD of the rotation block failed".into());
    };
    let mut projected = u * v_t;
    if projected.determinant() < 0.0 {
        let mut u = u;
        u.column_mut(2).neg_mut();
        projected = u * v_t;
    }
    Ok(projected)
}

/// Reads a 4x4 camera-to-world pose file's text (3DMatch `frame-*.pose.txt`, ScanNet
/// `pose/N.txt`); `Ok(None)` for a non-finite (invalid) pose.
pub fn parse_pose(text: &str, path: &Path) -> Result<Option<Se3>, RgbdError> {
    pose_from_matrix(&parse_matrix4(text, path)?, path)
}

/// Pinhole parameters read from an intrinsics file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x, in pixels.
    pub fx: f64,
    /// Focal length along y, in pixels.
    pub fy: f64,
    /// Principal point x, in pixels.
    pub cx: f64,
    /// Principal point y, in pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// The camera for an image of `width x height` pixels.
    pub fn camera(
        &self,
        width: u32,
        height: u32,
        path: &Path,
    ) -> Result<anchorreg_geometry::PinholeCamera, RgbdError> {
        anchorreg_geometry::PinholeCamera::new(self.fx, self.fy, self.cx, self.cy, width, height)
            .map_err(|source| RgbdError::Geometry {
                context: format!("intrinsics in {}", path.display()),
                source,
            })
    }
}

fn intrinsics_from_k(k: &Matrix3<f64>, path: &Path) -> Result<Intrinsics, RgbdError> {
    if k.iter().any(|v| !v.is_finite()) {
        return Err(parse_error(path, 1, "non-finite intrinsics"));
    }
    let zero_ok = |v: f64| v.abs() <= 1e-9;
    if !zero_ok(k[(1, 0)]) || !zero_ok(k[(2, 0)]) || !zero_ok(k[(2, 1)]) {
        return Err(parse_error(path, 2, "K must be upper triangular"));
    }
    if !zero_ok(k[(0, 1)]) {
        return Err(parse_error(
            path,
            1,
            format!("non-zero skew {} is not supported", k[(0, 1)]),
        ));
    }
    if (k[(2, 2)] - 1.0).abs() > 1e-9 {
        return Err(parse_error(
            path,
            3,
            format!("K[2][2] must be 1, found {}", k[(2, 2)]),
        ));
    }
    if k[(0, 0)] <= 0.0 || k[(1, 1)] <= 0.0 {
        return Err(parse_error(
            path,
            1,
            format!(
                "focal lengths must be positive, found fx={} fy={}",
                k[(0, 0)],
                k[(1, 1)]
            ),
        ));
    }
    Ok(Intrinsics {
        fx: k[(0, 0)],
        fy: k[(1, 1)],
        cx: k[(0, 2)],
        cy: k[(1, 2)],
    })
}

/// Reads a 3x3 calibration matrix `K` (3DMatch / 7-Scenes / SUN3D `camera-intrinsics.txt`).
pub fn parse_intrinsics3(text: &str, path: &Path) -> Result<Intrinsics, RgbdError> {
    let v = parse_numbers(text, path, 9)?;
    intrinsics_from_k(&Matrix3::from_row_slice(&v), path)
}

/// Reads a 4x4 intrinsics matrix whose upper-left block is `K` (ScanNet
/// `intrinsic/intrinsic_{color,depth}.txt`); the rest is not used.
pub fn parse_intrinsics4(text: &str, path: &Path) -> Result<Intrinsics, RgbdError> {
    let m = parse_matrix4(text, path)?;
    if m.iter().any(|v| !v.is_finite()) {
        return Err(parse_error(path, 1, "non-finite intrinsics"));
    }
    intrinsics_from_k(&m.fixed_view::<3, 3>(0, 0).into_owned(), path)
}

/// Reads a user intrinsics file for TUM: either one line `fx fy cx cy [d0..d4]` (the
/// distortion numbers are ignored, as the loader ignores distortion) or three lines of a
/// 3x3 matrix `K`.
pub fn parse_intrinsics_user(text: &str, path: &Path) -> Result<Intrinsics, RgbdError> {
    let mut rows: Vec<(usize, Vec<f64>)> = Vec::new();
    for (index, line) in text.lines().enumerate() {
        if line.trim_start().starts_with('#') {
            continue;
        }
        let values = tokens(line)
            .map(|t| number(t, path, index + 1))
            .collect::<Result<Vec<_>, _>>()?;
        if !values.is_empty() {
            rows.push((index + 1, values));
        }
    }
    match rows.as_slice() {
        [(_, v)] if (4..=9).contains(&v.len()) => {
            let k = Matrix3::new(v[0], 0.0, v[2], 0.0, v[1], v[3], 0.0, 0.0, 1.0);
            intrinsics_from_k(&k, path)
        }
        [(_, a), (_, b), (_, c)] if a.len() == 3 && b.len() == 3 && c.len() == 3 => {
            let all: Vec<f64> = a.iter().chain(b).chain(c).copied().collect();
            intrinsics_from_k(&Matrix3::from_row_slice(&all), path)
        }
        _ => Err(parse_error(
            path,
            rows.first().map_or(1, |r| r.0),
            "expected one line `fx fy cx cy [d0..d4]` or three lines of a 3x3 K",
        )),
    }
}

/// One row of a TUM file list (`rgb.txt`, `depth.txt`).
#[derive(Debug, Clone, PartialEq)]
pub struct TumListEntry {
    /// Seconds.
    pub timestamp: f64,
    /// The file, relative to the sequence directory.
    pub file: String,
    /// 1-based line in the list file.
    pub line: usize,
}

/// Reads a TUM file list: `timestamp filename` per line, `#` comments. Further columns
/// are ignored.
pub fn parse_tum_list(text: &str, path: &Path) -> Result<Vec<TumListEntry>, RgbdError> {
    let mut out = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let line_no = index + 1;
        if line.trim_start().starts_with('#') {
            continue;
        }
        let mut it = line.split_whitespace();
        let Some(stamp) = it.next() else { continue };
        let timestamp = number(stamp, path, line_no)?;
        if !timestamp.is_finite() {
            return Err(parse_error(path, line_no, "non-finite timestamp"));
        }
        let Some(file) = it.next() else {
            return Err(parse_error(
                path,
                line_no,
                "missing file name after timestamp",
            ));
        };
        out.push(TumListEntry {
            timestamp,
            file: file.to_string(),
            line: line_no,
        });
    }
    Ok(out)
}

/// Reads a TUM trajectory (`groundtruth.txt`): `timestamp tx ty tz qx qy qz qw` per line,
/// camera-to-world. The quaternion must have a norm within 1% of one and is normalised.
pub fn parse_tum_trajectory(text: &str, path: &Path) -> Result<Vec<(f64, Se3)>, RgbdError> {
    let mut out = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let line_no = index + 1;
        if line.trim_start().starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let values: Vec<f64> = line
            .split_whitespace()
            .map(|t| number(t, path, line_no))
            .collect::<Result<_, _>>()?;
        if values.len() != 8 {
            return Err(parse_error(
                path,
                line_no,
                format!(
                    "expected 8 values (timestamp tx ty tz qx qy qz qw), found {}",
                    values.len()
                ),
            ));
        }
        if values.iter().any(|v| !v.is_finite()) {
            return Err(parse_error(path, line_no, "non-finite value"));
        }
        // nalgebra's Quaternion::new takes (w, i, j, k); TUM stores qx qy qz qw.
        let q = Quaternion::new(values[7], values[4], values[5], values[6]);
        let norm = q.norm();
        if (norm - 1.0).abs() > 1e-2 {
            return Err(parse_error(
                path,
                line_no,
                format!("quaternion norm {norm} is not 1"),
            ));
        }
        let unit = UnitQuaternion::from_quaternion(q);
        let rotation = So3::from_matrix_unchecked(*unit.to_rotation_matrix().matrix());
        let translation = Vector3::new(values[1], values[2], values[3]);
        out.push((values[0], Se3::new(rotation, translation)));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn p() -> &'static Path {
        Path::new("test.txt")
    }

    #[test]
    fn pose_with_rounded_rotation_is_projected() {
        let text = "-5.44199000e-01 -3.45566000e-01 7.64486000e-01 -3.53754900e+00\n\
                    -3.62200000e-02 -9.00702000e-01 -4.32921000e-01 1.00040900e+00\n\
                    8.38175000e-01 -2.63287000e-01 4.77647000e-01 6.61660000e-01\n\
                    0 0 0 1\n";
        let pose = parse_pose(text, p()).unwrap().unwrap();
        let r = pose.rotation.matrix();
        assert_relative_eq!(r.transpose() * r, Matrix3::identity(), epsilon = 1e-12);
        assert_relative_eq!(r[(0, 0)], -0.544199, epsilon = 1e-5);
        assert_relative_eq!(pose.translation.x, -3.537549, epsilon = 1e-12);
    }

    #[test]
    fn infinite_pose_is_none() {
        let text =
            "-inf -inf -inf -inf\n-inf -inf -inf -inf\n-inf -inf -inf -inf\n-inf -inf -inf -inf";
        assert!(parse_pose(text, p()).unwrap().is_none());
    }

    #[test]
    fn malformed_poses_are_errors_with_lines() {
        let short = "1 0 0 0\n0 1 0 0\n0 0 1 0\n";
        assert!(matches!(
            parse_pose(short, p()),
            Err(RgbdError::Parse { .. })
        ));
        let word = "1 0 0 0\n0 1 x 0\n0 0 1 0\n0 0 0 1";
        assert!(matches!(
            parse_pose(word, p()),
            Err(RgbdError::Parse { line: 2, .. })
        ));
        let scaled = "2 0 0 0\n0 2 0 0\n0 0 2 0\n0 0 0 1";
        assert!(matches!(
            parse_pose(scaled, p()),
            Err(RgbdError::Parse { .. })
        ));
        let reflection = "-1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1";
        assert!(matches!(
            parse_pose(reflection, p()),
            Err(RgbdError::Parse { .. })
        ));
        let projective = "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0.5 0 1";
        assert!(matches!(
            parse_pose(projective, p()),
            Err(RgbdError::Parse { line: 4, .. })
        ));
        let long = "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1 5";
        assert!(matches!(
            parse_pose(long, p()),
            Err(RgbdError::Parse { .. })
        ));
    }

    #[test]
    fn intrinsics_three_and_four() {
        let k3 = " 5.70342205e+02\t  0.00000000e+00\t  3.20000000e+02\t\n 0 5.70342205e+02 2.4e2\n0 0 1\n";
        let k = parse_intrinsics3(k3, p()).unwrap();
        assert_relative_eq!(k.fx, 570.342205);
        assert_relative_eq!(k.cy, 240.0);
        let k4 = "1170.1 0 647.7 0\n0 1170.2 483.7 0\n0 0 1 0\n0 0 0 1\n";
        let k = parse_intrinsics4(k4, p()).unwrap();
        assert_relative_eq!(k.fy, 1170.2);
        assert_relative_eq!(k.cx, 647.7);
        assert!(parse_intrinsics3("570 0 320\n0 570 240\n0 0 0\n", p()).is_err());
        assert!(parse_intrinsics3("570 1 320\n0 570 240\n0 0 1\n", p()).is_err());
        assert!(parse_intrinsics3("-570 0 320\n0 570 240\n0 0 1\n", p()).is_err());
        assert!(parse_intrinsics3("570 0 320\n0 570 240\n", p()).is_err());
        assert!(parse_intrinsics4("nan 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1", p()).is_err());
    }

    #[test]
    fn user_intrinsics_forms() {
        let a = parse_intrinsics_user("517.3 516.5 318.6 255.3 0.2624 -0.9531", p()).unwrap();
        assert_relative_eq!(a.cy, 255.3);
        let b = parse_intrinsics_user("# K\n525 0 319.5\n0 525 239.5\n0 0 1\n", p()).unwrap();
        assert_relative_eq!(b.cx, 319.5);
        assert!(parse_intrinsics_user("525 525", p()).is_err());
        assert!(parse_intrinsics_user("525 0 319.5 0 525 239.5 0 0 1 0", p()).is_err());
        assert!(parse_intrinsics_user("525 525 319.5 239.5\n1 2 3 4", p()).is_err());
        let nine =
            parse_intrinsics_user("517.3 516.5 318.6 255.3 0.26 -0.95 -0.005 0.003 1.16", p());
        assert_relative_eq!(nine.unwrap().fy, 516.5);
    }

    #[test]
    fn tum_lists_and_trajectories() {
        let list = "# comment\n# timestamp filename\n1305031102.175304 rgb/1305031102.175304.png\n\n1.5 depth/a.png extra\n";
        let rows = parse_tum_list(list, p()).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].file, "rgb/1305031102.175304.png");
        assert_eq!(rows[1].line, 5);
        assert!(parse_tum_list("1.0\n", p()).is_err());
        assert!(parse_tum_list("abc rgb/x.png\n", p()).is_err());
        assert!(parse_tum_list("inf rgb/x.png\n", p()).is_err());

        let traj = "# ground truth\n1.0 1 2 3 0 0 0 1\n2.0 0 0 0 0.7071068 0 0 0.7071068\n";
        let rows = parse_tum_trajectory(traj, p()).unwrap();
        assert_eq!(rows.len(), 2);
        assert_relative_eq!(rows[0].1.translation, Vector3::new(1.0, 2.0, 3.0));
        let r = rows[1].1.rotation.matrix();
        // 90 degrees about x: y -> z.
        assert_relative_eq!(r * Vector3::y(), Vector3::z(), epsilon = 1e-6);
        assert!(parse_tum_trajectory("1.0 1 2 3 0 0 0\n", p()).is_err());
        assert!(parse_tum_trajectory("1.0 1 2 3 0 0 0 0\n", p()).is_err());
        assert!(parse_tum_trajectory("1.0 1 2 3 0 0 0 2\n", p()).is_err());
    }
}
