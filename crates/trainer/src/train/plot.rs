//! Charts as PNG, drawn by hand with the image crate.
//!
//! - [`write_loss_plot`]: the training loss curves: a white canvas, axes with ten ticks
//!   each, faint horizontal grid lines, and one polyline per series (black: total loss,
//!   blue: cycle-consistency, red: registration). The x axis spans the logged steps, each
//!   curve's y axis `[0, max]` of its own finite values (the cycle loss is orders of
//!   magnitude above the registration loss, so one shared scale would flatten the latter);
//!   no text is drawn (the values are in the JSON lines beside the plot).
//! - [`write_chart`]: one or more [`Chart`] panels side by side, each with a title, axis
//!   labels, tick values (a 5x7 bitmap font, [`draw_text`]), a shared y scale and a legend;
//!   lines may be dashed.

use std::path::Path;

use image::{Rgb, RgbImage};

use super::log::StepRecord;
use anchorreg::export::matches::line_pixels;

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

/// A one-pixel line from `(x0, y0)` to `(x1, y1)`.
fn line(img: &mut RgbImage, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: [u8; 3]) {
    for (x, y) in line_pixels([x0 as f64, y0 as f64], [x1 as f64, y1 as f64]) {
        put(img, x, y, c);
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

/// One line of a [`Chart`].
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// Points `(x, y)`; non-finite points break the line.
    pub points: Vec<(f64, f64)>,
    /// RGB colour.
    pub color: [u8; 3],
    /// Drawn dashed (for a second quantity in the same colour).
    pub dashed: bool,
    /// Legend text (empty: no legend entry).
    pub label: String,
}

/// Axis labels, ticks and range of a [`Chart`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Axes {
    /// Text under the x axis.
    pub x_label: String,
    /// Text beside the y axis (drawn vertically).
    pub y_label: String,
    /// Tick positions on the x axis with their text; `None`: about six round values.
    pub x_ticks: Option<Vec<(f64, String)>>,
    /// Lower end of the y axis; `None`: the smallest value.
    pub y_min: Option<f64>,
    /// Upper end of the y axis; `None`: the largest value (rounded up to a tick).
    pub y_max: Option<f64>,
}

/// One panel: a title, axes and lines on one shared scale.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Chart {
    /// Text above the panel.
    pub title: String,
    /// Axes.
    pub axes: Axes,
    /// Lines.
    pub lines: Vec<Line>,
}

/// Size of one [`Chart`] panel in pixels.
pub const PANEL: (u32, u32) = (640, 440);

/// Rows of the 5x7 glyph of `c` (bit 4 is the leftmost column); lower case is drawn as
/// upper case, unknown characters as blanks.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        '=' => [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '/' => [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '&' => [0x0C, 0x12, 0x14, 0x08, 0x15, 0x12, 0x0D],
        _ => [0; 7],
    }
}

/// Width in pixels of `text` drawn by [`draw_text`] at `scale`.
pub fn text_width(text: &str, scale: i64) -> i64 {
    (text.chars().count() as i64 * 6 - 1).max(0) * scale
}

/// Draws `text` with its top-left corner at `(x, y)` in the 5x7 bitmap font, each font
/// pixel a `scale x scale` block; `vertical` turns it 90 degrees counter-clockwise (read
/// bottom to top, `(x, y)` then being the bottom-left corner).
pub fn draw_text(
    img: &mut RgbImage,
    (x, y): (i64, i64),
    text: &str,
    scale: i64,
    color: [u8; 3],
    vertical: bool,
) {
    for (k, c) in text.chars().enumerate() {
        let rows = glyph(c);
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..5 {
                if bits & (0x10 >> col) == 0 {
                    continue;
                }
                let (gx, gy) = ((k as i64 * 6 + col) * scale, r as i64 * scale);
                for dy in 0..scale {
                    for dx in 0..scale {
                        let (px, py) = if vertical {
                            (x + gy + dy, y - gx - dx)
                        } else {
                            (x + gx + dx, y + gy + dy)
                        };
                        put(img, px, py, color);
                    }
                }
            }
        }
    }
}

