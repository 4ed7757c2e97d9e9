//! Preparing frames for the network: crop and resize with consistent intrinsics, depth
//! range limits and ImageNet normalisation; also the separable resampler that the
//! ScanNet loader uses to bring colour onto the depth grid.
//!
//! Pixel centres sit at integer coordinates (pixel `u` covers `[u - 0.5, u + 0.5)`), as in
//! [`PinholeCamera`]. A resampling is described per axis by an affine map from an output
//! pixel centre `d` to a source coordinate `s = scale * d + offset`:
//! - resizing `n` pixels to `m` uses `scale = n / m`, `offset = scale / 2 - 1/2`, and the
//!   intrinsics become `f' = f / scale`, `c' = (c + 1/2) / scale - 1/2`;
//! - cropping at `x0` shifts `c' = c - x0`.
//!
//! Colour is filtered ([`ColorFilter::Area`]: box average over the output pixel's
//! footprint, which does not alias when shrinking; [`ColorFilter::Bilinear`]: the two
//! nearest source pixels). Depth is always resampled by nearest neighbour, because
//! averaging depths across an occlusion edge invents surfaces that are in neither image.

use anchorreg_geometry::PinholeCamera;

use crate::{RgbdError, RgbdFrame};

/// ImageNet channel means (RGB) for inputs in `[0, 1]`.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// How colour is resampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum ColorFilter {
    /// Bilinear interpolation of the two nearest source pixels per axis.
    Bilinear,
    /// Area (box) average over the output pixel's footprint; bilinear-like when enlarging.
    #[default]
    Area,
}

/// One axis of a resampling: output centre `d` reads source coordinate
/// `scale * d + offset`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisMap {
    /// Source pixels per output pixel.
    pub scale: f64,
    /// Source coordinate of output pixel 0's centre.
    pub offset: f64,
}

impl AxisMap {
    /// The map of cropping `[start, start + len)` and resizing it to `out` pixels.
    pub fn crop_resize(start: u32, len: u32, out: u32) -> Self {
        let scale = f64::from(len) / f64::from(out);
        Self {
            scale,
            offset: f64::from(start) + 0.5 * scale - 0.5,
        }
    }
}

/// Per-output-pixel source taps `(first index, weights)` along one axis.
struct Taps {
    first: Vec<usize>,
    weights: Vec<Vec<f32>>,
}

fn axis_taps(src_len: usize, dst_len: usize, map: AxisMap, filter: ColorFilter) -> Taps {
    let mut first = Vec::with_capacity(dst_len);
    let mut weights = Vec::with_capacity(dst_len);
    let last = src_len as f64 - 1.0;
    for d in 0..dst_len {
        let centre = map.scale * d as f64 + map.offset;
        match filter {
            ColorFilter::Bilinear => {
                let c = centre.clamp(0.0, last);
                let i0 = c.floor() as usize;
                let f = (c - i0 as f64) as f32;
                if i0 + 1 < src_len && f > 0.0 {
                    first.push(i0);
                    weights.push(vec![1.0 - f, f]);
                } else {
                    first.push(i0);
                    weights.push(vec![1.0]);
                }
            }
            ColorFilter::Area => {
                let half = 0.5 * map.scale.abs();
                let lo = (centre - half).max(-0.5);
                let hi = (centre + half).min(last + 0.5);
                if hi <= lo {
                    // Footprint wholly outside the image: replicate the nearest edge.
                    let i = centre.clamp(0.0, last).round() as usize;
                    first.push(i);
                    weights.push(vec![1.0]);
                    continue;
                }
                let i_start = (lo + 0.5).floor().max(0.0) as usize;
                let i_end = ((hi + 0.5).ceil() as usize).min(src_len);
                let mut w = Vec::with_capacity(i_end - i_start);
                let mut total = 0.0;
                for i in i_start..i_end {
                    let overlap = (hi.min(i as f64 + 0.5) - lo.max(i as f64 - 0.5)).max(0.0);
                    w.push(overlap);
                    total += overlap;
                }
                first.push(i_start);
                weights.push(w.iter().map(|&x| (x / total) as f32).collect());
            }
        }
    }
    Taps { first, weights }
}

