//! A picture of a registration's correspondences: the source colour image on the left,
//! the target's on the right, and a line from each correspondence's source pixel to its
//! target pixel, for the `top_n` most confident.
//!
//! Line colour shows confidence within the lines drawn, `t = (c - c_min) / (c_max -
//! c_min)` (`t = 1` when all are equal): red at `t = 0`, yellow at `t = 1/2`, green at
//! `t = 1`; the registrar's confidences often sit close together, so a fixed scale
//! would paint them all alike. Weaker lines are drawn first so
//! the strong ones stay visible on top. Both ends get a dot.
//!
//! [`write_matches_png`] enlarges small frames by an integer factor (nearest neighbour) so
//! the taller image is at least [`MIN_DISPLAY_HEIGHT`] pixels: a 128-pixel pair is hard to
//! read at its own size.

use std::path::Path;

use anchorreg_rgbd::RgbdFrame;
use image::ImageEncoder;
use image::codecs::png::PngEncoder;

use crate::RegisterError;
use crate::registrar::Correspondence;
use anchorreg_rgbd::writer::write_atomic;

/// An 8-bit RGB canvas, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Canvas {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// `3 * width * height` bytes.
    pub rgb: Vec<u8>,
}

impl Canvas {
    /// A black canvas.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            rgb: vec![0; 3 * width * height],
        }
    }

    /// Copies `frame`'s colour image, enlarged `scale` times (nearest neighbour), with
    /// its top-left corner at `(x0, 0)`.
    fn blit(&mut self, frame: &RgbdFrame, x0: usize, scale: usize) {
        let w = frame.width();
        for y in 0..(frame.height() * scale).min(self.height) {
            let v = y / scale;
            for x in 0..(w * scale).min(self.width.saturating_sub(x0)) {
                let k = 3 * (v * w + x / scale);
                let start = 3 * (y * self.width + x0 + x);
                self.rgb[start..start + 3].copy_from_slice(&frame.color[k..k + 3]);
            }
        }
    }

    /// Sets pixel `(x, y)` where it lies on the canvas.
    fn put(&mut self, x: i64, y: i64, color: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let k = 3 * (y as usize * self.width + x as usize);
            self.rgb[k..k + 3].copy_from_slice(&color);
        }
    }

    /// A one-pixel line from `a` to `b` ([`line_pixels`]).
    pub fn line(&mut self, a: [f64; 2], b: [f64; 2], color: [u8; 3]) {
        for (x, y) in line_pixels(a, b) {
            self.put(x, y, color);
        }
    }

    /// A square dot of side `2 radius + 1` centred at `p`.
    pub fn dot(&mut self, p: [f64; 2], radius: i64, color: [u8; 3]) {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return;
        }
        let (x, y) = (p[0].round() as i64, p[1].round() as i64);
        for dy in -radius..=radius {
            for dx in -radius..=radius {
                self.put(x + dx, y + dy, color);
            }
        }
    }
}

/// Red (`t = 0`) through yellow to green (`t = 1`).
pub fn confidence_color(t: f64) -> [u8; 3] {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let red = (2.0 * (1.0 - t)).min(1.0);
    let green = (2.0 * t).min(1.0);
    [
        (255.0 * red).round() as u8,
        (255.0 * green).round() as u8,
        0,
    ]
}

/// [`write_matches_png`] enlarges frames until the taller is at least this high.
pub const MIN_DISPLAY_HEIGHT: usize = 256;

/// The integer enlargement [`write_matches_png`] uses for frames `height` pixels high.
pub fn display_scale(height: usize) -> usize {
    MIN_DISPLAY_HEIGHT.div_ceil(height.max(1)).max(1)
}

/// The side-by-side picture of the `top_n` most confident correspondences (pixels in the
/// frames' original images, as [`Correspondence`] holds them), at the frames' own size.
pub fn matches_image(
    source: &RgbdFrame,
    target: &RgbdFrame,
    correspondences: &[Correspondence],
    top_n: usize,
) -> Canvas {
    matches_image_scaled(source, target, correspondences, top_n, 1)
}