/// About `count` round tick values (steps of 1, 2 or 5 times a power of ten) in
/// `[lo, hi]`.
fn nice_ticks(lo: f64, hi: f64, count: usize) -> (Vec<f64>, f64) {
    let span = (hi - lo).max(1e-12);
    let raw = span / count.max(1) as f64;
    let magnitude = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * magnitude)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * magnitude);
    let first = (lo / step).ceil() * step;
    let ticks = (0..)
        .map(|k| first + k as f64 * step)
        .take_while(|t| *t <= hi + step * 1e-9)
        .collect();
    (ticks, step)
}

fn tick_text(value: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    format!("{value:.decimals$}")
}

/// Draws one panel into `img` with its top-left corner at `(ox, oy)` and size [`PANEL`].
fn draw_panel(img: &mut RgbImage, (ox, oy): (i64, i64), chart: &Chart) {
    const BLACK: [u8; 3] = [0, 0, 0];
    let (w, h) = (i64::from(PANEL.0), i64::from(PANEL.1));
    let (x0, x1, y0, y1) = (ox + 78, ox + w - 24, oy + h - 58, oy + 40);
    draw_text(img, (ox + 12, oy + 12), &chart.title, 1, BLACK, false);
    let finite = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let points: Vec<(f64, f64)> = chart
        .lines
        .iter()
        .flat_map(|l| l.points.iter().filter(finite).copied())
        .collect();
    let fold = |f: fn(&(f64, f64)) -> f64, init: f64, g: fn(f64, f64) -> f64| {
        points.iter().map(f).fold(init, g)
    };
    let x_ticks_given = chart.axes.x_ticks.as_ref();
    let tick_xs = x_ticks_given.map(|t| t.iter().map(|(x, _)| *x).collect::<Vec<_>>());
    let mut x_min = fold(|p| p.0, f64::INFINITY, f64::min);
    let mut x_max = fold(|p| p.0, f64::NEG_INFINITY, f64::max);
    if let Some(xs) = &tick_xs {
        x_min = xs.iter().copied().fold(x_min, f64::min);
        x_max = xs.iter().copied().fold(x_max, f64::max);
    }
    let data_y_min = fold(|p| p.1, f64::INFINITY, f64::min);
    let data_y_max = fold(|p| p.1, f64::NEG_INFINITY, f64::max);
    let y_min = chart.axes.y_min.unwrap_or(data_y_min);
    let mut y_max = chart.axes.y_max.unwrap_or(data_y_max);
    if !(x_min.is_finite() && x_max.is_finite() && y_min.is_finite() && y_max.is_finite()) {
        line(img, (x0, y0), (x1, y0), BLACK);
        line(img, (x0, y0), (x0, y1), BLACK);
        return;
    }
    let (y_ticks, y_step) = nice_ticks(y_min, y_max.max(y_min + 1e-9), 6);
    if chart.axes.y_max.is_none() {
        y_max = y_ticks.last().copied().unwrap_or(y_max).max(y_max);
        if y_max < data_y_max {
            y_max += y_step;
        }
    }
    let pad = 0.04 * (x_max - x_min).max(1e-12);
    let (x_min, x_max) = (x_min - pad, x_max + pad);
    let y_span = (y_max - y_min).max(1e-12);
    let px = |x: f64| x0 + ((x - x_min) / (x_max - x_min) * (x1 - x0) as f64).round() as i64;
    let py = |y: f64| y0 + ((y - y_min) / y_span * (y1 - y0) as f64).round() as i64;
    for t in &y_ticks {
        let gy = py(*t);
        if gy != y0 {
            line(img, (x0 + 1, gy), (x1, gy), [225, 225, 225]);
        }
        line(img, (x0 - 5, gy), (x0, gy), BLACK);
        let text = tick_text(*t, y_step);
        draw_text(
            img,
            (x0 - 9 - text_width(&text, 1), gy - 3),
            &text,
            1,
            BLACK,
            false,
        );
    }
    let x_ticks: Vec<(f64, String)> = match x_ticks_given {
        Some(t) => t.clone(),
        None => {
            let (ticks, step) = nice_ticks(x_min, x_max, 6);
            ticks.into_iter().map(|t| (t, tick_text(t, step))).collect()
        }
    };
    for (t, text) in &x_ticks {
        let gx = px(*t);
        line(img, (gx, y0), (gx, y0 + 5), BLACK);
        draw_text(
            img,
            (gx - text_width(text, 1) / 2, y0 + 9),
            text,
            1,
            BLACK,
            false,
        );
    }
    line(img, (x0, y0), (x1, y0), BLACK);
    line(img, (x0, y0), (x0, y1), BLACK);
    let xl = &chart.axes.x_label;
    draw_text(
        img,
        ((x0 + x1 - text_width(xl, 2)) / 2, y0 + 28),
        xl,
        2,
        BLACK,
        false,
    );
    let yl = &chart.axes.y_label;
    draw_text(
        img,
        (ox + 10, (y0 + y1 + text_width(yl, 2)) / 2),
        yl,
        2,
        BLACK,
        true,
    );
    for l in &chart.lines {
        let mut previous: Option<(i64, i64)> = None;
        for p in &l.points {
            if !(p.0.is_finite() && p.1.is_finite()) {
                previous = None;
                continue;
            }
            let q = (px(p.0), py(p.1.clamp(y_min, y_max)));
            if let Some(prev) = previous {
                segment(img, prev, q, l.color, l.dashed);
            }
            // A 5x5 marker on every point.
            for d in -2..=2 {
                line(img, (q.0 - 2, q.1 + d), (q.0 + 2, q.1 + d), l.color);
            }
            previous = Some(q);
        }
    }
    // Legend: one entry per distinct (label, colour), solid swatch.
    let mut entries: Vec<(&str, [u8; 3])> = Vec::new();
    for l in &chart.lines {
        if !l.label.is_empty() && !entries.iter().any(|(s, c)| *s == l.label && *c == l.color) {
            entries.push((&l.label, l.color));
        }
    }
    let widest = entries
        .iter()
        .map(|(s, _)| text_width(s, 1))
        .max()
        .unwrap_or(0);
    for (k, (label, color)) in entries.iter().enumerate() {
        let (lx, ly) = (x1 - widest - 34, y1 + 8 + 14 * k as i64);
        for d in -1..=1 {
            line(img, (lx, ly + 3 + d), (lx + 20, ly + 3 + d), *color);
        }
        draw_text(img, (lx + 26, ly), label, 1, BLACK, false);
    }
}

