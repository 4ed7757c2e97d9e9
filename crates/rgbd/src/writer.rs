//! Writing RGB-D sequences in the 3DMatch/SUN3D layout, so that synthetic and real data
//! are read back through the same loader:
//!
//! ```text
//! <dir>/camera-intrinsics.txt          3x3 K
//! <dir>/frame-000000.color.png         8-bit RGB
//! <dir>/frame-000000.depth.png         uint16 millimetres, 0 = invalid
//! <dir>/frame-000000.pose.txt          4x4 camera-to-world, metres
//! ```
//!
//! plus the JSON manifest of a rendered set ([`RenderManifest`]). Every file is written
//! to a temporary file in its target directory and renamed into place, so a reader
//! never sees a partial file.

use std::io::Write;
use std::path::{Path, PathBuf};

use anchorreg_geometry::{PinholeCamera, Se3};
use image::ImageEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use serde::{Deserialize, Serialize};

use crate::render::SensorNoise;
use crate::{RgbdError, RgbdFrame};

/// Name of the intrinsics file of a sequence directory.
pub const INTRINSICS_FILE: &str = "camera-intrinsics.txt";

/// Name of the manifest of a rendered set.
pub const MANIFEST_FILE: &str = "manifest.json";

/// Writes `bytes` to `path` atomically: a temporary file `.<file name>.<pid>.tmp` in the
/// same directory (unique per target file and process, so writers of `a.json` and
/// `a.txt` never share one), then a rename over the target. On failure the temporary is
/// removed and the target is left as it was. The workspace's one `write_atomic`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RgbdError> {
    let io = |source| RgbdError::Io {
        path: path.to_path_buf(),
        source,
    };
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .ok_or_else(|| RgbdError::InvalidArgument {
            reason: format!("{} has no file name", path.display()),
        })?
        .to_string_lossy();
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.flush()?;
        drop(f);
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)
}

/// Metres to the layout's uint16 millimetres: `0` for invalid (non-positive or
/// non-finite) depth, saturating at 65534 mm (65535 reads as invalid).
pub fn depth_to_millimetres(z: f32) -> u16 {
    if !z.is_finite() || z <= 0.0 {
        0
    } else {
        (z * 1000.0).round().clamp(0.0, 65534.0) as u16
    }
}

fn check_size(path: &Path, len: usize, channels: usize, w: u32, h: u32) -> Result<(), RgbdError> {
    let expected = channels * w as usize * h as usize;
    if len != expected || w == 0 || h == 0 {
        return Err(RgbdError::InvalidArgument {
            reason: format!(
                "{}: {len} values for a {w}x{h} image with {channels} channel(s) (expected {expected})",
                path.display()
            ),
        });
    }
    Ok(())
}

/// PNG bytes of a row-major 8-bit RGB image (fast compression: the writer is on the
/// rendering's critical path). `path` only names the file in errors.
pub fn encode_color_png(
    path: &Path,
    rgb: &[u8],
    width: u32,
    height: u32,
) -> Result<Vec<u8>, RgbdError> {
    check_size(path, rgb.len(), 3, width, height)?;
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub)
        .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| RgbdError::Encode {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    Ok(out)
}