/// [`matches_image`] with both frames enlarged `scale` times (nearest neighbour); a pixel
/// `p` of a frame is drawn at `(p + 1/2) scale - 1/2`.
pub fn matches_image_scaled(
    source: &RgbdFrame,
    target: &RgbdFrame,
    correspondences: &[Correspondence],
    top_n: usize,
    scale: usize,
) -> Canvas {
    let scale = scale.max(1);
    let offset = source.width() * scale;
    let mut canvas = Canvas::new(
        (source.width() + target.width()) * scale,
        source.height().max(target.height()) * scale,
    );
    canvas.blit(source, 0, scale);
    canvas.blit(target, offset, scale);
    let s = scale as f64;
    let at = |p: [f64; 2], x0: usize| [(p[0] + 0.5) * s - 0.5 + x0 as f64, (p[1] + 0.5) * s - 0.5];
    let mut shown: Vec<&Correspondence> = correspondences.iter().collect();
    shown.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
    shown.truncate(top_n);
    let (c_max, c_min) = match (shown.first(), shown.last()) {
        (Some(a), Some(b)) => (a.confidence, b.confidence),
        _ => (1.0, 0.0),
    };
    let span = c_max - c_min;
    for c in shown.iter().rev() {
        let t = if span > 0.0 {
            (c.confidence - c_min) / span
        } else {
            1.0
        };
        let color = confidence_color(t);
        let a = at(c.source_pixel, 0);
        let b = at(c.target_pixel, offset);
        canvas.line(a, b, color);
        canvas.dot(a, scale as i64, color);
        canvas.dot(b, scale as i64, color);
    }
    canvas
}

/// The pixels of a one-pixel line from `a` to `b` (sub-pixel ends rounded), by uniform
/// steps along the longer axis; none where an end is not finite. At most 100001 pixels,
/// so a wild coordinate cannot make the loop long.
pub fn line_pixels(a: [f64; 2], b: [f64; 2]) -> impl Iterator<Item = (i64, i64)> {
    let finite = a.iter().chain(&b).all(|v| v.is_finite());
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let steps = if finite {
        dx.abs().max(dy.abs()).ceil().min(1e5) as usize
    } else {
        0
    };
    (0..=steps).filter(move |_| finite).map(move |s| {
        let t = if steps == 0 {
            0.0
        } else {
            s as f64 / steps as f64
        };
        let (x, y) = (a[0] + t * dx, a[1] + t * dy);
        (x.round() as i64, y.round() as i64)
    })
}