/// A thick (3 px) line, dashed in 8-pixel runs where asked.
fn segment(img: &mut RgbImage, a: (i64, i64), b: (i64, i64), c: [u8; 3], dashed: bool) {
    let length = (((b.0 - a.0).pow(2) + (b.1 - a.1).pow(2)) as f64).sqrt();
    let pieces = if dashed {
        (length / 8.0).ceil().max(1.0) as i64
    } else {
        1
    };
    for k in (0..pieces).step_by(if dashed { 2 } else { 1 }) {
        let at = |t: f64| {
            (
                a.0 + ((b.0 - a.0) as f64 * t).round() as i64,
                a.1 + ((b.1 - a.1) as f64 * t).round() as i64,
            )
        };
        let (p, q) = (
            at(k as f64 / pieces as f64),
            at((k + 1) as f64 / pieces as f64),
        );
        for (dx, dy) in [(0, 0), (0, 1), (0, -1), (1, 0), (-1, 0)] {
            line(img, (p.0 + dx, p.1 + dy), (q.0 + dx, q.1 + dy), c);
        }
    }
}

/// Draws `charts` as panels of [`PANEL`] size side by side into a fresh image.
pub fn render_charts(charts: &[Chart]) -> RgbImage {
    let n = charts.len().max(1) as u32;
    let mut img = RgbImage::from_pixel(PANEL.0 * n, PANEL.1, Rgb([255, 255, 255]));
    for (k, chart) in charts.iter().enumerate() {
        draw_panel(&mut img, (k as i64 * i64::from(PANEL.0), 0), chart);
    }
    img
}

