//! Camera intrinsics files for frames given by the user.
//!
//! Three forms are read. JSON is told apart by its first non-blank character `{`:
//!
//! - JSON: `{"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5, "width": 640,
//!   "height": 480}`; `width` and `height` are optional;
//! - Open3D's `PinholeCameraIntrinsic` JSON (what `o3d.io.write_pinhole_camera_intrinsic`
//!   writes): `{"width": 640, "height": 480, "intrinsic_matrix": [fx, 0, 0, 0, fy, 0,
//!   cx, cy, 1]}`, the 3x3 `K` in column-major order (index 0 is fx, 4 fy, 6 cx, 7 cy).
//!   The other entries must be those of a pinhole `K`: zero skew (index 3), zeros at 1, 2
//!   and 5, and 1 at 8 (to within 1e-6);
//! - text: one line `fx fy cx cy` (further numbers, e.g. distortion, are ignored) or three
//!   lines of the 3x3 calibration matrix `K = [fx 0 cx; 0 fy cy; 0 0 1]` (the 3DMatch
//!   `camera-intrinsics.txt`); `#` starts a comment line.
//!
//! Where a file states the image size, the principal point must lie inside it
//! (`0 <= cx < width`, `0 <= cy < height`) and the images must have that size; the
//! principal point is checked the same way against the images' size when a camera is made.
//! Pixel centres sit at integer coordinates (the workspace's [`PinholeCamera`]
//! convention). NaN or infinite values, non-positive focal lengths, a zero size, skew and
//! malformed files are [`RgbdError::Intrinsics`] naming the file and the value.

use std::path::{Path, PathBuf};

use anchorreg_geometry::PinholeCamera;
use serde::{Deserialize, Serialize};

use crate::RgbdError;
use crate::loaders::text::parse_intrinsics_user;

/// How far the fixed entries of an Open3D `intrinsic_matrix` may stray from 0 and 1.
const MATRIX_TOLERANCE: f64 = 1e-6;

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

    fn error(&self, reason: impl Into<String>) -> RgbdError {
        RgbdError::Intrinsics {
            path: self.source.clone(),
            reason: reason.into(),
        }
    }

    /// Checks the principal point against a `width x height` image.
    fn check_principal_point(&self, width: u32, height: u32) -> Result<(), RgbdError> {
        let inside = |c: f64, n: u32| (0.0..f64::from(n)).contains(&c);
        if !inside(self.cx, width) || !inside(self.cy, height) {
            return Err(self.error(format!(
                "principal point (cx={}, cy={}) lies outside the {width}x{height} image \
                 (needs 0 <= cx < {width}, 0 <= cy < {height})",
                self.cx, self.cy
            )));
        }
        Ok(())
    }

    /// Checks the values: finite, positive focal lengths, a positive size where stated and
    /// the principal point inside it.
    pub fn validate(&self) -> Result<(), RgbdError> {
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
            let show = |v: Option<u32>| v.map_or_else(|| "unset".to_string(), |v| v.to_string());
            return Err(self.error(format!(
                "width and height must be positive, found width={} height={}",
                show(self.width),
                show(self.height)
            )));
        }
        if let (Some(width), Some(height)) = (self.width, self.height) {
            self.check_principal_point(width, height)?;
        }
        Ok(())
    }

    /// The size the file states, with `width x height` filling in what it leaves out.
    fn stated_size(&self, width: u32, height: u32) -> (u32, u32) {
        (self.width.unwrap_or(width), self.height.unwrap_or(height))
    }

    /// The camera of an image of `width x height` pixels; fails when the file states
    /// another size or the principal point lies outside the image.
    pub fn camera(&self, width: u32, height: u32) -> Result<PinholeCamera, RgbdError> {
        self.validate()?;
        let stated = self.stated_size(width, height);
        if stated != (width, height) {
            return Err(self.error(format!(
                "stated for {}x{} images, the images are {width}x{height}",
                stated.0, stated.1
            )));
        }
        self.check_principal_point(width, height)?;
        PinholeCamera::new(self.fx, self.fy, self.cx, self.cy, width, height)
            .map_err(|e| self.error(e.to_string()))
    }

    /// Checks the stated size against the image `image` of `width x height` pixels; the
    /// error names the intrinsics file, the image and both sizes.
    pub(crate) fn check_image_size(
        &self,
        image: &Path,
        width: u32,
        height: u32,
    ) -> Result<(), RgbdError> {
        let stated = self.stated_size(width, height);
        if stated != (width, height) {
            return Err(self.error(format!(
                "stated for {}x{} images, but {} is {width}x{height}",
                stated.0,
                stated.1,
                image.display()
            )));
        }
        Ok(())
    }
}

