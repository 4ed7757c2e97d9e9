//! The 3DMatch RGB-D layout, shared by its 7-Scenes and SUN3D scenes:
//!
//! ```text
//! <scene>/camera-intrinsics.txt          3x3 K (here or in the sequence directory)
//! <scene>/seq-01/frame-000000.color.png  8-bit RGB (.png or .jpg)
//! <scene>/seq-01/frame-000000.depth.png  uint16 millimetres; 0 and 65535 invalid
//! <scene>/seq-01/frame-000000.pose.txt   4x4 camera-to-world, metres
//! ```
//!
//! Colour and depth are taken to be in register on one grid (as 3DMatch publishes them);
//! a frame whose colour size differs from its depth size is an error. Frames are ordered
//! by their number; frames whose pose has a non-finite entry are dropped.

use std::path::{Path, PathBuf};

use super::text::{parse_intrinsics3, parse_pose};
use super::{ColorRegistration, FrameEntry, Sequence, dir_name, image_io, list_dir, read_text};
use crate::RgbdError;

/// Millimetres to metres.
pub const DEPTH_SCALE: f32 = 1e-3;

/// The intrinsics file name.
pub const INTRINSICS_FILE: &str = "camera-intrinsics.txt";

/// Parses `frame-XXXXXX.color.png|jpg` into its number.
fn color_frame_number(name: &str) -> Option<u64> {
    let rest = name.strip_prefix("frame-")?;
    let digits = rest
        .strip_suffix(".color.png")
        .or_else(|| rest.strip_suffix(".color.jpg"))?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// The error for a file the layout requires but the directory lacks.
fn missing_file(path: PathBuf) -> RgbdError {
    RgbdError::Io {
        path,
        source: std::io::Error::new(
            std::io::ErrorKind::NotFound,
            "required by the 3DMatch layout",
        ),
    }
}

/// Finds `camera-intrinsics.txt` in `dir` or its parent (the scene directory).
fn find_intrinsics(dir: &Path) -> Result<PathBuf, RgbdError> {
    let here = dir.join(INTRINSICS_FILE);
    if here.is_file() {
        return Ok(here);
    }
    if let Some(parent) = dir.parent() {
        let up = parent.join(INTRINSICS_FILE);
        if up.is_file() {
            return Ok(up);
        }
    }
    Err(RgbdError::Io {
        path: here,
        source: std::io::Error::new(
            std::io::ErrorKind::NotFound,
            "no camera-intrinsics.txt in the sequence or scene directory",
        ),
    })
}

/// Opens one sequence directory (`seq-01`, or a flat directory such as the SUN3D sample)
/// holding `frame-XXXXXX.*` files. Pose files are read now; images when loaded.
pub fn open(dir: &Path) -> Result<Sequence, RgbdError> {
    open_with(dir, true)
}

/// As [`open`]; with `read_poses` false no pose file is opened (training on unlabeled
/// video), every frame is kept and has no pose.
pub fn open_with(dir: &Path, read_poses: bool) -> Result<Sequence, RgbdError> {
    let intrinsics_path = find_intrinsics(dir)?;
    let intrinsics = parse_intrinsics3(&read_text(&intrinsics_path)?, &intrinsics_path)?;

    let names: std::collections::HashSet<String> = list_dir(dir)?.into_iter().collect();
    let mut frames: Vec<(u64, String)> = names
        .iter()
        .filter_map(|name| color_frame_number(name).map(|n| (n, name.clone())))
        .collect();
    // A depth image without its colour image is reported, not skipped.
    for name in &names {
        if let Some(stem) = name.strip_suffix(".depth.png")
            && !names.contains(&format!("{stem}.color.png"))
            && !names.contains(&format!("{stem}.color.jpg"))
        {
            return Err(missing_file(dir.join(format!("{stem}.color.png"))));
        }
    }
    frames.sort();
    if frames.is_empty() {
        return Err(RgbdError::EmptySequence {
            path: dir.to_path_buf(),
        });
    }
    if let Some(pair) = frames.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(RgbdError::InvalidArgument {
            reason: format!(
                "frame {} has both {} and {} in {}",
                pair[0].0,
                pair[0].1,
                pair[1].1,
                dir.display()
            ),
        });
    }

    let mut entries = Vec::with_capacity(frames.len());
    for (number, color_name) in frames {
        let stem = color_name
            .split_once(".color.")
            .map(|(stem, _)| stem.to_string())
            .unwrap_or_else(|| format!("frame-{number:06}"));
        let depth_name = format!("{stem}.depth.png");
        if !names.contains(&depth_name) {
            return Err(missing_file(dir.join(depth_name)));
        }
        let pose = if read_poses {
            let pose_path = dir.join(format!("{stem}.pose.txt"));
            let Some(pose) = parse_pose(&read_text(&pose_path)?, &pose_path)? else {
                continue;
            };
            Some(pose)
        } else {
            None
        };
        entries.push(FrameEntry {
            frame_id: number,
            name: stem.clone(),
            color_path: dir.join(&color_name),
            depth_path: dir.join(depth_name),
            pose,
            timestamp: number as f64,
        });
    }
    let Some(first) = entries.first() else {
        return Err(RgbdError::EmptySequence {
            path: dir.to_path_buf(),
        });
    };
    let (width, height) = image_io::image_size(&first.depth_path)?;
    let camera = intrinsics.camera(width, height, &intrinsics_path)?;
    Sequence::new(
        dir_name(dir),
        dir.to_path_buf(),
        entries,
        camera,
        DEPTH_SCALE,
        ColorRegistration::SameGrid,
    )
}

/// Opens every `seq-*` directory of a 3DMatch scene, in name order. A scene directory
/// without `seq-*` subdirectories is opened as one sequence.
pub fn open_scene(scene_dir: &Path) -> Result<Vec<Sequence>, RgbdError> {
    open_scene_with(scene_dir, true)
}

/// As [`open_scene`], reading pose files only where `read_poses` ([`open_with`]).
pub fn open_scene_with(scene_dir: &Path, read_poses: bool) -> Result<Vec<Sequence>, RgbdError> {
    let mut seqs: Vec<String> = list_dir(scene_dir)?
        .into_iter()
        .filter(|n| n.starts_with("seq-") && scene_dir.join(n).is_dir())
        .collect();
    seqs.sort();
    if seqs.is_empty() {
        return Ok(vec![open_with(scene_dir, read_poses)?]);
    }
    let scene = dir_name(scene_dir);
    seqs.iter()
        .map(|s| {
            let mut seq = open_with(&scene_dir.join(s), read_poses)?;
            seq.rename(format!("{scene}/{s}"));
            Ok(seq)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_names() {
        assert_eq!(color_frame_number("frame-003160.color.png"), Some(3160));
        assert_eq!(color_frame_number("frame-000000.color.jpg"), Some(0));
        assert_eq!(color_frame_number("frame-000000.depth.png"), None);
        assert_eq!(color_frame_number("frame-.color.png"), None);
        assert_eq!(color_frame_number("frame-12a.color.png"), None);
        assert_eq!(color_frame_number("camera-intrinsics.txt"), None);
    }
}