/// Resamples an RGB image (row-major, `3 * src_w * src_h` bytes) to `dst_w x dst_h`
/// through the separable maps `map_x`, `map_y`. Source coordinates outside the image
/// read the nearest edge pixel.
pub fn resample_rgb(
    src: &[u8],
    src_w: usize,
    src_h: usize,
    dst_w: usize,
    dst_h: usize,
    map_x: AxisMap,
    map_y: AxisMap,
    filter: ColorFilter,
) -> Result<Vec<u8>, RgbdError> {
    if src.len() != 3 * src_w * src_h || src_w == 0 || src_h == 0 {
        return Err(RgbdError::InvalidArgument {
            reason: format!(
                "RGB buffer of {} bytes does not hold {src_w}x{src_h} pixels",
                src.len()
            ),
        });
    }
    let finite = [map_x.scale, map_x.offset, map_y.scale, map_y.offset]
        .iter()
        .all(|v| v.is_finite());
    if !finite {
        return Err(RgbdError::InvalidArgument {
            reason: format!("non-finite resampling map {map_x:?} {map_y:?}"),
        });
    }
    let tx = axis_taps(src_w, dst_w, map_x, filter);
    let ty = axis_taps(src_h, dst_h, map_y, filter);
    // Only the source rows some output row reads need the horizontal pass.
    let row_lo = ty.first.iter().copied().min().unwrap_or(0);
    let row_hi = ty
        .first
        .iter()
        .zip(&ty.weights)
        .map(|(f, w)| f + w.len())
        .max()
        .unwrap_or(0);
    let rows = row_hi - row_lo;
    let mut horizontal = vec![0.0f32; rows * dst_w * 3];
    for r in 0..rows {
        let src_row = &src[(row_lo + r) * src_w * 3..(row_lo + r + 1) * src_w * 3];
        let out_row = &mut horizontal[r * dst_w * 3..(r + 1) * dst_w * 3];
        for (x, (&f, w)) in tx.first.iter().zip(&tx.weights).enumerate() {
            let mut acc = [0.0f32; 3];
            for (k, &wk) in w.iter().enumerate() {
                let p = &src_row[(f + k) * 3..(f + k) * 3 + 3];
                acc[0] += wk * f32::from(p[0]);
                acc[1] += wk * f32::from(p[1]);
                acc[2] += wk * f32::from(p[2]);
            }
            out_row[x * 3..x * 3 + 3].copy_from_slice(&acc);
        }
    }
    let mut out = vec![0u8; dst_w * dst_h * 3];
    for (y, (&f, w)) in ty.first.iter().zip(&ty.weights).enumerate() {
        let out_row = &mut out[y * dst_w * 3..(y + 1) * dst_w * 3];
        for (i, o) in out_row.iter_mut().enumerate() {
            let mut acc = 0.0f32;
            for (k, &wk) in w.iter().enumerate() {
                acc += wk * horizontal[(f - row_lo + k) * dst_w * 3 + i];
            }
            *o = acc.round().clamp(0.0, 255.0) as u8;
        }
    }
    Ok(out)
}

