//! Camera intrinsics files for frames given by the user.
//!
//! Two forms are read, told apart by the first non-blank character:
//!
//! - JSON (starts with `{`): `{"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5,
//!   "width": 640, "height": 480}`; `width` and `height` are optional and, where given,
//!   must equal the images' size;
//! - text: one line `fx fy cx cy` (further numbers, e.g. distortion, are ignored) or three
//!   lines of the 3x3 calibration matrix `K = [fx 0 cx; 0 fy cy; 0 0 1]` (the 3DMatch
//!   `camera-intrinsics.txt`); `#` starts a comment line.
//!
//! Pixel centres sit at integer coordinates (the workspace's [`PinholeCamera`]
//! convention). NaN or infinite values, non-positive focal lengths, a zero size, skew and
//! malformed files are [`TrainerError::Intrinsics`] naming the file and the value.

use std::path::{Path, PathBuf};

use anchorreg_geometry::PinholeCamera;
use anchorreg_rgbd::RgbdError;
use anchorreg_rgbd::loaders::text::parse_intrinsics_user;
use serde::{Deserialize, Serialize};

use crate::TrainerError;

/// Intrinsics read from a file: focal lengths and principal point in pixels, and the image
/// size where the file states it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Image width the intrinsics belong to, where stated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub width: Option<u32>,
    /// Image height the intrinsics belong to, where stated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height: Option<u32>,
    /// The file they were read from (for messages); empty for values given in code.
    #[serde(skip)]
    pub source: PathBuf,
}

impl CameraIntrinsics {
    /// Intrinsics given in code, without a stated image size.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            fx,
            fy,
            cx,
            cy,
            width: None,
            height: None,
            source: PathBuf::new(),
        }
    }

    fn error(&self, reason: impl Into<String>) -> TrainerError {
        TrainerError::Intrinsics {
            path: self.source.clone(),
            reason: reason.into(),
        }
    }

    /// Checks the values: finite, positive focal lengths.
    pub fn validate(&self) -> Result<(), TrainerError> {
        for (name, value) in [
            ("fx", self.fx),
            ("fy", self.fy),
            ("cx", self.cx),
            ("cy", self.cy),
        ] {
            if !value.is_finite() {
                return Err(self.error(format!("{name} is {value}, not a finite number")));
            }
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(self.error(format!(
                "focal lengths must be positive, found fx={} fy={}",
                self.fx, self.fy
            )));
        }
        if self.width == Some(0) || self.height == Some(0) {
            return Err(self.error("width and height must be positive"));
        }
        Ok(())
    }

    /// The camera of an image of `width x height` pixels; fails when the file states
    /// another size.
    pub fn camera(&self, width: u32, height: u32) -> Result<PinholeCamera, TrainerError> {
        self.validate()?;
        let stated = (self.width.unwrap_or(width), self.height.unwrap_or(height));
        if stated != (width, height) {
            return Err(self.error(format!(
                "stated for {}x{} images, the images are {width}x{height}",
                stated.0, stated.1
            )));
        }
        PinholeCamera::new(self.fx, self.fy, self.cx, self.cy, width, height)
            .map_err(|e| self.error(e.to_string()))
    }
}