/// Every field any JSON form may have.
#[derive(Deserialize)]
struct JsonIntrinsics {
    fx: Option<f64>,
    fy: Option<f64>,
    cx: Option<f64>,
    cy: Option<f64>,
    width: Option<u32>,
    height: Option<u32>,
    intrinsic_matrix: Option<Vec<f64>>,
}

/// The JSON forms' description, for messages.
const JSON_FORMS: &str = "expected JSON {fx, fy, cx, cy[, width, height]} or Open3D's \
                          {width, height, intrinsic_matrix}";

/// fx, fy, cx, cy of an Open3D `intrinsic_matrix` (column-major 3x3 K).
fn from_open3d_matrix(k: &[f64]) -> Result<[f64; 4], String> {
    if k.len() != 9 {
        return Err(format!(
            "intrinsic_matrix has {} numbers; Open3D writes the 9 of a 3x3 K in \
             column-major order [fx, 0, 0, 0, fy, 0, cx, cy, 1]",
            k.len()
        ));
    }
    if let Some((i, v)) = k.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(format!("intrinsic_matrix[{i}] is {v}, not a finite number"));
    }
    let zero = |v: f64| v.abs() <= MATRIX_TOLERANCE;
    if !zero(k[3]) {
        return Err(format!(
            "intrinsic_matrix[3] (skew) is {}; only zero skew is supported",
            k[3]
        ));
    }
    for i in [1, 2, 5] {
        if !zero(k[i]) {
            let hint = if !zero(k[2]) && !zero(k[5]) && zero(k[6]) && zero(k[7]) {
                "; it looks row-major, but Open3D stores K column-major \
                 [fx, 0, 0, 0, fy, 0, cx, cy, 1]"
            } else {
                "; a pinhole K in column-major order is [fx, 0, 0, 0, fy, 0, cx, cy, 1]"
            };
            return Err(format!(
                "intrinsic_matrix[{i}] is {}, expected 0{hint}",
                k[i]
            ));
        }
    }
    if (k[8] - 1.0).abs() > MATRIX_TOLERANCE {
        return Err(format!("intrinsic_matrix[8] is {}, expected 1", k[8]));
    }
    Ok([k[0], k[4], k[6], k[7]])
}

/// The JSON forms: plain fields or Open3D's matrix, never both.
fn parse_json(text: &str) -> Result<CameraIntrinsics, String> {
    let raw: JsonIntrinsics =
        serde_json::from_str(text).map_err(|e| format!("{JSON_FORMS}: {e}"))?;
    let fields = [
        ("fx", raw.fx),
        ("fy", raw.fy),
        ("cx", raw.cx),
        ("cy", raw.cy),
    ];
    let [fx, fy, cx, cy] = match &raw.intrinsic_matrix {
        Some(k) => {
            if let Some((name, _)) = fields.iter().find(|(_, v)| v.is_some()) {
                return Err(format!(
                    "both `{name}` and `intrinsic_matrix` are given; give one form"
                ));
            }
            from_open3d_matrix(k)?
        }
        None => {
            let mut values = [0.0; 4];
            for (slot, (name, value)) in values.iter_mut().zip(fields) {
                *slot = value.ok_or_else(|| format!("`{name}` is missing; {JSON_FORMS}"))?;
            }
            values
        }
    };
    Ok(CameraIntrinsics {
        width: raw.width,
        height: raw.height,
        ..CameraIntrinsics::new(fx, fy, cx, cy)
    })
}

