//! One coloured point cloud of a registered pair: the source frame's points mapped into
//! the target camera by `T_ij` (`x_target = T_ij x_source`), followed by the target
//! frame's own points, so a viewer shows how well the two overlap.
//!
//! The file is PLY 1.0, binary little-endian by default (ASCII on request), with one
//! `vertex` element of `float x, y, z` (metres, target camera: x right, y down, z
//! forward) and `uchar red, green, blue`, the layout Open3D, MeshLab and CloudCompare
//! read. Comments in the header give the number of source and target points, in that
//! order in the vertex list.

use std::fmt::Write as _;
use std::path::Path;

use anchorreg_geometry::Se3;
use anchorreg_rgbd::RgbdFrame;

use crate::RegisterError;
use anchorreg_rgbd::writer::write_atomic;

/// Settings of [`aligned_clouds`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlyOptions {
    /// Every `stride`-th pixel along each axis (1: every pixel).
    pub stride: usize,
    /// Depth beyond this (metres) is left out, where set.
    pub max_depth: Option<f32>,
    /// ASCII instead of binary little-endian.
    pub ascii: bool,
}

impl Default for PlyOptions {
    fn default() -> Self {
        Self {
            stride: 1,
            max_depth: None,
            ascii: false,
        }
    }
}

/// A coloured point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColoredPoint {
    /// Position, metres.
    pub position: [f32; 3],
    /// RGB colour.
    pub color: [u8; 3],
}

/// The valid pixels of `frame` back-projected into its camera and mapped by `pose`.
pub fn frame_points(frame: &RgbdFrame, pose: &Se3, options: &PlyOptions) -> Vec<ColoredPoint> {
    let (w, h) = (frame.width(), frame.height());
    let stride = options.stride.max(1);
    let max_depth = options.max_depth.unwrap_or(f32::INFINITY);
    let mut out = Vec::with_capacity(w.div_ceil(stride) * h.div_ceil(stride));
    for v in (0..h).step_by(stride) {
        for u in (0..w).step_by(stride) {
            let k = v * w + u;
            let z = frame.depth[k];
            if !(z.is_finite() && z > 0.0 && z <= max_depth) {
                continue;
            }
            let p = frame.camera.backproject(u as f64, v as f64, f64::from(z));
            let q = pose.transform_point(&p);
            out.push(ColoredPoint {
                position: [q.x as f32, q.y as f32, q.z as f32],
                color: [
                    frame.color[3 * k],
                    frame.color[3 * k + 1],
                    frame.color[3 * k + 2],
                ],
            });
        }
    }
    out
}

/// What [`aligned_clouds`] put in the file.
#[derive(Debug, Clone, PartialEq)]
pub struct PlyCloud {
    /// The file's bytes.
    pub bytes: Vec<u8>,
    /// Points of the source frame (first in the vertex list).
    pub source_points: usize,
    /// Points of the target frame (after the source's).
    pub target_points: usize,
}

/// The PLY bytes of both clouds in the target camera; `t_ij` maps source-camera points
/// into the target camera.
pub fn aligned_clouds(
    source: &RgbdFrame,
    target: &RgbdFrame,
    t_ij: &Se3,
    options: &PlyOptions,
) -> PlyCloud {
    let src = frame_points(source, t_ij, options);
    let dst = frame_points(target, &Se3::identity(), options);
    PlyCloud {
        bytes: encode(&src, &dst, options.ascii),
        source_points: src.len(),
        target_points: dst.len(),
    }
}

/// PLY bytes of the points of `source` then `target`.
fn encode(source: &[ColoredPoint], target: &[ColoredPoint], ascii: bool) -> Vec<u8> {
    let n = source.len() + target.len();
    let format = if ascii {
        "ascii"
    } else {
        "binary_little_endian"
    };
    let mut header = String::new();
    let _ = write!(
        header,
        "ply\nformat {format} 1.0\n\
         comment anchorreg: source points mapped into the target camera by T_ij, then target points\n\
         comment source_points {}\ncomment target_points {}\n\
         element vertex {n}\n\
         property float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\n\
         end_header\n",
        source.len(),
        target.len()
    );
    let mut bytes = header.into_bytes();
    let points = source.iter().chain(target);
    if ascii {
        let mut body = String::with_capacity(n * 40);
        for p in points {
            let [x, y, z] = p.position;
            let [r, g, b] = p.color;
            let _ = writeln!(body, "{x} {y} {z} {r} {g} {b}");
        }
        bytes.extend_from_slice(body.as_bytes());
    } else {
        bytes.reserve(n * 15);
        for p in points {
            for c in p.position {
                bytes.extend_from_slice(&c.to_le_bytes());
            }
            bytes.extend_from_slice(&p.color);
        }
    }
    bytes
}

