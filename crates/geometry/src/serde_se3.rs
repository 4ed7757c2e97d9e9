//! Serialization of [`Se3`] (feature `serde`): a rigid motion is written in the three
//! forms a reader of the JSON may want, and read back from its matrix.
//!
//! ```json
//! { "matrix": [[r00, r01, r02, tx], [..], [..], [0, 0, 0, 1]],
//!   "quaternion_xyzw": [qx, qy, qz, qw],
//!   "translation_m": [tx, ty, tz] }
//! ```
//!
//! The matrix is row-major and homogeneous; the quaternion is Hamilton, scalar last, with
//! `w >= 0`; the translation is in metres. Deserialization reads `matrix` (the other two
//! fields are optional) and checks it as [`Se3::from_matrix4`] does.

use nalgebra::Matrix4;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::Se3;

#[derive(Serialize)]
struct PoseOut {
    matrix: [[f64; 4]; 4],
    quaternion_xyzw: [f64; 4],
    translation_m: [f64; 3],
}

#[derive(Deserialize)]
struct PoseIn {
    matrix: [[f64; 4]; 4],
}

impl Serialize for Se3 {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let m = self.to_matrix4();
        let [w, x, y, z] = self.rotation.to_quaternion();
        let t = &self.translation;
        PoseOut {
            matrix: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
            quaternion_xyzw: [x, y, z, w],
            translation_m: [t.x, t.y, t.z],
        }
        .serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for Se3 {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let PoseIn { matrix } = PoseIn::deserialize(deserializer)?;
        let m = Matrix4::from_fn(|r, c| matrix[r][c]);
        Se3::from_matrix4(&m).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use approx::assert_relative_eq;
    use nalgebra::Vector3;

    use crate::so3::So3;
    use crate::{Se3, Twist};

    #[test]
    fn round_trip_keeps_the_pose_and_writes_all_three_forms() {
        let pose = Se3::exp(&Twist::new(0.1, -0.2, 0.3, 0.4, -0.5, 0.6));
        let json = serde_json::to_value(pose).unwrap();
        assert_eq!(json["matrix"].as_array().unwrap().len(), 4);
        assert!(json["quaternion_xyzw"][3].as_f64().unwrap() >= 0.0);
        assert_relative_eq!(
            json["translation_m"][2].as_f64().unwrap(),
            pose.translation.z
        );
        let back: Se3 = serde_json::from_value(json).unwrap();
        assert_relative_eq!(back.to_matrix4(), pose.to_matrix4(), epsilon = 1e-12);
    }

    #[test]
    fn a_matrix_that_is_not_a_rotation_is_rejected() {
        let bad = r#"{"matrix": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#;
        assert!(serde_json::from_str::<Se3>(bad).is_err());
        let nan = Se3::new(So3::identity(), Vector3::new(f64::NAN, 0.0, 0.0));
        let text = serde_json::to_string(&nan).unwrap(); // NaN is written as null
        assert!(serde_json::from_str::<Se3>(&text).is_err());
    }
}
