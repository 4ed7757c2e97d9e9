//! A clip prepared for the network: images as tensors and the back-projected points of
//! every pixel on the 1/2- and 1/4-resolution grids.

use anchorreg_geometry::{PinholeCamera, Se3};
use anchorreg_rgbd::preprocess::{PreprocessConfig, preprocess, resize_camera};
use anchorreg_rgbd::{Clip, RgbdFrame};
use rayon::prelude::*;
use tch::{Device, Kind, Tensor};

use crate::RegisterError;

/// The points of one frame on one grid: row-major, one per pixel, camera coordinates.
#[derive(Debug, Clone)]
pub struct PointGrid {
    /// Grid width.
    pub width: usize,
    /// Grid height.
    pub height: usize,
    /// The camera of the grid.
    pub camera: PinholeCamera,
    /// The 3D point of each pixel (zeros where invalid).
    pub points: Vec<[f64; 3]>,
    /// Whether each pixel has valid depth.
    pub valid: Vec<bool>,
}

impl PointGrid {
    /// Samples `frame`'s depth at the pixel centres of a `width x height` grid covering
    /// the same image (nearest neighbour) and back-projects with the grid's camera.
    fn from_frame(frame: &RgbdFrame, width: usize, height: usize) -> Result<Self, RegisterError> {
        let camera = resize_camera(&frame.camera, width as u32, height as u32)?;
        let (sx, sy) = (
            frame.width() as f64 / width as f64,
            frame.height() as f64 / height as f64,
        );
        let mut points = vec![[0.0; 3]; width * height];
        let mut valid = vec![false; width * height];
        for v in 0..height {
            for u in 0..width {
                let su = (((u as f64 + 0.5) * sx - 0.5).round() as usize).min(frame.width() - 1);
                let sv = (((v as f64 + 0.5) * sy - 0.5).round() as usize).min(frame.height() - 1);
                let z = f64::from(frame.depth_at(su, sv));
                if z > 0.0 && z.is_finite() {
                    let p = camera.backproject(u as f64, v as f64, z);
                    points[v * width + u] = [p.x, p.y, p.z];
                    valid[v * width + u] = true;
                }
            }
        }
        Ok(Self {
            width,
            height,
            camera,
            points,
            valid,
        })
    }

    /// Fraction of valid pixels.
    pub fn valid_fraction(&self) -> f64 {
        self.valid.iter().filter(|v| **v).count() as f64 / self.valid.len().max(1) as f64
    }
}

/// A clip ready for the pipeline.
#[derive(Debug)]
pub struct PreparedClip {
    /// `[V, 3, S, S]` float RGB in `[0, 1]`.
    pub images: Tensor,
    /// `[V, 3, S/2, S/2]` float points of the 1/2-resolution grid.
    pub half_points: Tensor,
    /// `[V, S/2, S/2]` bool validity of `half_points`.
    pub half_valid: Tensor,
    /// Per frame, the 1/2-resolution grid (the pixel-level matching works here).
    pub half: Vec<PointGrid>,
    /// Per frame, the 1/4-resolution grid (the coarse anchor matching works here).
    pub quarter: Vec<PointGrid>,
    /// Ground-truth camera-to-world poses, where every frame has one (evaluation only).
    pub gt_poses: Option<Vec<Se3>>,
}

impl PreparedClip {
    /// Number of views.
    pub fn views(&self) -> usize {
        self.half.len()
    }

    /// Centre-crops and resizes every frame to `size x size`, drops depth outside
    /// `(0, max_depth]`, and builds the point grids.
    pub fn new(
        clip: &Clip,
        size: u32,
        max_depth: f32,
        device: Device,
    ) -> Result<Self, RegisterError> {
        let frames: Vec<&RgbdFrame> = clip.frames.iter().collect();
        Self::from_frames(&frames, size, max_depth, device)
    }

    /// As [`Self::new`], over borrowed frames (no copy of the images).
    pub fn from_frames(
        frames: &[&RgbdFrame],
        size: u32,
        max_depth: f32,
        device: Device,
    ) -> Result<Self, RegisterError> {
        if frames.len() < 2 {
            return Err(RegisterError::Data {
                reason: format!("a clip needs at least 2 frames, got {}", frames.len()),
            });
        }
        Self::build(frames, size, max_depth, device)
    }

