//! ScanNet scenes as exported by its SensReader:
//!
//! ```text
//! <scene>/color/N.jpg                      colour, 1296x968 in ScanNet
//! <scene>/depth/N.png                      uint16 millimetres, 640x480; 0 invalid
//! <scene>/pose/N.txt                       4x4 camera-to-world; all -inf where tracking failed
//! <scene>/intrinsic/intrinsic_color.txt    4x4, upper-left 3x3 is K of the colour camera
//! <scene>/intrinsic/intrinsic_depth.txt    4x4, K of the depth camera
//! ```
//!
//! Colour and depth have different sizes and intrinsics. The loaded frame lives on the
//! depth grid: colour is resampled there through both calibrations (depth pixel ray
//! `x = K_d^-1 [u v 1]^T`, colour coordinate `K_c x`, area filter since the colour image
//! is about twice as fine), which assumes the two cameras share the optical centre and
//! orientation. That is how ScanNet's exports are registered (their colour and depth
//! extrinsics are identity); a plain resize of 1296x968 to 640x480 would instead
//! misplace colour by several pixels wherever the principal points and focal ratios
//! differ from the size ratio.
//!
//! Frames whose pose is non-finite are dropped, as the reference implementations do.

use std::path::Path;

use super::text::{parse_intrinsics4, parse_pose};
use super::{ColorRegistration, FrameEntry, Sequence, dir_name, image_io, list_dir, read_text};
use crate::RgbdError;

/// Millimetres to metres (SensReader's depth shift of 1000).
pub const DEPTH_SCALE: f32 = 1e-3;

/// Parses `N.jpg` / `N.png` into `N`.
fn color_frame_number(name: &str) -> Option<u64> {
    let (stem, ext) = name.rsplit_once('.')?;
    if !matches!(ext, "jpg" | "jpeg" | "png") {
        return None;
    }
    if stem.is_empty() || !stem.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    stem.parse().ok()
}

/// Opens one exported ScanNet scene directory. Pose files and both intrinsics are read
/// now, images when loaded.
pub fn open(dir: &Path) -> Result<Sequence, RgbdError> {
    open_with(dir, true)
}

/// As [`open`]; with `read_poses` false no pose file is opened (training on unlabeled
/// video), every frame is kept and has no pose.
pub fn open_with(dir: &Path, read_poses: bool) -> Result<Sequence, RgbdError> {
    let color_dir = dir.join("color");
    let intrinsic_dir = dir.join("intrinsic");
    let color_k_path = intrinsic_dir.join("intrinsic_color.txt");
    let depth_k_path = intrinsic_dir.join("intrinsic_depth.txt");
    let color_k = parse_intrinsics4(&read_text(&color_k_path)?, &color_k_path)?;
    let depth_k = parse_intrinsics4(&read_text(&depth_k_path)?, &depth_k_path)?;

    let mut frames: Vec<(u64, String)> = list_dir(&color_dir)?
        .into_iter()
        .filter_map(|name| color_frame_number(&name).map(|n| (n, name)))
        .collect();
    frames.sort();
    if frames.is_empty() {
        return Err(RgbdError::EmptySequence {
            path: dir.to_path_buf(),
        });
    }
    // Colour and depth must come in pairs; a lone file is reported, not skipped.
    let depth_dir = dir.join("depth");
    let depth_ids: std::collections::BTreeSet<u64> = list_dir(&depth_dir)?
        .iter()
        .filter_map(|n| n.strip_suffix(".png").and_then(|s| s.parse().ok()))
        .collect();
    let color_ids: std::collections::BTreeSet<u64> = frames.iter().map(|f| f.0).collect();
    if let Some(id) = color_ids.symmetric_difference(&depth_ids).next() {
        let path = if color_ids.contains(id) {
            depth_dir.join(format!("{id}.png"))
        } else {
            color_dir.join(format!("{id}.jpg"))
        };
        return Err(RgbdError::Io {
            path,
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "required by the ScanNet layout",
            ),
        });
    }
    let scene = dir_name(dir);
    let mut entries = Vec::with_capacity(frames.len());
    for (number, color_name) in frames {
        let pose = if read_poses {
            let pose_path = dir.join("pose").join(format!("{number}.txt"));
            let Some(pose) = parse_pose(&read_text(&pose_path)?, &pose_path)? else {
                continue;
            };
            Some(pose)
        } else {
            None
        };
        entries.push(FrameEntry {
            frame_id: number,
            name: format!("{scene}/{number}"),
            color_path: color_dir.join(&color_name),
            depth_path: dir.join("depth").join(format!("{number}.png")),
            pose,
            timestamp: number as f64,
        });
    }
    let Some(first) = entries.first() else {
        return Err(RgbdError::EmptySequence {
            path: dir.to_path_buf(),
        });
    };
    let (dw, dh) = image_io::image_size(&first.depth_path)?;
    let (cw, ch) = image_io::image_size(&first.color_path)?;
    let depth_camera = depth_k.camera(dw, dh, &depth_k_path)?;
    let color_camera = color_k.camera(cw, ch, &color_k_path)?;
    Sequence::new(
        scene,
        dir.to_path_buf(),
        entries,
        depth_camera,
        DEPTH_SCALE,
        ColorRegistration::Resample { color_camera },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_names() {
        assert_eq!(color_frame_number("15.jpg"), Some(15));
        assert_eq!(color_frame_number("0.png"), Some(0));
        assert_eq!(color_frame_number("frame-1.jpg"), None);
        assert_eq!(color_frame_number(".jpg"), None);
        assert_eq!(color_frame_number("15.txt"), None);
    }
}