fn write_png(img: &RgbImage, path: &Path) -> Result<(), TrainerError> {
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| TrainerError::Data {
        reason: format!("encoding {}: {e}", path.display()),
    })?;
    Ok(anchorreg_rgbd::writer::write_atomic(path, &bytes)?)
}

/// Writes `charts` ([`render_charts`]) to `path` as a PNG, atomically.
pub fn write_chart(charts: &[Chart], path: &Path) -> Result<(), TrainerError> {
    write_png(&render_charts(charts), path)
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
    write_png(&render(&loss_series(records)), path)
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

    #[test]
    fn text_is_drawn_in_its_box_and_vertical_text_turns() {
        let mut img = RgbImage::from_pixel(60, 60, Rgb([255, 255, 255]));
        draw_text(&mut img, (2, 2), "10", 1, [0, 0, 0], false);
        let dark = |img: &RgbImage, x: u32, y: u32| img.get_pixel(x, y).0 == [0, 0, 0];
        // The stem of '1' (column 2 of the first glyph), the left side of '0' (column 0).
        assert!(dark(&img, 4, 5) && dark(&img, 8, 5));
        assert!(!dark(&img, (2 + text_width("10", 1) + 1) as u32, 5));
        let mut v = RgbImage::from_pixel(60, 60, Rgb([255, 255, 255]));
        draw_text(&mut v, (2, 40), "-", 1, [0, 0, 0], true);
        // A horizontal dash turns into a vertical one at x = 2 + 3.
        assert!(dark(&v, 5, 40) && dark(&v, 5, 36) && !dark(&v, 8, 40));
    }

    #[test]
    fn nice_ticks_are_round_and_cover_the_range() {
        let (ticks, step) = nice_ticks(0.0, 23.0, 6);
        assert_eq!(step, 5.0);
        assert_eq!(ticks, vec![0.0, 5.0, 10.0, 15.0, 20.0]);
        let (ticks, step) = nice_ticks(0.0, 1.0, 5);
        assert_eq!(step, 0.2);
        assert_eq!(ticks.len(), 6);
        assert_eq!(tick_text(0.4, step), "0.4");
    }

    #[test]
    fn a_chart_puts_its_lines_between_the_axes_with_the_given_ranges() {
        let chart = Chart {
            title: "T".into(),
            axes: Axes {
                x_label: "X".into(),
                y_label: "Y".into(),
                x_ticks: Some(vec![(0.0, "1".into()), (2.0, "100".into())]),
                y_min: Some(0.0),
                y_max: Some(100.0),
            },
            lines: vec![Line {
                points: vec![(0.0, 0.0), (2.0, 100.0)],
                color: [255, 0, 0],
                dashed: false,
                label: "A".into(),
            }],
        };
        let img = render_charts(&[chart.clone(), chart]);
        assert_eq!(img.dimensions(), (2 * PANEL.0, PANEL.1));
        let red = |x: u32, y: u32| img.get_pixel(x, y).0 == [255, 0, 0];
        let reds: Vec<(u32, u32)> = (0..PANEL.0)
            .flat_map(|x| (0..PANEL.1).map(move |y| (x, y)))
            .filter(|&(x, y)| red(x, y))
            .collect();
        let lowest = reds.iter().map(|p| p.1).max().unwrap();
        let highest = reds.iter().map(|p| p.1).min().unwrap();
        // y = 0 at the x axis (PANEL.1 - 58), y = 100 at the top of the plot area (40),
        // give or take the marker and the legend swatch near the top.
        assert!((i64::from(lowest) - i64::from(PANEL.1 - 58)).abs() <= 3);
        assert!(highest <= 42);
        assert!(red(PANEL.0 + 78 + 20, PANEL.1 - 58), "second panel drawn");
    }
}
