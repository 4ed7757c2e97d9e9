//! Loss curves as a PNG, drawn by hand with the image crate: a white canvas, axes with
//! ten ticks each, faint horizontal grid lines, and one polyline per series (black: total
//! loss, blue: cycle-consistency, red: registration). The x axis spans the logged steps,
//! each curve's y axis `[0, max]` of its own finite values (the cycle loss is orders of
//! magnitude above the registration loss, so one shared scale would flatten the latter); no
//! text is drawn (the values are in the JSON lines beside the plot).

use std::path::Path;

use image::{Rgb, RgbImage};

use super::log::StepRecord;
use crate::TrainerError;

const WIDTH: u32 = 960;
const HEIGHT: u32 = 480;
const MARGIN: i64 = 40;

/// One curve: points `(x, y)` and an RGB colour.
pub type Series = (Vec<(f64, f64)>, [u8; 3]);

/// Colours of the total, cycle and registration curves.
pub const COLORS: [[u8; 3]; 3] = [[0, 0, 0], [30, 90, 220], [210, 40, 40]];

fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && x < i64::from(img.width()) && y < i64::from(img.height()) {
        img.put_pixel(x as u32, y as u32, Rgb(c));
    }
}

/// Bresenham's line from `(x0, y0)` to `(x1, y1)`.
fn line(img: &mut RgbImage, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: [u8; 3]) {
    let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
    let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
    let (mut x, mut y, mut err) = (x0, y0, dx + dy);
    loop {
        put(img, x, y, c);
        if x == x1 && y == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

/// Draws `series` (points `(x, y)`, one colour each) into a fresh image.
pub fn render(series: &[Series]) -> RgbImage {
    let mut img = RgbImage::from_pixel(WIDTH, HEIGHT, Rgb([255, 255, 255]));
    let (w, h) = (i64::from(WIDTH), i64::from(HEIGHT));
    let finite = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let points = || series.iter().flat_map(|(s, _)| s.iter().filter(finite));
    let x_min = points().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let x_max = points().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let (x0, x1, y0, y1) = (MARGIN, w - MARGIN / 2, h - MARGIN, MARGIN / 2);
    for k in 0..=10 {
        let gy = y0 + (y1 - y0) * k / 10;
        if k > 0 {
            line(&mut img, (x0 + 1, gy), (x1, gy), [225, 225, 225]);
        }
        line(&mut img, (x0 - 5, gy), (x0, gy), [0, 0, 0]);
        let gx = x0 + (x1 - x0) * k / 10;
        line(&mut img, (gx, y0), (gx, y0 + 5), [0, 0, 0]);
    }
    line(&mut img, (x0, y0), (x1, y0), [0, 0, 0]);
    line(&mut img, (x0, y0), (x0, y1), [0, 0, 0]);
    if !(x_min.is_finite() && x_max.is_finite()) {
        return img;
    }
    let x_span = (x_max - x_min).max(1e-12);
    let to_pixel = |(x, y): (f64, f64), y_span: f64| {
        let px = x0 as f64 + (x - x_min) / x_span * (x1 - x0) as f64;
        let py = y0 as f64 + (y.max(0.0) / y_span) * (y1 - y0) as f64;
        (px.round() as i64, py.round() as i64)
    };
    for (s, c) in series {
        let y_span = s
            .iter()
            .filter(finite)
            .map(|p| p.1)
            .fold(0.0, f64::max)
            .max(1e-12);
        let mut previous = None;
        for p in s {
            if !(p.0.is_finite() && p.1.is_finite()) {
                previous = None;
                continue;
            }
            let q = to_pixel(*p, y_span);
            match previous {
                Some(prev) => line(&mut img, prev, q, *c),
                None => put(&mut img, q.0, q.1, *c),
            }
            previous = Some(q);
        }
    }
    img
}

/// The total, cycle and registration curves of `records`.
pub fn loss_series(records: &[StepRecord]) -> Vec<Series> {
    let pick = |f: fn(&StepRecord) -> Option<f64>| {
        records
            .iter()
            .filter_map(|r| f(r).map(|v| (r.step as f64, v)))
            .collect::<Vec<_>>()
    };
    vec![
        (pick(|r| r.loss), COLORS[0]),
        (pick(|r| r.cycle), COLORS[1]),
        (pick(|r| r.registration), COLORS[2]),
    ]
}

/// Writes the loss curves of `records` to `path` as a PNG, atomically.
pub fn write_loss_plot(records: &[StepRecord], path: &Path) -> Result<(), TrainerError> {
    let img = render(&loss_series(records));
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| TrainerError::Data {
        reason: format!("encoding {}: {e}", path.display()),
    })?;
    super::checkpoint::write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_covers_both_end_points_and_stays_in_bounds() {
        let mut img = RgbImage::new(20, 10);
        line(&mut img, (0, 0), (19, 9), [255, 0, 0]);
        line(&mut img, (-5, 5), (30, 5), [0, 255, 0]);
        assert_eq!(img.get_pixel(0, 0).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(19, 9).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(10, 5).0, [0, 255, 0]);
    }

    #[test]
    fn a_falling_curve_is_drawn_from_top_left_to_bottom_right() {
        let s = vec![(vec![(0.0, 10.0), (1.0, 5.0), (2.0, 0.0)], [255, 0, 0])];
        let img = render(&s);
        let red = |x: u32, y: u32| img.get_pixel(x, y).0 == [255, 0, 0];
        let (x0, y_top) = (MARGIN as u32, (MARGIN / 2) as u32);
        let (x1, y_bottom) = (WIDTH - (MARGIN / 2) as u32, HEIGHT - MARGIN as u32);
        assert!(red(x0, y_top));
        assert!(red(x1, y_bottom));
        assert!(!red(x1, y_top));
    }
}
