//! Unit quaternions `(w, x, y, z)` and TUM trajectory lines.
//!
//! Quaternions are stored scalar first, `q = (w, x, y, z)`, and interoperate with
//! nalgebra's `UnitQuaternion` (`From` both ways). [`So3::to_quaternion`] returns the
//! representative with `w >= 0`.
//!
//! A TUM trajectory line is `timestamp tx ty tz qx qy qz qw` (note the scalar last) and
//! holds a camera-to-world pose `T_wc`. Blank lines and lines starting with `#` are
//! skipped by [`parse_tum_trajectory`]; every other malformed line is a
//! [`GeometryError::TrajectoryParse`] naming its 1-based line number.

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

use crate::{GeometryError, Se3, So3};

/// Quaternions whose norm is below this are rejected (they carry no rotation).
const MIN_QUATERNION_NORM: f64 = 1e-12;

impl So3 {
    /// The unit quaternion `(w, x, y, z)` of the rotation, with `w >= 0`.
    pub fn to_quaternion(&self) -> [f64; 4] {
        let q = UnitQuaternion::from(*self);
        let (w, x, y, z) = (q.w, q.i, q.j, q.k);
        if w < 0.0 {
            [-w, -x, -y, -z]
        } else {
            [w, x, y, z]
        }
    }

    /// The rotation of a quaternion `(w, x, y, z)`, normalized first; rejects
    /// non-finite and (nearly) zero quaternions.
    pub fn from_quaternion(w: f64, x: f64, y: f64, z: f64) -> Result<Self, GeometryError> {
        if ![w, x, y, z].iter().all(|v| v.is_finite()) {
            return Err(GeometryError::NonFinite { what: "quaternion" });
        }
        let n = (w * w + x * x + y * y + z * z).sqrt();
        if n < MIN_QUATERNION_NORM {
            return Err(GeometryError::InvalidValue {
                what: "quaternion norm",
                value: n,
                reason: "a zero quaternion has no rotation",
            });
        }
        Ok(So3::from(UnitQuaternion::from_quaternion(Quaternion::new(
            w, x, y, z,
        ))))
    }
}

impl From<So3> for UnitQuaternion<f64> {
    fn from(r: So3) -> Self {
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r.matrix()))
    }
}

impl From<UnitQuaternion<f64>> for So3 {
    fn from(q: UnitQuaternion<f64>) -> Self {
        let m: Matrix3<f64> = q.to_rotation_matrix().into_inner();
        So3::from_matrix_unchecked(m)
    }
}

/// One pose of a TUM trajectory: a timestamp in seconds and the camera-to-world `T_wc`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TumPose {
    /// Seconds.
    pub timestamp: f64,
    /// Camera-to-world pose.
    pub pose: Se3,
}

/// Formats `timestamp tx ty tz qx qy qz qw` (6 decimals for the timestamp, 9 for the
/// rest), without a line break.
pub fn format_tum_line(timestamp: f64, pose_wc: &Se3) -> String {
    let t = &pose_wc.translation;
    let [w, x, y, z] = pose_wc.rotation.to_quaternion();
    format!(
        "{timestamp:.6} {:.9} {:.9} {:.9} {x:.9} {y:.9} {z:.9} {w:.9}",
        t.x, t.y, t.z
    )
}

/// Formats a whole trajectory, one line per pose, each ending with `\n`.
pub fn format_tum_trajectory(poses: &[TumPose]) -> String {
    let mut out = String::with_capacity(poses.len() * 96);
    for p in poses {
        out.push_str(&format_tum_line(p.timestamp, &p.pose));
        out.push('\n');
    }
    out
}

/// Parses one TUM line (`line_number` is used in errors only, 1-based).
pub fn parse_tum_line(line: &str, line_number: usize) -> Result<TumPose, GeometryError> {
    let err = |reason: String| GeometryError::TrajectoryParse {
        line: line_number,
        reason,
    };
    let fields: Vec<&str> = line.split_whitespace().collect();
    if fields.len() != 8 {
        return Err(err(format!(
            "expected 8 fields (timestamp tx ty tz qx qy qz qw), found {}",
            fields.len()
        )));
    }
    let mut v = [0.0f64; 8];
    for (k, f) in fields.iter().enumerate() {
        v[k] = f
            .parse::<f64>()
            .map_err(|e| err(format!("field {} {f:?} is not a number: {e}", k + 1)))?;
        if !v[k].is_finite() {
            return Err(err(format!("field {} {f:?} is not finite", k + 1)));
        }
    }
    let rotation = So3::from_quaternion(v[7], v[4], v[5], v[6])
        .map_err(|e| err(format!("bad quaternion: {e}")))?;
    Ok(TumPose {
        timestamp: v[0],
        pose: Se3::new(rotation, Vector3::new(v[1], v[2], v[3])),
    })
}