/// Nearest-neighbour resampling of a depth map through the maps `map_x`, `map_y`
/// (output centre `d` reads source pixel `round(scale * d + offset)`); source pixels
/// outside the image read as invalid (`0.0`).
pub fn resample_depth_nearest(
    src: &[f32],
    src_w: usize,
    src_h: usize,
    dst_w: usize,
    dst_h: usize,
    map_x: AxisMap,
    map_y: AxisMap,
) -> Result<Vec<f32>, RgbdError> {
    if src.len() != src_w * src_h {
        return Err(RgbdError::InvalidArgument {
            reason: format!(
                "depth buffer of {} values does not hold {src_w}x{src_h} pixels",
                src.len()
            ),
        });
    }
    let index = |map: AxisMap, d: usize, len: usize| -> Option<usize> {
        let s = (map.scale * d as f64 + map.offset + 0.5).floor();
        (s >= 0.0 && s < len as f64).then_some(s as usize)
    };
    let xs: Vec<Option<usize>> = (0..dst_w).map(|d| index(map_x, d, src_w)).collect();
    let mut out = vec![0.0f32; dst_w * dst_h];
    for y in 0..dst_h {
        let Some(sy) = index(map_y, y, src_h) else {
            continue;
        };
        for (x, sx) in xs.iter().enumerate() {
            if let Some(sx) = sx {
                out[y * dst_w + x] = src[sy * src_w + sx];
            }
        }
    }
    Ok(out)
}

/// The camera of the crop `[x0, x0 + width) x [y0, y0 + height)` of `camera`'s image
/// (`c' = c - x0`; [`PinholeCamera::crop`]).
pub fn crop_camera(
    camera: &PinholeCamera,
    x0: u32,
    y0: u32,
    width: u32,
    height: u32,
) -> Result<PinholeCamera, RgbdError> {
    camera
        .crop(x0, y0, width, height)
        .map_err(|source| RgbdError::Geometry {
            context: "cropped camera".into(),
            source,
        })
}

/// The camera of `camera`'s image resized to `width x height`
/// (`f' = f * s`, `c' = (c + 1/2) * s - 1/2` per axis, `s = new / old`;
/// [`PinholeCamera::resize`]).
pub fn resize_camera(
    camera: &PinholeCamera,
    width: u32,
    height: u32,
) -> Result<PinholeCamera, RgbdError> {
    camera
        .resize(width, height)
        .map_err(|source| RgbdError::Geometry {
            context: "resized camera".into(),
            source,
        })
}

fn check_frame(frame: &RgbdFrame) -> Result<(), RgbdError> {
    let n = frame.width() * frame.height();
    if frame.color.len() != 3 * n || frame.depth.len() != n {
        return Err(RgbdError::InvalidArgument {
            reason: format!(
                "frame {} has {} colour bytes and {} depths for a {}x{} camera",
                frame.name,
                frame.color.len(),
                frame.depth.len(),
                frame.width(),
                frame.height()
            ),
        });
    }
    Ok(())
}

/// Crops `[x0, x0 + crop_w) x [y0, y0 + crop_h)` and resizes the crop to `out_w x out_h`
/// in one pass; the camera is updated to match. Pose, timestamp and name are kept.
pub fn crop_resize(
    frame: &RgbdFrame,
    x0: u32,
    y0: u32,
    crop_w: u32,
    crop_h: u32,
    out_w: u32,
    out_h: u32,
    filter: ColorFilter,
) -> Result<RgbdFrame, RgbdError> {
    check_frame(frame)?;
    if out_w == 0 || out_h == 0 || crop_w == 0 || crop_h == 0 {
        return Err(RgbdError::InvalidArgument {
            reason: format!("empty crop {crop_w}x{crop_h} or output size {out_w}x{out_h}"),
        });
    }
    let camera = resize_camera(
        &crop_camera(&frame.camera, x0, y0, crop_w, crop_h)?,
        out_w,
        out_h,
    )?;
    let map_x = AxisMap::crop_resize(x0, crop_w, out_w);
    let map_y = AxisMap::crop_resize(y0, crop_h, out_h);
    let (w, h) = (frame.width(), frame.height());
    let (ow, oh) = (out_w as usize, out_h as usize);
    let color = resample_rgb(&frame.color, w, h, ow, oh, map_x, map_y, filter)?;
    let depth = resample_depth_nearest(&frame.depth, w, h, ow, oh, map_x, map_y)?;
    Ok(RgbdFrame {
        color,
        depth,
        camera,
        pose: frame.pose,
        timestamp: frame.timestamp,
        name: frame.name.clone(),
    })
}