/// Writes [`aligned_clouds`] to `path` atomically; returns the source and target point
/// counts.
pub fn write_aligned_clouds(
    path: &Path,
    source: &RgbdFrame,
    target: &RgbdFrame,
    t_ij: &Se3,
    options: &PlyOptions,
) -> Result<(usize, usize), RegisterError> {
    let cloud = aligned_clouds(source, target, t_ij, options);
    write_atomic(path, &cloud.bytes)?;
    Ok((cloud.source_points, cloud.target_points))
}

#[cfg(test)]
mod tests {
    use super::*;
    use anchorreg_geometry::{PinholeCamera, So3};
    use approx::assert_relative_eq;
    use nalgebra::Vector3;

    fn frame(depth: Vec<f32>) -> RgbdFrame {
        RgbdFrame {
            color: (0..12).map(|k| k as u8 * 10).collect(),
            depth,
            camera: PinholeCamera::new(2.0, 2.0, 0.5, 0.5, 2, 2).unwrap(),
            pose: None,
            timestamp: 0.0,
            name: "f".into(),
        }
    }

    fn header_end(bytes: &[u8]) -> usize {
        let marker = b"end_header\n";
        bytes
            .windows(marker.len())
            .position(|w| w == marker)
            .unwrap()
            + marker.len()
    }

    #[test]
    fn binary_vertices_are_the_mapped_points_then_the_target_points() {
        let source = frame(vec![1.0, 0.0, 2.0, 4.0]);
        let target = frame(vec![0.0, 0.0, 0.0, 3.0]);
        let t = Se3::new(
            So3::exp(&Vector3::new(0.0, 0.3, 0.0)),
            Vector3::new(0.1, -0.2, 0.5),
        );
        let cloud = aligned_clouds(&source, &target, &t, &PlyOptions::default());
        assert_eq!((cloud.source_points, cloud.target_points), (3, 1));
        let start = header_end(&cloud.bytes);
        let header = std::str::from_utf8(&cloud.bytes[..start]).unwrap();
        assert!(header.contains("element vertex 4\n"));
        assert_eq!(cloud.bytes.len() - start, 4 * 15);
        let f = |k: usize| {
            let b = &cloud.bytes[start + k..start + k + 4];
            f32::from_le_bytes([b[0], b[1], b[2], b[3]])
        };
        // Source pixel (0, 0) at 1 m, mapped by T.
        let p = source.camera.backproject(0.0, 0.0, 1.0);
        let q = t.transform_point(&p);
        assert_relative_eq!(f(0), q.x as f32, epsilon = 1e-6);
        assert_relative_eq!(f(4), q.y as f32, epsilon = 1e-6);
        assert_relative_eq!(f(8), q.z as f32, epsilon = 1e-6);
        assert_eq!(&cloud.bytes[start + 12..start + 15], &[0, 10, 20]);
        // The last vertex is target pixel (1, 1) at 3 m, unmoved, with its colour.
        let last = start + 3 * 15;
        assert_relative_eq!(f(3 * 15 + 8), 3.0);
        assert_eq!(&cloud.bytes[last + 12..last + 15], &[90, 100, 110]);
    }

    #[test]
    fn ascii_stride_and_range() {
        let source = frame(vec![1.0, 7.0, 2.0, 4.0]);
        let options = PlyOptions {
            stride: 1,
            max_depth: Some(5.0),
            ascii: true,
        };
        let cloud = aligned_clouds(&source, &source, &Se3::identity(), &options);
        assert_eq!((cloud.source_points, cloud.target_points), (3, 3));
        let text = String::from_utf8(cloud.bytes).unwrap();
        let body: Vec<&str> = text.split("end_header\n").nth(1).unwrap().lines().collect();
        assert_eq!(body.len(), 6);
        assert_eq!(body[0].split_whitespace().count(), 6);
        let strided = PlyOptions {
            stride: 2,
            ..PlyOptions::default()
        };
        assert_eq!(frame_points(&source, &Se3::identity(), &strided).len(), 1);
    }
}
