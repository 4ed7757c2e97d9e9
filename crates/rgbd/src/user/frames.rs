//! A user's frame from two files: a colour image and a depth image on the same pixel grid.
//!
//! - colour: 8-bit RGB, RGBA or grey (PNG or JPEG; alpha is dropped);
//! - depth: single-channel 16-bit PNG, `metres = raw / units_per_metre` (1000 for
//!   millimetres, the default; 5000 for TUM); `0` and `65535` mark invalid pixels;
//! - both images of one size, registered to each other (one camera describes both), and
//!   of the size the intrinsics file states, where it states one.
//!
//! A missing file is [`RgbdError::Io`], an undecodable image or the wrong pixel format
//! (8-bit or multi-channel depth, 16-bit colour) or colour and depth of different sizes
//! [`RgbdError::BadImage`], images of another size than the intrinsics state
//! [`RgbdError::Intrinsics`], a depth image without a valid pixel
//! [`RgbdError::EmptyDepth`]; each names the file. [`load_sequence_frame`] gives a
//! dataset's frames the same errors, plus [`RgbdError::FrameOutOfRange`], the
//! [`RgbdError::SizeMismatch`] of a frame that differs from its sequence's camera, and the
//! [`RgbdError::Intrinsics`] of a principal point outside the images
//! ([`check_sequence_camera`]).

use std::path::PathBuf;

use super::intrinsics::CameraIntrinsics;
use crate::loaders::image_io::{depth_to_metres, read_color, read_depth};
use crate::{RgbdError, RgbdFrame, Sequence};

/// Raw depth units per metre of a depth PNG unless told otherwise (millimetres).
pub const DEFAULT_DEPTH_UNITS_PER_METRE: f32 = 1000.0;

/// The two files of one frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameFiles {
    /// The colour image.
    pub color: PathBuf,
    /// The 16-bit depth PNG.
    pub depth: PathBuf,
}

impl FrameFiles {
    /// A colour and a depth file.
    pub fn new(color: impl Into<PathBuf>, depth: impl Into<PathBuf>) -> Self {
        Self {
            color: color.into(),
            depth: depth.into(),
        }
    }
}

/// Whether any depth value is valid (positive and finite).
fn has_valid_depth(depth: &[f32]) -> bool {
    depth.iter().any(|&z| z > 0.0 && z.is_finite())
}

/// Frame `k` (a position in the sequence, from 0) of a dataset opened by the loaders,
/// with this module's typed errors: [`RgbdError::FrameOutOfRange`] naming the dataset,
/// [`RgbdError::Io`], [`RgbdError::BadImage`] and [`RgbdError::SizeMismatch`] naming the
/// file, and [`RgbdError::EmptyDepth`] for depth without a valid pixel.
pub fn load_sequence_frame(sequence: &Sequence, k: usize) -> Result<RgbdFrame, RgbdError> {
    let Some(entry) = sequence.entries().get(k) else {
        return Err(RgbdError::FrameOutOfRange {
            index: k,
            len: sequence.len(),
            dataset: sequence.root().to_path_buf(),
        });
    };
    check_sequence_camera(sequence)?;
    let frame = sequence.load(k)?;
    if !has_valid_depth(&frame.depth) {
        return Err(RgbdError::EmptyDepth {
            path: entry.depth_path.clone(),
        });
    }
    Ok(frame)
}

/// The intrinsics file a dataset's camera was most likely read from, for messages: the
/// 3DMatch `camera-intrinsics.txt` of the sequence or its scene, ScanNet's
/// `intrinsic/intrinsic_depth.txt`; else the dataset directory itself.
fn intrinsics_file(sequence: &Sequence) -> PathBuf {
    let root = sequence.root();
    let mut candidates = vec![root.join(crate::writer::INTRINSICS_FILE)];
    if let Some(parent) = root.parent() {
        candidates.push(parent.join(crate::writer::INTRINSICS_FILE));
    }
    candidates.push(root.join("intrinsic").join("intrinsic_depth.txt"));
    candidates
        .into_iter()
        .find(|p| p.is_file())
        .unwrap_or_else(|| root.to_path_buf())
}