/// The largest centred square crop `(x0, y0, side)` of a `width x height` image (an odd
/// surplus leaves the extra column or row on the right or bottom).
pub fn center_square(width: u32, height: u32) -> (u32, u32, u32) {
    let side = width.min(height);
    ((width - side) / 2, (height - side) / 2, side)
}

/// Crops the centred square and resizes it to `size x size`.
pub fn center_crop_resize(
    frame: &RgbdFrame,
    size: u32,
    filter: ColorFilter,
) -> Result<RgbdFrame, RgbdError> {
    let (x0, y0, side) = center_square(frame.camera.width, frame.camera.height);
    crop_resize(frame, x0, y0, side, side, size, size, filter)
}

/// Sets depths outside `[min_depth, max_depth]` metres (and non-finite ones) to invalid.
pub fn limit_depth(depth: &mut [f32], min_depth: f32, max_depth: f32) {
    for d in depth.iter_mut() {
        if !d.is_finite() || *d < min_depth || *d > max_depth {
            *d = 0.0;
        }
    }
}

/// Settings of [`preprocess`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PreprocessConfig {
    /// Output side in pixels (the paper trains at 256; 128 for quick runs).
    pub size: u32,
    /// Colour filter.
    pub color_filter: ColorFilter,
    /// Depths below this (metres) become invalid.
    pub min_depth: f32,
    /// Depths above this (metres) become invalid.
    pub max_depth: f32,
}

impl PreprocessConfig {
    /// `size x size` output, area filter, no depth limits.
    pub fn new(size: u32) -> Self {
        Self {
            size,
            color_filter: ColorFilter::Area,
            min_depth: 0.0,
            max_depth: f32::INFINITY,
        }
    }

    /// The same settings with depth limited to `[min_depth, max_depth]` metres.
    pub fn with_depth_range(self, min_depth: f32, max_depth: f32) -> Self {
        Self {
            min_depth,
            max_depth,
            ..self
        }
    }
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        Self::new(256)
    }
}

/// Centre square crop, resize to `config.size`, then depth range limits.
pub fn preprocess(frame: &RgbdFrame, config: &PreprocessConfig) -> Result<RgbdFrame, RgbdError> {
    if config.min_depth.is_nan() || config.max_depth.is_nan() || config.min_depth > config.max_depth
    {
        return Err(RgbdError::InvalidArgument {
            reason: format!(
                "depth range [{}, {}] is empty",
                config.min_depth, config.max_depth
            ),
        });
    }
    let mut out = center_crop_resize(frame, config.size, config.color_filter)?;
    limit_depth(&mut out.depth, config.min_depth, config.max_depth);
    Ok(out)
}