/// PNG bytes of a depth map in metres as 16-bit millimetres (see
/// [`depth_to_millimetres`]). `path` only names the file in errors.
pub fn encode_depth_png(
    path: &Path,
    depth: &[f32],
    width: u32,
    height: u32,
) -> Result<Vec<u8>, RgbdError> {
    check_size(path, depth.len(), 1, width, height)?;
    let mut bytes = Vec::with_capacity(2 * depth.len());
    for &z in depth {
        bytes.extend_from_slice(&depth_to_millimetres(z).to_ne_bytes());
    }
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub)
        .write_image(&bytes, width, height, image::ExtendedColorType::L16)
        .map_err(|e| RgbdError::Encode {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    Ok(out)
}

/// The 4x4 camera-to-world matrix as the layout writes it: four rows of four values.
pub fn pose_text(t_wc: &Se3) -> String {
    let m = t_wc.to_matrix4();
    let mut s = String::new();
    for r in 0..4 {
        let row: Vec<String> = (0..4).map(|c| format!("{:.9e}", m[(r, c)])).collect();
        s.push_str(&row.join("\t"));
        s.push('\n');
    }
    s
}

/// The 3x3 calibration matrix as the layout writes it.
pub fn intrinsics_text(camera: &PinholeCamera) -> String {
    let k = camera.k_matrix();
    let mut s = String::new();
    for r in 0..3 {
        let row: Vec<String> = (0..3).map(|c| format!("{:.9e}", k[(r, c)])).collect();
        s.push_str(&row.join("\t"));
        s.push('\n');
    }
    s
}

/// File stem of frame `index`: `frame-XXXXXX`.
pub fn frame_stem(index: usize) -> String {
    format!("frame-{index:06}")
}

/// A sequence directory being written.
#[derive(Debug, Clone)]
pub struct SequenceWriter {
    dir: PathBuf,
    camera: PinholeCamera,
}

impl SequenceWriter {
    /// Creates `dir` (and its parents) and writes its `camera-intrinsics.txt`.
    pub fn create(dir: &Path, camera: &PinholeCamera) -> Result<Self, RgbdError> {
        std::fs::create_dir_all(dir).map_err(|source| RgbdError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        write_atomic(
            &dir.join(INTRINSICS_FILE),
            intrinsics_text(camera).as_bytes(),
        )?;
        Ok(Self {
            dir: dir.to_path_buf(),
            camera: *camera,
        })
    }

    /// The sequence directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Writes frame `index`: colour, depth and pose. Fails when the frame has no pose,
    /// its camera differs from the sequence's, or its buffers have the wrong size.
    pub fn write_frame(&self, index: usize, frame: &RgbdFrame) -> Result<(), RgbdError> {
        let stem = frame_stem(index);
        let color_path = self.dir.join(format!("{stem}.color.png"));
        let depth_path = self.dir.join(format!("{stem}.depth.png"));
        let pose_path = self.dir.join(format!("{stem}.pose.txt"));
        let pose = frame
            .pose
            .as_ref()
            .ok_or_else(|| RgbdError::InvalidArgument {
                reason: format!(
                    "frame {} has no pose to write to {}",
                    frame.name,
                    pose_path.display()
                ),
            })?;
        if frame.camera != self.camera {
            return Err(RgbdError::InvalidArgument {
                reason: format!(
                    "frame {} has camera {:?}, the sequence in {} has {:?}",
                    frame.name,
                    frame.camera,
                    self.dir.display(),
                    self.camera
                ),
            });
        }
        let (w, h) = (frame.camera.width, frame.camera.height);
        let color = encode_color_png(&color_path, &frame.color, w, h)?;
        let depth = encode_depth_png(&depth_path, &frame.depth, w, h)?;
        write_atomic(&color_path, &color)?;
        write_atomic(&depth_path, &depth)?;
        write_atomic(&pose_path, pose_text(pose).as_bytes())
    }
}

/// One scene of a rendered set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneEntry {
    /// Directory name under the output directory (`scene-XXXX`).
    pub name: String,
    /// The sequence seed (scene, trajectory, lighting and noise derive from it).
    pub seed: u64,
    /// Number of frames written.
    pub frames: usize,
}

/// The manifest of a rendered set, written as `manifest.json` in the output directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RenderManifest {
    /// The generator and its version.
    pub generator: String,
    /// The seed every scene seed derives from.
    pub seed: u64,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Intrinsics of every frame.
    pub camera: PinholeCamera,
    /// The sensor model of every frame.
    pub noise: SensorNoise,
    /// Valid depth range `[min, max]`, metres.
    pub depth_range: [f32; 2],
    /// Frames per second of the trajectories.
    pub fps: f64,
    /// The photo folder textures were cropped from, if any.
    pub textures: Option<String>,
    /// The scenes.
    pub scenes: Vec<SceneEntry>,
}