    /// One frame prepared on its own, to be [`Self::join`]ed with others later (a
    /// sequence prepares each frame once for the pairs it is part of).
    pub fn single(
        frame: &RgbdFrame,
        size: u32,
        max_depth: f32,
        device: Device,
    ) -> Result<Self, RegisterError> {
        Self::build(&[frame], size, max_depth, device)
    }

    /// The clip of the frames of `parts`, in order: exactly what [`Self::from_frames`]
    /// builds from their frames (preparation is per frame).
    pub fn join(parts: &[&PreparedClip]) -> Self {
        let cat = |pick: fn(&PreparedClip) -> &Tensor| {
            Tensor::cat(&parts.iter().map(|p| pick(p)).collect::<Vec<_>>(), 0)
        };
        Self {
            images: cat(|p| &p.images),
            half_points: cat(|p| &p.half_points),
            half_valid: cat(|p| &p.half_valid),
            half: parts.iter().flat_map(|p| p.half.iter().cloned()).collect(),
            quarter: parts
                .iter()
                .flat_map(|p| p.quarter.iter().cloned())
                .collect(),
            gt_poses: parts
                .iter()
                .map(|p| p.gt_poses.clone())
                .collect::<Option<Vec<_>>>()
                .map(|lists| lists.concat()),
        }
    }

    fn build(
        frames: &[&RgbdFrame],
        size: u32,
        max_depth: f32,
        device: Device,
    ) -> Result<Self, RegisterError> {
        if size < 16 || !size.is_multiple_of(4) {
            return Err(RegisterError::Config {
                reason: format!("image size {size} must be a multiple of 4, at least 16"),
            });
        }
        let config = PreprocessConfig::new(size).with_depth_range(1e-3, max_depth);
        let s = size as usize;
        // Each frame's crop, resize and point grids on its own core (a pair: both at once).
        let per_frame = frames
            .par_iter()
            .map(|frame| {
                let f = preprocess(frame, &config).map_err(|e| RegisterError::Data {
                    reason: format!("frame {}: {e}", frame.name),
                })?;
                let chw: Vec<f32> = (0..3)
                    .flat_map(|c| {
                        f.color
                            .iter()
                            .skip(c)
                            .step_by(3)
                            .map(|v| f32::from(*v) / 255.0)
                            .collect::<Vec<_>>()
                    })
                    .collect();
                let half = PointGrid::from_frame(&f, s / 2, s / 2)?;
                let quarter = PointGrid::from_frame(&f, s / 4, s / 4)?;
                Ok((chw, half, quarter))
            })
            .collect::<Result<Vec<_>, RegisterError>>()?;
        let mut images = Vec::with_capacity(frames.len());
        let (mut half, mut quarter) = (Vec::new(), Vec::new());
        for (chw, h, q) in per_frame {
            images.push(Tensor::from_slice(&chw).view([3, s as i64, s as i64]));
            half.push(h);
            quarter.push(q);
        }
        let hw = (s / 2) as i64;
        let half_points = Tensor::stack(
            &half
                .iter()
                .map(|g| {
                    let flat: Vec<f32> =
                        g.points.iter().flat_map(|p| p.map(|c| c as f32)).collect();
                    Tensor::from_slice(&flat)
                        .view([hw, hw, 3])
                        .permute([2, 0, 1])
                })
                .collect::<Vec<_>>(),
            0,
        );
        let half_valid = Tensor::stack(
            &half
                .iter()
                .map(|g| Tensor::from_slice(&g.valid).view([hw, hw]))
                .collect::<Vec<_>>(),
            0,
        );
        let gt_poses = frames.iter().map(|f| f.pose).collect::<Option<Vec<_>>>();
        Ok(Self {
            images: Tensor::stack(&images, 0)
                .to_kind(Kind::Float)
                .to_device(device),
            half_points: half_points.to_kind(Kind::Float).to_device(device),
            half_valid: half_valid.to_device(device),
            half,
            quarter,
            gt_poses,
        })
    }
}