/// Checks a dataset's camera as [`load_frame`] checks a user's: the principal point must
/// lie inside the images (`0 <= cx < width`, `0 <= cy < height`); the loaders already
/// refuse non-finite values and non-positive focal lengths. The error is
/// [`RgbdError::Intrinsics`] naming the intrinsics file (or the dataset) and the values.
pub fn check_sequence_camera(sequence: &Sequence) -> Result<(), RgbdError> {
    let c = sequence.camera();
    let inside = |v: f64, n: u32| (0.0..f64::from(n)).contains(&v);
    if inside(c.cx, c.width) && inside(c.cy, c.height) {
        return Ok(());
    }
    Err(RgbdError::Intrinsics {
        path: intrinsics_file(sequence),
        reason: format!(
            "principal point (cx={}, cy={}) lies outside the {}x{} images of {} (needs \
             0 <= cx < {}, 0 <= cy < {})",
            c.cx,
            c.cy,
            c.width,
            c.height,
            sequence.root().display(),
            c.width,
            c.height
        ),
    })
}

/// The size error of two images of one frame that differ.
fn grid_mismatch(files: &FrameFiles, color: (u32, u32), depth: (u32, u32)) -> RgbdError {
    RgbdError::BadImage {
        path: files.color.clone(),
        reason: format!(
            "colour is {}x{} but depth {} is {}x{}; both must be registered on one grid",
            color.0,
            color.1,
            files.depth.display(),
            depth.0,
            depth.1
        ),
    }
}