/// Reads an intrinsics file (JSON, Open3D JSON or text, see the module docs) and
/// validates it.
pub fn read_intrinsics(path: &Path) -> Result<CameraIntrinsics, RgbdError> {
    let bytes = std::fs::read(path).map_err(|source| RgbdError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let text = String::from_utf8(bytes).map_err(|e| RgbdError::Intrinsics {
        path: path.to_path_buf(),
        reason: format!("not UTF-8 text: {e}"),
    })?;
    parse_intrinsics(&text, path)
}

/// Parses the text of an intrinsics file; `path` names it in errors.
///
/// ```
/// use std::path::Path;
/// use anchorreg_rgbd::user::intrinsics::parse_intrinsics;
///
/// let json = r#"{"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}"#;
/// let camera = parse_intrinsics(json, Path::new("camera.json"))?.camera(640, 480)?;
/// assert_eq!(camera.fx, 525.0);
/// let k = "525 0 319.5\n0 525 239.5\n0 0 1\n"; // a 3x3 K reads the same
/// assert_eq!(parse_intrinsics(k, Path::new("K.txt"))?.camera(640, 480)?, camera);
/// // Open3D's PinholeCameraIntrinsic: K column-major.
/// let open3d = r#"{"width": 640, "height": 480,
///     "intrinsic_matrix": [525, 0, 0, 0, 525, 0, 319.5, 239.5, 1]}"#;
/// assert_eq!(parse_intrinsics(open3d, Path::new("o3d.json"))?.camera(640, 480)?, camera);
/// assert!(parse_intrinsics("nan 525 319.5 239.5", Path::new("bad.txt")).is_err());
/// # Ok::<(), anchorreg_rgbd::RgbdError>(())
/// ```
pub fn parse_intrinsics(text: &str, path: &Path) -> Result<CameraIntrinsics, RgbdError> {
    let bad = |reason: String| RgbdError::Intrinsics {
        path: path.to_path_buf(),
        reason,
    };
    let mut intrinsics = if text.trim_start().starts_with('{') {
        parse_json(text).map_err(bad)?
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

    fn parse(text: &str) -> Result<CameraIntrinsics, RgbdError> {
        parse_intrinsics(text, Path::new("cam.txt"))
    }

    fn reason<T: std::fmt::Debug>(result: Result<T, RgbdError>) -> String {
        match result {
            Err(RgbdError::Intrinsics { path, reason }) => {
                assert_eq!(path, Path::new("cam.txt"));
                reason
            }
            other => panic!("expected an intrinsics error, got {other:?}"),
        }
    }

    /// `K` as Open3D 0.18 writes it (`write_pinhole_camera_intrinsic`, jsoncpp's styled
    /// writer: tabs, `" : "`, keys sorted, one number a line).
    fn open3d_json(k: [&str; 9], width: u32, height: u32) -> String {
        let numbers = k.map(|v| format!("\t\t{v}")).join(",\n");
        format!(
            "{{\n\t\"height\" : {height},\n\t\"intrinsic_matrix\" : \n\t[\n{numbers}\n\t],\n\
             \t\"width\" : {width}\n}}"
        )
    }

    const PRIME_SENSE: [&str; 9] = [
        "525.0", "0.0", "0.0", "0.0", "525.0", "0.0", "319.5", "239.5", "1.0",
    ];

    #[test]
    fn json_text_and_matrix_forms_agree() {
        let json = parse(r#"{"fx": 500, "fy": 510.5, "cx": 319.5, "cy": 239.5}"#).unwrap();
        let line = parse("# fx fy cx cy\n500 510.5 319.5 239.5\n").unwrap();
        let k = parse("500 0 319.5\n0 510.5 239.5\n0 0 1\n").unwrap();
        let open3d = parse(&open3d_json(
            [
                "500.0", "0.0", "0.0", "0.0", "510.5", "0.0", "319.5", "239.5", "1.0",
            ],
            640,
            480,
        ))
        .unwrap();
        for c in [&json, &line, &k, &open3d] {
            assert_relative_eq!(c.fx, 500.0);
            assert_relative_eq!(c.fy, 510.5);
            assert_relative_eq!(c.cx, 319.5);
            assert_relative_eq!(c.cy, 239.5);
        }
        assert_eq!(json.camera(640, 480).unwrap().width, 640);
        assert_eq!((open3d.width, open3d.height), (Some(640), Some(480)));
    }

    #[test]
    fn open3d_json_as_open3d_writes_it() {
        let text = open3d_json(PRIME_SENSE, 640, 480);
        assert!(text.starts_with("{\n\t\"height\" : 480,\n\t\"intrinsic_matrix\" : \n\t[\n"));
        let c = parse(&text).unwrap();
        assert_eq!(
            (c.fx, c.fy, c.cx, c.cy, c.width, c.height),
            (525.0, 525.0, 319.5, 239.5, Some(640), Some(480))
        );
        let camera = c.camera(640, 480).unwrap();
        assert_eq!((camera.cx, camera.cy), (319.5, 239.5));
        // Integers, another key order and the compact layout read the same.
        let compact =
            r#"{"intrinsic_matrix":[525,0,0,0,525,0,319.5,239.5,1],"width":640,"height":480}"#;
        assert_eq!(parse(compact).unwrap(), c);
    }

    #[test]
    fn open3d_matrix_entries_are_checked() {
        let with = |i: usize, v: &'static str| {
            let mut k = PRIME_SENSE;
            k[i] = v;
            reason(parse(&open3d_json(k, 640, 480)))
        };
        let r = with(3, "2.5");
        assert!(r.contains("intrinsic_matrix[3]") && r.contains("skew") && r.contains("2.5"));
        let r = with(8, "2.0");
        assert!(
            r.contains("intrinsic_matrix[8] is 2") && r.contains("expected 1"),
            "{r}"
        );
        let r = with(1, "0.5");
        assert!(r.contains("intrinsic_matrix[1] is 0.5"), "{r}");
        // Tiny deviations pass ("loosely").
        assert!(
            parse(&open3d_json(
                [
                    "525.0",
                    "1e-9",
                    "0.0",
                    "0.0",
                    "525.0",
                    "0.0",
                    "319.5",
                    "239.5",
                    "1.0000000001"
                ],
                640,
                480
            ))
            .is_ok()
        );
        // K written row-major by mistake: cx, cy at 2 and 5.
        let row_major = r#"{"width":640,"height":480,
            "intrinsic_matrix":[525,0,319.5,0,525,239.5,0,0,1]}"#;
        let r = reason(parse(row_major));
        assert!(
            r.contains("intrinsic_matrix[2] is 319.5") && r.contains("row-major"),
            "{r}"
        );
        let r = reason(parse(r#"{"intrinsic_matrix": [525, 0, 0, 525]}"#));
        assert!(r.contains("has 4 numbers"), "{r}");
        let r = reason(parse(
            r#"{"fx": 525, "intrinsic_matrix": [525,0,0,0,525,0,319.5,239.5,1]}"#,
        ));
        assert!(r.contains("`fx`") && r.contains("intrinsic_matrix"), "{r}");
    }

    #[test]
    fn nan_zero_and_negative_focal_lengths_are_rejected() {
        assert!(reason(parse("nan 500 1 1")).contains("non-finite"));
        assert!(reason(parse("-5 500 1 1")).contains("positive"));
        assert!(reason(parse(r#"{"fx": 0, "fy": 1, "cx": 0, "cy": 0}"#)).contains("fx=0"));
        assert!(reason(parse(r#"{"fx": 1, "fy": -2, "cx": 0, "cy": 0}"#)).contains("fy=-2"));
        let mut k = PRIME_SENSE;
        k[4] = "0.0";
        assert!(reason(parse(&open3d_json(k, 640, 480))).contains("fy=0"));
        k[4] = "-525.0";
        assert!(reason(parse(&open3d_json(k, 640, 480))).contains("fy=-525"));
        // JSON has no NaN: Python's `NaN` is not JSON and says so.
        k[0] = "NaN";
        assert!(reason(parse(&open3d_json(k, 640, 480))).contains("JSON"));
        let r = CameraIntrinsics::new(f64::NAN, 1.0, 0.0, 0.0).validate();
        match r {
            Err(RgbdError::Intrinsics { reason, .. }) => assert!(reason.contains("fx is NaN")),
            other => panic!("{other:?}"),
        }
        assert!(
            CameraIntrinsics::new(f64::NAN, 1.0, 0.0, 0.0)
                .camera(4, 4)
                .is_err()
        );
        assert!(
            CameraIntrinsics::new(1.0, f64::INFINITY, 0.0, 0.0)
                .camera(4, 4)
                .is_err()
        );
    }

    #[test]
    fn malformed_files_say_what_is_expected() {
        assert!(reason(parse(r#"{"fx": 1, "cx": 0, "cy": 0}"#)).contains("fy"));
        assert!(reason(parse("1 2 3")).contains("fx fy cx cy"));
        assert!(reason(parse("")).contains("fx fy cx cy"));
        assert!(reason(parse("{ not json")).contains("JSON"));
        assert!(reason(parse(r#"{"fx":1,"fy":1,"cx":0,"cy":0,"width":-1}"#)).contains("JSON"));
        assert!(reason(parse(r#"{"fx":1,"fy":1,"cx":0,"cy":0,"width":0}"#)).contains("width=0"));
    }

    #[test]
    fn the_principal_point_lies_inside_the_image() {
        let r = reason(parse(
            r#"{"fx":500,"fy":500,"cx":640,"cy":239.5,"width":640,"height":480}"#,
        ));
        assert!(r.contains("cx=640") && r.contains("640x480"), "{r}");
        let r = reason(parse(&open3d_json(
            [
                "525.0", "0.0", "0.0", "0.0", "525.0", "0.0", "319.5", "-3.0", "1.0",
            ],
            640,
            480,
        )));
        assert!(r.contains("cy=-3"), "{r}");
        // Without a stated size the file is fine, but not a camera for a smaller image.
        let c = parse("500 500 319.5 239.5").unwrap();
        assert!(c.camera(640, 480).is_ok());
        assert!(c.camera(320, 240).is_ok()); // 319.5 < 320, 239.5 < 240
        let r = reason(c.camera(300, 240));
        assert!(r.contains("cx=319.5") && r.contains("300x240"), "{r}");
        assert!(parse(r#"{"fx":1,"fy":1,"cx":0,"cy":0,"width":1,"height":1}"#).is_ok());
    }

    #[test]
    fn the_stated_size_must_match_the_images() {
        let c = parse(r#"{"fx":1,"fy":1,"cx":0,"cy":0,"width":64,"height":48}"#).unwrap();
        assert!(c.camera(64, 48).is_ok());
        let r = reason(c.camera(128, 128));
        assert!(r.contains("64x48") && r.contains("128x128"), "{r}");
        let c = parse(&open3d_json(PRIME_SENSE, 640, 480)).unwrap();
        let r = reason(c.camera(320, 240));
        assert!(r.contains("640x480") && r.contains("320x240"), "{r}");
        let r = reason(
            c.check_image_size(Path::new("c.png"), 320, 240)
                .map(|()| c.clone()),
        );
        assert!(
            r.contains("640x480") && r.contains("c.png is 320x240"),
            "{r}"
        );
    }

    #[test]
    fn a_missing_file_is_an_io_error_naming_it() {
        match read_intrinsics(Path::new("/nonexistent/cam.json")) {
            Err(RgbdError::Io { path, .. }) => {
                assert_eq!(path, Path::new("/nonexistent/cam.json"))
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_file_reads_back() {
        let dir = std::env::temp_dir().join(format!("anchorreg-intr-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("o3d.json");
        std::fs::write(&path, open3d_json(PRIME_SENSE, 640, 480)).unwrap();
        let c = read_intrinsics(&path).unwrap();
        assert_eq!((c.fx, c.source.as_path()), (525.0, path.as_path()));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
