//! A user's frame from two files: a colour image and a depth image on the same pixel grid.
//!
//! - colour: 8-bit RGB, RGBA or grey (PNG or JPEG; alpha is dropped);
//! - depth: single-channel 16-bit PNG, `metres = raw / units_per_metre` (1000 for
//!   millimetres, the default; 5000 for TUM); `0` and `65535` mark invalid pixels;
//! - both images of one size, registered to each other (one camera describes both).
//!
//! A missing file is [`TrainerError::Io`], an undecodable image or the wrong pixel format
//! (8-bit or multi-channel depth, 16-bit colour) [`TrainerError::BadImage`], a depth image
//! without a valid pixel [`TrainerError::EmptyDepth`]; each names the file.
//! [`load_sequence_frame`] gives a dataset's frames the same errors.

use std::path::{Path, PathBuf};

use anchorreg_rgbd::loaders::image_io::{depth_to_metres, read_color, read_depth};
use anchorreg_rgbd::{RgbdError, RgbdFrame, Sequence};

use super::intrinsics::CameraIntrinsics;
use crate::TrainerError;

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

/// An image reader's error, with the file it names.
fn image_error(e: RgbdError, path: &Path) -> TrainerError {
    match e {
        RgbdError::Io { path, source } => TrainerError::Io { path, source },
        RgbdError::BadImage { path, reason } => TrainerError::BadImage { path, reason },
        RgbdError::SizeMismatch {
            path,
            expected,
            found,
        } => TrainerError::BadImage {
            path,
            reason: format!(
                "{}x{} pixels, the sequence's camera is {}x{}",
                found.0, found.1, expected.0, expected.1
            ),
        },
        other => TrainerError::BadImage {
            path: path.to_path_buf(),
            reason: other.to_string(),
        },
    }
}

/// Frame `k` (a position in the sequence, from 0) of a dataset opened by the rgbd
/// loaders, with this module's typed errors: [`TrainerError::FrameOutOfRange`],
/// [`TrainerError::Io`] and [`TrainerError::BadImage`] naming the file, and
/// [`TrainerError::EmptyDepth`] for depth without a valid pixel.
pub fn load_sequence_frame(sequence: &Sequence, k: usize) -> Result<RgbdFrame, TrainerError> {
    let Some(entry) = sequence.entries().get(k) else {
        return Err(TrainerError::FrameOutOfRange {
            index: k,
            len: sequence.len(),
            dataset: sequence.root().to_path_buf(),
        });
    };
    let frame = sequence
        .load(k)
        .map_err(|e| image_error(e, &entry.depth_path))?;
    if !frame.depth.iter().any(|&z| z > 0.0 && z.is_finite()) {
        return Err(TrainerError::EmptyDepth {
            path: entry.depth_path.clone(),
        });
    }
    Ok(frame)
}

/// Reads a frame: depth and colour, checked against each other and the intrinsics. The
/// frame has no pose, timestamp 0 and the colour file's stem as its name.
pub fn load_frame(
    files: &FrameFiles,
    intrinsics: &CameraIntrinsics,
    units_per_metre: f32,
) -> Result<RgbdFrame, TrainerError> {
    if !(units_per_metre.is_finite() && units_per_metre > 0.0) {
        return Err(TrainerError::Config {
            reason: format!("depth scale must be positive units per metre, got {units_per_metre}"),
        });
    }
    let depth = read_depth(&files.depth).map_err(|e| image_error(e, &files.depth))?;
    let color = read_color(&files.color).map_err(|e| image_error(e, &files.color))?;
    if (color.width, color.height) != (depth.width, depth.height) {
        return Err(TrainerError::BadImage {
            path: files.color.clone(),
            reason: format!(
                "colour is {}x{} but depth {} is {}x{}; both must be registered on one grid",
                color.width,
                color.height,
                files.depth.display(),
                depth.width,
                depth.height
            ),
        });
    }
    let camera = intrinsics.camera(depth.width, depth.height)?;
    let metres = depth_to_metres(&depth.data, 1.0 / units_per_metre);
    if !metres.iter().any(|&z| z > 0.0 && z.is_finite()) {
        return Err(TrainerError::EmptyDepth {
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
    use super::*;
    use anchorreg_rgbd::writer::{encode_color_png, encode_depth_png};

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
            Err(TrainerError::EmptyDepth { path }) => assert_eq!(path, empty.depth),
            other => panic!("{other:?}"),
        }
        // Colour given as depth: 8-bit RGB is not single-channel 16-bit.
        let swapped = FrameFiles::new(&empty.color, &empty.color);
        match load_frame(&swapped, &k, 1000.0) {
            Err(TrainerError::BadImage { path, reason }) => {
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
            Err(TrainerError::BadImage { path, .. }) if path == corrupt
        ));
        let missing = FrameFiles::new(dir.join("nope.png"), &empty.depth);
        assert!(matches!(
            load_frame(&missing, &k, 1000.0),
            Err(TrainerError::Io { path, .. }) if path == dir.join("nope.png")
        ));
        assert!(load_frame(&empty, &k, 0.0).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