/// Parses a whole TUM trajectory text, skipping blank and `#` comment lines.
pub fn parse_tum_trajectory(text: &str) -> Result<Vec<TumPose>, GeometryError> {
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let trimmed = line.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        out.push(parse_tum_line(trimmed, k + 1)?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Twist;
    use crate::numdiff::example_rotation_vectors;
    use approx::assert_relative_eq;

    #[test]
    fn quaternion_round_trip_on_examples() {
        for w in example_rotation_vectors() {
            let r = So3::exp(&w);
            let [qw, qx, qy, qz] = r.to_quaternion();
            assert!(qw >= 0.0);
            assert_relative_eq!(
                (qw * qw + qx * qx + qy * qy + qz * qz).sqrt(),
                1.0,
                epsilon = 1e-14
            );
            let back = So3::from_quaternion(qw, qx, qy, qz).unwrap();
            assert_relative_eq!(back.matrix(), r.matrix(), epsilon = 1e-14);
            // Both signs describe the same rotation.
            let neg = So3::from_quaternion(-qw, -qx, -qy, -qz).unwrap();
            assert_relative_eq!(neg.matrix(), r.matrix(), epsilon = 1e-14);
        }
    }

    #[test]
    fn matches_the_half_angle_formula() {
        let w = Vector3::new(0.2, -0.4, 0.9);
        let theta = w.norm();
        let q = So3::exp(&w).to_quaternion();
        let axis = w / theta;
        let expected = [
            (theta / 2.0).cos(),
            axis.x * (theta / 2.0).sin(),
            axis.y * (theta / 2.0).sin(),
            axis.z * (theta / 2.0).sin(),
        ];
        for k in 0..4 {
            assert_relative_eq!(q[k], expected[k], epsilon = 1e-14);
        }
    }

    #[test]
    fn tum_round_trip() {
        let poses: Vec<TumPose> = (0..5)
            .map(|k| TumPose {
                timestamp: 1_305_031_102.175304 + 0.033 * k as f64,
                pose: Se3::exp(&Twist::new(
                    0.1 * k as f64,
                    -0.3,
                    1.2,
                    0.4,
                    -0.2 * k as f64,
                    0.6 * k as f64,
                )),
            })
            .collect();
        let text = format!(
            "# timestamp tx ty tz qx qy qz qw\n\n{}",
            format_tum_trajectory(&poses)
        );
        let back = parse_tum_trajectory(&text).unwrap();
        assert_eq!(back.len(), poses.len());
        for (a, b) in back.iter().zip(&poses) {
            assert_relative_eq!(a.timestamp, b.timestamp, epsilon = 1e-6);
            assert_relative_eq!(a.pose.to_matrix4(), b.pose.to_matrix4(), epsilon = 1e-8);
        }
    }

    #[test]
    fn parses_a_tum_line_with_scalar_last() {
        let p = parse_tum_line("1.5 1 2 3 0 0 0.7071067811865476 0.7071067811865476", 1).unwrap();
        assert_relative_eq!(p.pose.translation, Vector3::new(1.0, 2.0, 3.0));
        assert_relative_eq!(
            p.pose.rotation.act(&Vector3::x()),
            Vector3::y(),
            epsilon = 1e-12
        );
    }

    #[test]
    fn malformed_lines_are_typed_errors_with_line_numbers() {
        let bad_count = parse_tum_trajectory("# c\n1 2 3 4 0 0 0 1\n1 2 3\n");
        assert!(matches!(
            bad_count,
            Err(GeometryError::TrajectoryParse { line: 3, .. })
        ));
        let not_number = parse_tum_line("1 2 x 4 0 0 0 1", 7);
        assert!(matches!(
            not_number,
            Err(GeometryError::TrajectoryParse { line: 7, .. })
        ));
        let zero_q = parse_tum_line("1 2 3 4 0 0 0 0", 2);
        assert!(matches!(
            zero_q,
            Err(GeometryError::TrajectoryParse { line: 2, .. })
        ));
        let nan = parse_tum_line("1 2 3 NaN 0 0 0 1", 4);
        assert!(matches!(
            nan,
            Err(GeometryError::TrajectoryParse { line: 4, .. })
        ));
        assert!(So3::from_quaternion(f64::INFINITY, 0.0, 0.0, 0.0).is_err());
    }
}