/// Reads an intrinsics file (JSON or text, see the module docs) and validates it.
pub fn read_intrinsics(path: &Path) -> Result<CameraIntrinsics, TrainerError> {
    let bytes = std::fs::read(path).map_err(|source| TrainerError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |reason: String| TrainerError::Intrinsics {
        path: path.to_path_buf(),
        reason,
    };
    let text = String::from_utf8(bytes).map_err(|e| bad(format!("not UTF-8 text: {e}")))?;
    parse_intrinsics(&text, path)
}

/// Parses the text of an intrinsics file; `path` names it in errors.
///
/// ```
/// use std::path::Path;
/// use anchorreg_trainer::export::intrinsics::parse_intrinsics;
///
/// let json = r#"{"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}"#;
/// let camera = parse_intrinsics(json, Path::new("camera.json"))?.camera(640, 480)?;
/// approx::assert_relative_eq!(camera.fx, 525.0);
/// let k = "525 0 319.5\n0 525 239.5\n0 0 1\n"; // a 3x3 K reads the same
/// assert_eq!(parse_intrinsics(k, Path::new("K.txt"))?.camera(640, 480)?, camera);
/// assert!(parse_intrinsics("nan 525 319.5 239.5", Path::new("bad.txt")).is_err());
/// # Ok::<(), anchorreg_trainer::TrainerError>(())
/// ```
pub fn parse_intrinsics(text: &str, path: &Path) -> Result<CameraIntrinsics, TrainerError> {
    let bad = |reason: String| TrainerError::Intrinsics {
        path: path.to_path_buf(),
        reason,
    };
    let mut intrinsics = if text.trim_start().starts_with('{') {
        serde_json::from_str::<CameraIntrinsics>(text).map_err(|e| {
            bad(format!(
                "expected JSON {{fx, fy, cx, cy[, width, height]}}: {e}"
            ))
        })?
    } else {
        let k = parse_intrinsics_user(text, path).map_err(|e| match e {
            RgbdError::Parse { line, reason, .. } => bad(format!("line {line}: {reason}")),
            other => bad(other.to_string()),
        })?;
        CameraIntrinsics::new(k.fx, k.fy, k.cx, k.cy)
    };
    intrinsics.source = path.to_path_buf();
    intrinsics.validate()?;
    Ok(intrinsics)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn parse(text: &str) -> Result<CameraIntrinsics, TrainerError> {
        parse_intrinsics(text, Path::new("cam.txt"))
    }

    fn reason(result: Result<CameraIntrinsics, TrainerError>) -> String {
        match result {
            Err(TrainerError::Intrinsics { path, reason }) => {
                assert_eq!(path, Path::new("cam.txt"));
                reason
            }
            other => panic!("expected an intrinsics error, got {other:?}"),
        }
    }

    #[test]
    fn json_text_and_matrix_forms_agree() {
        let json = parse(r#"{"fx": 500, "fy": 510.5, "cx": 319.5, "cy": 239.5}"#).unwrap();
        let line = parse("# fx fy cx cy\n500 510.5 319.5 239.5\n").unwrap();
        let k = parse("500 0 319.5\n0 510.5 239.5\n0 0 1\n").unwrap();
        for c in [&json, &line, &k] {
            assert_relative_eq!(c.fx, 500.0);
            assert_relative_eq!(c.fy, 510.5);
            assert_relative_eq!(c.cx, 319.5);
            assert_relative_eq!(c.cy, 239.5);
        }
        assert_eq!(json.camera(640, 480).unwrap().width, 640);
    }

    #[test]
    fn the_stated_size_must_match_the_images() {
        let c = parse(r#"{"fx":1,"fy":1,"cx":0,"cy":0,"width":64,"height":48}"#).unwrap();
        assert!(c.camera(64, 48).is_ok());
        let r = match c.camera(128, 128) {
            Err(TrainerError::Intrinsics { reason, .. }) => reason,
            other => panic!("{other:?}"),
        };
        assert!(r.contains("64x48") && r.contains("128x128"), "{r}");
    }

    #[test]
    fn bad_values_name_the_value() {
        assert!(reason(parse("nan 500 1 1")).contains("non-finite"));
        assert!(reason(parse("-5 500 1 1")).contains("positive"));
        assert!(reason(parse(r#"{"fx": 0, "fy": 1, "cx": 0, "cy": 0}"#)).contains("fx=0"));
        assert!(reason(parse(r#"{"fx": 1, "cx": 0, "cy": 0}"#)).contains("fy"));
        assert!(reason(parse("1 2 3")).contains("fx fy cx cy"));
        assert!(reason(parse("")).contains("fx fy cx cy"));
        assert!(reason(parse("{ not json")).contains("JSON"));
        let c = CameraIntrinsics::new(f64::NAN, 1.0, 0.0, 0.0);
        assert!(c.camera(4, 4).is_err());
    }

    #[test]
    fn a_missing_file_is_an_io_error_naming_it() {
        match read_intrinsics(Path::new("/nonexistent/cam.json")) {
            Err(TrainerError::Io { path, .. }) => {
                assert_eq!(path, Path::new("/nonexistent/cam.json"))
            }
            other => panic!("{other:?}"),
        }
    }
}