/// Reads a frame: colour and depth, checked against each other and the intrinsics (a
/// size the intrinsics file states must be the colour image's, and the principal point
/// must lie inside the image). The frame has no pose, timestamp 0 and the colour file's
/// stem as its name.
pub fn load_frame(
    files: &FrameFiles,
    intrinsics: &CameraIntrinsics,
    units_per_metre: f32,
) -> Result<RgbdFrame, RgbdError> {
    if !(units_per_metre.is_finite() && units_per_metre > 0.0) {
        return Err(RgbdError::InvalidArgument {
            reason: format!("depth scale must be positive units per metre, got {units_per_metre}"),
        });
    }
    intrinsics.validate()?;
    let color = read_color(&files.color)?;
    intrinsics.check_image_size(&files.color, color.width, color.height)?;
    let depth = read_depth(&files.depth)?;
    if (color.width, color.height) != (depth.width, depth.height) {
        return Err(grid_mismatch(
            files,
            (color.width, color.height),
            (depth.width, depth.height),
        ));
    }
    let camera = intrinsics.camera(depth.width, depth.height)?;
    let metres = depth_to_metres(&depth.data, 1.0 / units_per_metre);
    if !has_valid_depth(&metres) {
        return Err(RgbdError::EmptyDepth {
            path: files.depth.clone(),
        });
    }
    let name = files
        .color
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| files.color.display().to_string());
    Ok(RgbdFrame {
        color: color.data,
        depth: metres,
        camera,
        pose: None,
        timestamp: 0.0,
        name,
    })
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::loaders::threedmatch;
    use crate::samples::{SUN3D_OFFICE_FRAGMENT, sample_dir};
    use crate::user::intrinsics::parse_intrinsics;
    use crate::writer::{encode_color_png, encode_depth_png};

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("anchorreg-frames-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn write_pair(dir: &Path, depth: &[f32], w: u32, h: u32) -> FrameFiles {
        let files = FrameFiles::new(dir.join("c.png"), dir.join("d.png"));
        let rgb = vec![100u8; 3 * (w * h) as usize];
        std::fs::write(
            &files.color,
            encode_color_png(&files.color, &rgb, w, h).unwrap(),
        )
        .unwrap();
        std::fs::write(
            &files.depth,
            encode_depth_png(&files.depth, depth, w, h).unwrap(),
        )
        .unwrap();
        files
    }

    #[test]
    fn a_frame_reads_back_in_metres() {
        let dir = scratch("ok");
        let files = write_pair(&dir, &[1.0, 0.0, 2.5, 0.25], 2, 2);
        let k = CameraIntrinsics::new(2.0, 2.0, 0.5, 0.5);
        let frame = load_frame(&files, &k, 1000.0).unwrap();
        assert_eq!(frame.depth, vec![1.0, 0.0, 2.5, 0.25]);
        assert_eq!(frame.name, "c");
        // TUM-style scale: the same raw millimetres read as a fifth.
        let frame = load_frame(&files, &k, 5000.0).unwrap();
        approx::assert_relative_eq!(frame.depth[0], 0.2);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_inputs_name_the_file() {
        let dir = scratch("bad");
        let k = CameraIntrinsics::new(2.0, 2.0, 0.5, 0.5);
        let empty = write_pair(&dir, &[0.0; 4], 2, 2);
        match load_frame(&empty, &k, 1000.0) {
            Err(RgbdError::EmptyDepth { path }) => assert_eq!(path, empty.depth),
            other => panic!("{other:?}"),
        }
        // Colour given as depth: 8-bit RGB is not single-channel 16-bit.
        let swapped = FrameFiles::new(&empty.color, &empty.color);
        match load_frame(&swapped, &k, 1000.0) {
            Err(RgbdError::BadImage { path, reason }) => {
                assert_eq!(path, empty.color);
                assert!(reason.contains("16-bit"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        let corrupt = dir.join("corrupt.png");
        std::fs::write(&corrupt, b"\x89PNG\r\n\x1a\nnot really").unwrap();
        let files = FrameFiles::new(&empty.color, &corrupt);
        assert!(matches!(
            load_frame(&files, &k, 1000.0),
            Err(RgbdError::BadImage { path, .. }) if path == corrupt
        ));
        let missing = FrameFiles::new(dir.join("nope.png"), &empty.depth);
        assert!(matches!(
            load_frame(&missing, &k, 1000.0),
            Err(RgbdError::Io { path, .. }) if path == dir.join("nope.png")
        ));
        assert!(matches!(
            load_frame(&empty, &k, 0.0),
            Err(RgbdError::InvalidArgument { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn colour_and_depth_share_one_grid() {
        let dir = scratch("grid");
        let files = write_pair(&dir, &[1.0; 4], 2, 2);
        let small = dir.join("small.png");
        std::fs::write(&small, encode_depth_png(&small, &[1.0; 2], 2, 1).unwrap()).unwrap();
        let k = CameraIntrinsics::new(2.0, 2.0, 0.5, 0.5);
        match load_frame(&FrameFiles::new(&files.color, &small), &k, 1000.0) {
            Err(RgbdError::BadImage { path, reason }) => {
                assert_eq!(path, files.color);
                assert!(reason.contains("2x2") && reason.contains("2x1"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn images_of_another_size_than_the_intrinsics_state_name_both() {
        let dir = scratch("size");
        let files = write_pair(&dir, &[1.0; 4], 2, 2);
        let stated = Path::new("cam.json");
        let k = parse_intrinsics(
            r#"{"fx": 2, "fy": 2, "cx": 0.5, "cy": 0.5, "width": 4, "height": 3}"#,
            stated,
        )
        .unwrap();
        match load_frame(&files, &k, 1000.0) {
            Err(RgbdError::Intrinsics { path, reason }) => {
                assert_eq!(path, stated);
                assert!(reason.contains("4x3") && reason.contains("2x2"), "{reason}");
                assert!(reason.contains("c.png"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        // A principal point outside the 2x2 images, with no size stated.
        let outside = CameraIntrinsics::new(2.0, 2.0, 2.5, 0.5);
        match load_frame(&files, &outside, 1000.0) {
            Err(RgbdError::Intrinsics { reason, .. }) => {
                assert!(
                    reason.contains("cx=2.5") && reason.contains("2x2"),
                    "{reason}"
                );
            }
            other => panic!("{other:?}"),
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_sequence_frame_and_its_errors() {
        let seq = threedmatch::open(&sample_dir(SUN3D_OFFICE_FRAGMENT)).unwrap();
        let frame = load_sequence_frame(&seq, 0).unwrap();
        assert_eq!(frame.name, "frame-003160");
        match load_sequence_frame(&seq, seq.len()) {
            Err(RgbdError::FrameOutOfRange {
                index,
                len,
                dataset,
            }) => {
                assert_eq!((index, len), (seq.len(), seq.len()));
                assert_eq!(dataset, seq.root());
            }
            other => panic!("{other:?}"),
        }
    }
}