impl RenderManifest {
    /// Writes the manifest as pretty JSON to `dir/manifest.json`, atomically.
    pub fn write(&self, dir: &Path) -> Result<PathBuf, RgbdError> {
        let path = dir.join(MANIFEST_FILE);
        let json = serde_json::to_string_pretty(self).map_err(|e| RgbdError::Encode {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        write_atomic(&path, json.as_bytes())?;
        Ok(path)
    }

    /// Reads `dir/manifest.json`.
    pub fn read(dir: &Path) -> Result<Self, RgbdError> {
        let path = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| RgbdError::Io {
            path: path.clone(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|e| RgbdError::Parse {
            path,
            line: e.line(),
            reason: e.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn millimetre_conversion() {
        assert_eq!(depth_to_millimetres(1.2344), 1234);
        assert_eq!(depth_to_millimetres(0.0), 0);
        assert_eq!(depth_to_millimetres(-1.0), 0);
        assert_eq!(depth_to_millimetres(f32::NAN), 0);
        assert_eq!(depth_to_millimetres(1.0e6), 65534);
    }

    #[test]
    fn texts_parse_back() {
        let cam = PinholeCamera::new(210.0, 280.0, 127.5, 127.5, 256, 256).unwrap();
        let k: Vec<f64> = intrinsics_text(&cam)
            .split_whitespace()
            .map(|v| v.parse().unwrap())
            .collect();
        assert_eq!(k, vec![210.0, 0.0, 127.5, 0.0, 280.0, 127.5, 0.0, 0.0, 1.0]);
        let pose = crate::render::trajectory::look_at(
            &nalgebra::Vector3::new(1.0, 2.0, 1.5),
            &nalgebra::Vector3::new(3.0, 1.0, 0.7),
            0.05,
        )
        .unwrap();
        let text = pose_text(&pose);
        assert_eq!(text.lines().count(), 4);
        let m: Vec<f64> = text
            .split_whitespace()
            .map(|v| v.parse().unwrap())
            .collect();
        let m4 = nalgebra::Matrix4::from_row_slice(&m);
        assert_relative_eq!(m4, pose.to_matrix4(), epsilon = 1e-8);
    }

    #[test]
    fn bad_buffers_are_rejected() {
        let p = Path::new("x.png");
        assert!(encode_color_png(p, &[0; 11], 2, 2).is_err());
        assert!(encode_depth_png(p, &[0.0; 3], 2, 2).is_err());
        assert!(encode_depth_png(p, &[], 0, 0).is_err());
    }

    #[test]
    fn write_atomic_replaces_and_leaves_no_temporary_file() {
        let dir =
            std::env::temp_dir().join(format!("anchorreg-write-atomic-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        // Two targets of one stem get temporaries of their own (not `a.tmp` for both).
        write_atomic(&dir.join("a.json"), b"one").unwrap();
        write_atomic(&dir.join("a.txt"), b"two").unwrap();
        write_atomic(&dir.join("a.json"), b"three").unwrap();
        assert_eq!(std::fs::read(dir.join("a.json")).unwrap(), b"three");
        assert_eq!(std::fs::read(dir.join("a.txt")).unwrap(), b"two");
        // A failed rename (the target is a non-empty directory) removes the temporary.
        std::fs::create_dir_all(dir.join("busy").join("inside")).unwrap();
        match write_atomic(&dir.join("busy"), b"x") {
            Err(RgbdError::Io { path, .. }) => assert_eq!(path, dir.join("busy")),
            other => panic!("{other:?}"),
        }
        let mut names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, ["a.json", "a.txt", "busy"]);
        assert!(write_atomic(&dir.join("missing").join("f"), b"x").is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