/// Colour as the network reads it: channel-major `[3, height, width]` f32, each channel
/// `(x / 255 - mean) / std` with the ImageNet statistics.
pub fn normalize_chw(frame: &RgbdFrame) -> Result<Vec<f32>, RgbdError> {
    check_frame(frame)?;
    let n = frame.width() * frame.height();
    let mut out = vec![0.0f32; 3 * n];
    for c in 0..3 {
        let scale = 1.0 / (255.0 * IMAGENET_STD[c]);
        let shift = IMAGENET_MEAN[c] / IMAGENET_STD[c];
        let plane = &mut out[c * n..(c + 1) * n];
        for (p, o) in plane.iter_mut().enumerate() {
            *o = f32::from(frame.color[3 * p + c]) * scale - shift;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Point3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn frame(width: u32, height: u32, seed: u64) -> RgbdFrame {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = (width * height) as usize;
        RgbdFrame {
            color: (0..3 * n).map(|_| rng.random()).collect(),
            depth: (0..n).map(|_| rng.random_range(0.5..4.0)).collect(),
            camera: PinholeCamera::new(520.0, 515.0, 318.6, 241.3, width, height).unwrap(),
            pose: None,
            timestamp: 0.0,
            name: "synthetic".into(),
        }
    }

    #[test]
    fn identity_resample_is_exact() {
        let f = frame(17, 9, 1);
        let mx = AxisMap::crop_resize(0, 17, 17);
        let my = AxisMap::crop_resize(0, 9, 9);
        for filter in [ColorFilter::Area, ColorFilter::Bilinear] {
            let c = resample_rgb(&f.color, 17, 9, 17, 9, mx, my, filter).unwrap();
            assert_eq!(c, f.color);
        }
        let d = resample_depth_nearest(&f.depth, 17, 9, 17, 9, mx, my).unwrap();
        assert_eq!(d, f.depth);
    }

    #[test]
    fn area_halving_averages_blocks() {
        // 4x2 grey image -> 2x1: each output pixel is the mean of a 2x2 block.
        let grey = [10u8, 20, 30, 40, 50, 60, 70, 80];
        let src: Vec<u8> = grey.iter().flat_map(|&g| [g, g, g]).collect();
        let out = resample_rgb(
            &src,
            4,
            2,
            2,
            1,
            AxisMap::crop_resize(0, 4, 2),
            AxisMap::crop_resize(0, 2, 1),
            ColorFilter::Area,
        )
        .unwrap();
        assert_eq!(out, vec![35, 35, 35, 55, 55, 55]);
    }

    #[test]
    fn resized_camera_projects_consistently() {
        // A point's pixel in the original image maps through the axis map to its pixel in
        // the cropped and resized image.
        let f = frame(640, 480, 2);
        let (x0, y0, side) = center_square(640, 480);
        let cam = resize_camera(
            &crop_camera(&f.camera, x0, y0, side, side).unwrap(),
            128,
            128,
        )
        .unwrap();
        let mx = AxisMap::crop_resize(x0, side, 128);
        let my = AxisMap::crop_resize(y0, side, 128);
        for p in [Point3::new(0.3, -0.2, 2.0), Point3::new(-0.5, 0.4, 3.1)] {
            let a = f.camera.project(&p).unwrap();
            let b = cam.project(&p).unwrap();
            assert_relative_eq!(mx.scale * b.x + mx.offset, a.x, epsilon = 1e-9);
            assert_relative_eq!(my.scale * b.y + my.offset, a.y, epsilon = 1e-9);
        }
    }

    #[test]
    fn preprocess_sizes_and_depth_limits() {
        let f = frame(64, 48, 3);
        for size in [16, 32, 100] {
            let out =
                preprocess(&f, &PreprocessConfig::new(size).with_depth_range(1.0, 3.0)).unwrap();
            assert_eq!(out.camera.width, size);
            assert_eq!(out.color.len(), (3 * size * size) as usize);
            assert!(
                out.depth
                    .iter()
                    .all(|&d| d == 0.0 || (1.0..=3.0).contains(&d))
            );
            assert!(out.depth.iter().any(|&d| d != 0.0));
        }
        assert!(preprocess(&f, &PreprocessConfig::new(0)).is_err());
        assert!(preprocess(&f, &PreprocessConfig::new(8).with_depth_range(3.0, 1.0)).is_err());
        let mut broken = f.clone();
        broken.depth.pop();
        assert!(preprocess(&broken, &PreprocessConfig::new(8)).is_err());
    }

    #[test]
    fn nearest_depth_keeps_source_values() {
        let f = frame(64, 48, 4);
        let out = center_crop_resize(&f, 20, ColorFilter::Area).unwrap();
        assert!(out.depth.iter().all(|d| f.depth.contains(d)));
    }

    #[test]
    fn imagenet_normalisation() {
        let mut f = frame(2, 1, 5);
        f.color = vec![0, 128, 255, 255, 255, 255];
        let chw = normalize_chw(&f).unwrap();
        assert_relative_eq!(chw[0], -0.485 / 0.229, epsilon = 1e-6);
        assert_relative_eq!(chw[2], (128.0 / 255.0 - 0.456) / 0.224, epsilon = 1e-6);
        assert_relative_eq!(chw[5], (1.0 - 0.406) / 0.225, epsilon = 1e-6);
    }
}