/// PNG bytes of a canvas; `path` names the file in errors.
pub fn encode_png(path: &Path, canvas: &Canvas) -> Result<Vec<u8>, RegisterError> {
    let mut out = Vec::new();
    PngEncoder::new(&mut out)
        .write_image(
            &canvas.rgb,
            canvas.width as u32,
            canvas.height as u32,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| RegisterError::Encode {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    Ok(out)
}

/// Writes [`matches_image_scaled`] to `path` as PNG, atomically, enlarged by
/// [`display_scale`] of the taller frame; returns the number of lines drawn.
pub fn write_matches_png(
    path: &Path,
    source: &RgbdFrame,
    target: &RgbdFrame,
    correspondences: &[Correspondence],
    top_n: usize,
) -> Result<usize, RegisterError> {
    let scale = display_scale(source.height().max(target.height()));
    let canvas = matches_image_scaled(source, target, correspondences, top_n, scale);
    write_atomic(path, &encode_png(path, &canvas)?)?;
    Ok(correspondences.len().min(top_n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use anchorreg_geometry::PinholeCamera;

    fn frame(value: u8, w: u32, h: u32) -> RgbdFrame {
        RgbdFrame {
            color: vec![value; 3 * (w * h) as usize],
            depth: vec![1.0; (w * h) as usize],
            camera: PinholeCamera::new(10.0, 10.0, 2.0, 2.0, w, h).unwrap(),
            pose: None,
            timestamp: 0.0,
            name: "f".into(),
        }
    }

    fn correspondence(s: [f64; 2], t: [f64; 2], confidence: f64) -> Correspondence {
        Correspondence {
            source_pixel: s,
            target_pixel: t,
            source_point: [0.0, 0.0, 1.0],
            target_point: [0.0, 0.0, 1.0],
            confidence,
        }
    }

    fn pixel(c: &Canvas, x: usize, y: usize) -> [u8; 3] {
        let k = 3 * (y * c.width + x);
        [c.rgb[k], c.rgb[k + 1], c.rgb[k + 2]]
    }

    #[test]
    fn images_sit_side_by_side_and_lines_join_the_pixels() {
        let (s, t) = (frame(50, 8, 6), frame(200, 10, 4));
        let strong = correspondence([1.0, 1.0], [3.0, 1.0], 0.8);
        let weak = correspondence([6.0, 5.0], [9.0, 3.0], 0.2);
        let canvas = matches_image(&s, &t, &[weak, strong], 1);
        assert_eq!((canvas.width, canvas.height), (18, 6));
        // Only the strongest is drawn, in green, along row 1 from x = 1 to 8 + 3.
        for x in 1..=11 {
            assert_eq!(pixel(&canvas, x, 1), [0, 255, 0], "x = {x}");
        }
        assert_eq!(pixel(&canvas, 6, 4), [50, 50, 50]);
        assert_eq!(pixel(&canvas, 15, 2), [200, 200, 200]);
        // Below the shorter target image the canvas stays black.
        assert_eq!(pixel(&canvas, 15, 5), [0, 0, 0]);
        let both = matches_image(&s, &t, &[weak, strong], 10);
        assert_eq!(pixel(&both, 6, 5), [255, 0, 0]);
    }

    #[test]
    fn enlarged_frames_keep_their_pixels_and_line_ends() {
        let mut s = frame(50, 2, 2);
        s.color[3..6].copy_from_slice(&[255, 0, 255]);
        let t = frame(200, 2, 2);
        let c = correspondence([0.0, 1.0], [1.0, 1.0], 0.5);
        let canvas = matches_image_scaled(&s, &t, &[c], 1, 3);
        assert_eq!((canvas.width, canvas.height), (12, 6));
        // Source pixel (1, 0) covers canvas x 3..6, y 0..3.
        for (x, y) in [(3, 0), (5, 2)] {
            assert_eq!(pixel(&canvas, x, y), [255, 0, 255]);
        }
        assert_eq!(pixel(&canvas, 8, 0), [200, 200, 200]);
        // The line runs along row (1 + 1/2) 3 - 1/2 = 4 from x = 1 to 6 + 4.
        for x in 1..=10 {
            assert_eq!(pixel(&canvas, x, 4), [0, 255, 0], "x = {x}");
        }
        assert_eq!(display_scale(128), 2);
        assert_eq!(display_scale(100), 3);
        assert_eq!(display_scale(480), 1);
        assert_eq!(display_scale(0), MIN_DISPLAY_HEIGHT);
    }

    #[test]
    fn the_colour_map_runs_red_yellow_green() {
        assert_eq!(confidence_color(0.0), [255, 0, 0]);
        assert_eq!(confidence_color(0.5), [255, 255, 0]);
        assert_eq!(confidence_color(1.0), [0, 255, 0]);
        assert_eq!(confidence_color(f64::NAN), [255, 0, 0]);
    }

    #[test]
    fn non_finite_or_far_ends_do_not_panic() {
        let mut c = Canvas::new(4, 4);
        c.line([0.0, 0.0], [f64::NAN, 1.0], [1, 1, 1]);
        c.line([-1e12, 0.0], [1e12, 3.0], [1, 1, 1]);
        c.dot([f64::INFINITY, 0.0], 1, [1, 1, 1]);
        let png = encode_png(Path::new("x.png"), &c).unwrap();
        assert!(image::load_from_memory(&png).is_ok());
    }
}
