//! Surface textures: procedural patterns (value and gradient noise, marble, checker,
//! stripes, wood, bricks, mosaic, collage) and crops of user-given photographs, baked
//! into mip-mapped tiles of linear RGB and sampled with mirror addressing.
//!
//! Every pattern is a pure function of the texel coordinate and a seed, so baking is
//! parallel over rows and still deterministic. Colours are drawn per cell, stripe or
//! brick so that the same pattern never repeats exactly inside a tile: features stay
//! matchable between views.

use std::path::{Path, PathBuf};

use image::RgbImage;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::RgbdError;

/// A linear-RGB colour, components in `[0, 1]`.
pub type Rgb = [f32; 3];

/// One level of a texture pyramid: a square tile of `size x size` linear-RGB texels.
#[derive(Debug, Clone)]
pub struct TextureLevel {
    size: usize,
    texels: Vec<Rgb>,
}

/// A baked texture: a square tile and its mip pyramid (each level half the size of the
/// previous one, down to 4 texels).
#[derive(Debug, Clone)]
pub struct Texture {
    levels: Vec<TextureLevel>,
}

impl Texture {
    /// Wraps a square tile of `size * size` linear-RGB texels and builds its pyramid.
    ///
    /// Fails when `size` is zero or `texels` has the wrong length.
    pub fn from_texels(size: usize, texels: Vec<Rgb>) -> Result<Self, RgbdError> {
        if size == 0 || texels.len() != size * size {
            return Err(RgbdError::InvalidArgument {
                reason: format!(
                    "texture tile of size {size} needs {} texels, got {}",
                    size * size,
                    texels.len()
                ),
            });
        }
        let mut levels = vec![TextureLevel { size, texels }];
        while levels
            .last()
            .is_some_and(|l| l.size >= 8 && l.size % 2 == 0)
        {
            let prev = &levels[levels.len() - 1];
            let half = prev.size / 2;
            let mut next = vec![[0.0f32; 3]; half * half];
            for y in 0..half {
                for x in 0..half {
                    let mut acc = [0.0f32; 3];
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        let t = prev.texels[(2 * y + dy) * prev.size + 2 * x + dx];
                        for c in 0..3 {
                            acc[c] += 0.25 * t[c];
                        }
                    }
                    next[y * half + x] = acc;
                }
            }
            levels.push(TextureLevel {
                size: half,
                texels: next,
            });
        }
        Ok(Self { levels })
    }

    /// Side of the finest level, in texels.
    pub fn size(&self) -> usize {
        self.levels[0].size
    }

    /// Number of mip levels.
    pub fn level_count(&self) -> usize {
        self.levels.len()
    }

    /// Bilinear sample at texel coordinates `(x, y)` of the finest level (mirror
    /// addressing, so tiles meet without seams), from the level whose texels best match
    /// a pixel footprint of `footprint` finest-level texels.
    #[inline]
    pub fn sample(&self, x: f32, y: f32, footprint: f32) -> Rgb {
        // floor(log2(footprint)) straight from the float's exponent bits.
        let level = if footprint >= 2.0 && footprint.is_finite() {
            (((footprint.to_bits() >> 23) & 0xFF) as usize - 127).min(self.levels.len() - 1)
        } else {
            0
        };
        let scale = 1.0 / (1u32 << level) as f32;
        self.levels[level].bilinear(x * scale - 0.5, y * scale - 0.5)
    }

    /// The mean colour of the tile (the coarsest level's average).
    pub fn mean(&self) -> Rgb {
        let last = &self.levels[self.levels.len() - 1];
        let n = last.texels.len() as f32;
        let mut acc = [0.0f32; 3];
        for t in &last.texels {
            for c in 0..3 {
                acc[c] += t[c] / n;
            }
        }
        acc
    }
}

impl TextureLevel {
    #[inline]
    fn mirror(&self, i: i64) -> usize {
        let n = self.size as i64;
        // Power-of-two periods (the usual case) wrap with a mask, not a division.
        let m = if (2 * n) & (2 * n - 1) == 0 {
            i & (2 * n - 1)
        } else {
            i.rem_euclid(2 * n)
        };
        (if m < n { m } else { 2 * n - 1 - m }) as usize
    }

    #[inline]
    fn bilinear(&self, x: f32, y: f32) -> Rgb {
        // Floor by truncation and correction (cheaper than a libm call); huge
        // coordinates saturate in i64 and still wrap to valid texels.
        let floor = |t: f32| {
            let i = t as i64;
            if (i as f32) > t { i - 1 } else { i }
        };
        let (ix, iy) = (floor(x), floor(y));
        let (ax, ay) = (x - ix as f32, y - iy as f32);
        let (x0, x1) = (self.mirror(ix), self.mirror(ix + 1));
        let (y0, y1) = (self.mirror(iy), self.mirror(iy + 1));
        let row0 = y0 * self.size;
        let row1 = y1 * self.size;
        let t00 = self.texels[row0 + x0];
        let t10 = self.texels[row0 + x1];
        let t01 = self.texels[row1 + x0];
        let t11 = self.texels[row1 + x1];
        let mut out = [0.0f32; 3];
        for c in 0..3 {
            let top = t00[c] + ax * (t10[c] - t00[c]);
            let bottom = t01[c] + ax * (t11[c] - t01[c]);
            out[c] = top + ay * (bottom - top);
        }
        out
    }
}

/// The procedural patterns a scene draws its textures from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PatternKind {
    /// Two-colour fractal value noise with fine grain (plaster, stone, fabric).
    Plaster,
    /// Turbulent gradient-noise veins (marble).
    Marble,
    /// Checkerboard whose cells each take a palette colour.
    Checker,
    /// Stripes of irregular width and random colours at a random angle (wallpaper).
    Stripes,
    /// Growth rings distorted by noise, with grain (wood).
    Wood,
    /// Bricks or tiles in running bond with mortar lines and per-brick colour.
    Bricks,
    /// Voronoi cells, each with its own colour (mosaic, terrazzo).
    Mosaic,
    /// Overlapping rectangles, discs and bars (posters, book spines, clutter).
    Collage,
}

impl PatternKind {
    /// Every pattern, in a fixed order.
    pub const ALL: [PatternKind; 8] = [
        PatternKind::Plaster,
        PatternKind::Marble,
        PatternKind::Checker,
        PatternKind::Stripes,
        PatternKind::Wood,
        PatternKind::Bricks,
        PatternKind::Mosaic,
        PatternKind::Collage,
    ];
}

/// 32-bit integer hash of a lattice point and a seed (a murmur3-style finaliser).
#[inline]
pub fn hash3(x: i32, y: i32, seed: u32) -> u32 {
    let mut h = seed ^ 0x9E37_79B9;
    h ^= (x as u32).wrapping_mul(0x85EB_CA6B);
    h = h.rotate_left(13).wrapping_mul(5).wrapping_add(0xE654_6B64);
    h ^= (y as u32).wrapping_mul(0xC2B2_AE35);
    h ^= h >> 16;
    h = h.wrapping_mul(0x85EB_CA6B);
    h ^= h >> 13;
    h = h.wrapping_mul(0xC2B2_AE35);
    h ^ (h >> 16)
}

/// Hash mapped to `[0, 1)`.
#[inline]
fn hash_unit(x: i32, y: i32, seed: u32) -> f32 {
    (hash3(x, y, seed) >> 8) as f32 / (1u32 << 24) as f32
}

#[inline]
fn smooth(t: f32) -> f32 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

#[inline]
fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

/// Value noise in `[0, 1]` on the unit lattice (quintic interpolation of hashed values).
pub fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as i32, fy as i32);
    let (tx, ty) = (smooth(x - fx), smooth(y - fy));
    let a = hash_unit(ix, iy, seed);
    let b = hash_unit(ix + 1, iy, seed);
    let c = hash_unit(ix, iy + 1, seed);
    let d = hash_unit(ix + 1, iy + 1, seed);
    lerp(lerp(a, b, tx), lerp(c, d, tx), ty)
}

/// Perlin gradient noise, roughly in `[-1, 1]`, on the unit lattice.
pub fn gradient_noise(x: f32, y: f32, seed: u32) -> f32 {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as i32, fy as i32);
    let (rx, ry) = (x - fx, y - fy);
    // Sixteen gradient directions on the unit circle (a table instead of sin/cos).
    const H: f32 = std::f32::consts::FRAC_1_SQRT_2;
    const GRADIENTS: [(f32, f32); 16] = [
        (1.0, 0.0),
        (0.92388, 0.382683),
        (H, H),
        (0.382683, 0.92388),
        (0.0, 1.0),
        (-0.382683, 0.92388),
        (-H, H),
        (-0.92388, 0.382683),
        (-1.0, 0.0),
        (-0.92388, -0.382683),
        (-H, -H),
        (-0.382683, -0.92388),
        (0.0, -1.0),
        (0.382683, -0.92388),
        (H, -H),
        (0.92388, -0.382683),
    ];
    let grad = |gx: i32, gy: i32, dx: f32, dy: f32| {
        let (c, s) = GRADIENTS[(hash3(gx, gy, seed) >> 28) as usize];
        c * dx + s * dy
    };
    let a = grad(ix, iy, rx, ry);
    let b = grad(ix + 1, iy, rx - 1.0, ry);
    let c = grad(ix, iy + 1, rx, ry - 1.0);
    let d = grad(ix + 1, iy + 1, rx - 1.0, ry - 1.0);
    let (tx, ty) = (smooth(rx), smooth(ry));
    std::f32::consts::SQRT_2 * lerp(lerp(a, b, tx), lerp(c, d, tx), ty)
}

/// Fractal sum of `octaves` value-noise layers (lacunarity 2, gain 0.5), in `[0, 1]`.
pub fn fbm(x: f32, y: f32, octaves: u32, seed: u32) -> f32 {
    let (mut sum, mut amp, mut norm, mut freq) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * value_noise(x * freq, y * freq, seed.wrapping_add(o * 7919));
        norm += amp;
        amp *= 0.5;
        freq *= 2.0;
    }
    sum / norm
}

/// Turbulence: fractal sum of `|gradient noise|`, roughly in `[0, 1]`.
pub fn turbulence(x: f32, y: f32, octaves: u32, seed: u32) -> f32 {
    let (mut sum, mut amp, mut norm, mut freq) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * gradient_noise(x * freq, y * freq, seed.wrapping_add(o * 104_729)).abs();
        norm += amp;
        amp *= 0.5;
        freq *= 2.0;
    }
    sum / norm
}

/// sRGB-encoded component to linear (the 2.2 power approximation).
#[inline]
pub fn srgb_to_linear(c: f32) -> f32 {
    c.max(0.0).powf(2.2)
}

/// A random colour in linear RGB from a hue-saturation-value draw.
fn random_color(rng: &mut ChaCha8Rng, value_range: (f32, f32)) -> Rgb {
    let h = rng.random::<f32>() * 6.0;
    let s = rng.random_range(0.05..0.75f32);
    let v = rng.random_range(value_range.0..value_range.1);
    hsv_to_linear(h, s, v)
}

fn hsv_to_linear(h: f32, s: f32, v: f32) -> Rgb {
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [
        srgb_to_linear(r + m),
        srgb_to_linear(g + m),
        srgb_to_linear(b + m),
    ]
}

#[inline]
fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        lerp(a[0], b[0], t),
        lerp(a[1], b[1], t),
        lerp(a[2], b[2], t),
    ]
}

#[inline]
fn scale(a: Rgb, s: f32) -> Rgb {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// One drawable shape of a collage, in texel units.
#[derive(Debug, Clone, Copy)]
enum Blob {
    Rect { x0: f32, y0: f32, x1: f32, y1: f32 },
    Disc { x: f32, y: f32, r2: f32 },
}

/// The parameters of one pattern, drawn once per texture so that baking is a pure
/// function of the texel.
#[derive(Debug, Clone)]
struct PatternParams {
    kind: PatternKind,
    seed: u32,
    palette: Vec<Rgb>,
    /// Feature size in texels (cell, stripe period, brick height, noise scale).
    period: f32,
    /// A direction (stripes, wood grain).
    angle: f32,
    /// Second parameter (brick aspect, marble vein frequency, ring frequency).
    aux: f32,
    blobs: Vec<(Blob, Rgb)>,
    /// Dark and light wood colours.
    wood: [Rgb; 2],
    /// Amplitude of the fine multiplicative grain added to every pattern.
    grain: f32,
}

impl PatternParams {
    fn draw(kind: PatternKind, size: usize, dark: bool, rng: &mut ChaCha8Rng) -> Self {
        let values = if dark { (0.04, 0.14) } else { (0.25, 0.95) };
        let n_colors = rng.random_range(2..7);
        let palette: Vec<Rgb> = (0..n_colors).map(|_| random_color(rng, values)).collect();
        let s = size as f32;
        let (period, aux) = match kind {
            PatternKind::Plaster => (s / rng.random_range(6.0..16.0f32), 0.0),
            PatternKind::Marble => (
                s / rng.random_range(3.0..8.0f32),
                rng.random_range(2.0..6.0),
            ),
            PatternKind::Checker => (s / rng.random_range(6.0..24.0f32), 0.0),
            PatternKind::Stripes => (s / rng.random_range(8.0..40.0f32), 0.0),
            PatternKind::Wood => (
                s / rng.random_range(1.0..3.0f32),
                rng.random_range(8.0..20.0),
            ),
            PatternKind::Bricks => (
                s / rng.random_range(10.0..30.0f32),
                rng.random_range(1.0..3.0),
            ),
            PatternKind::Mosaic => (s / rng.random_range(8.0..32.0f32), 0.0),
            PatternKind::Collage => (s, 0.0),
        };
        let mut blobs = Vec::new();
        if kind == PatternKind::Collage {
            let count = rng.random_range(40..90);
            for _ in 0..count {
                let color = random_color(rng, values);
                let (x, y) = (rng.random::<f32>() * s, rng.random::<f32>() * s);
                let blob = if rng.random::<f32>() < 0.65 {
                    let w = rng.random_range(0.02..0.3f32) * s;
                    let h = rng.random_range(0.02..0.3f32) * s;
                    Blob::Rect {
                        x0: x,
                        y0: y,
                        x1: x + w,
                        y1: y + h,
                    }
                } else {
                    let r = rng.random_range(0.01..0.12f32) * s;
                    Blob::Disc { x, y, r2: r * r }
                };
                blobs.push((blob, color));
            }
        }
        Self {
            kind,
            seed: rng.random(),
            palette,
            period,
            angle: rng.random::<f32>() * std::f32::consts::PI,
            aux,
            blobs,
            wood: [
                hsv_to_linear(
                    rng.random_range(0.35..0.5),
                    0.7,
                    rng.random_range(0.25..0.4),
                ),
                hsv_to_linear(
                    rng.random_range(0.45..0.7),
                    0.55,
                    rng.random_range(0.6..0.85),
                ),
            ],
            grain: rng.random_range(0.08..0.3),
        }
    }

    fn pick(&self, h: u32) -> Rgb {
        self.palette[h as usize % self.palette.len()]
    }

    /// The pattern's colour at texel `(x, y)`.
    fn eval(&self, x: f32, y: f32) -> Rgb {
        let p = self.period;
        let seed = self.seed;
        let base = match self.kind {
            PatternKind::Plaster => {
                let n = fbm(x / p, y / p, 5, seed);
                let m = fbm(x / (3.0 * p), y / (3.0 * p), 3, seed ^ 0xABCD);
                let i = (m * self.palette.len() as f32) as usize % self.palette.len();
                let j = (i + 1) % self.palette.len();
                mix(self.palette[i], self.palette[j], smooth(n))
            }
            PatternKind::Marble => {
                let t = turbulence(x / p, y / p, 5, seed);
                let v = (x / p * self.aux * 0.5 + y / p * 0.3 + 6.0 * t).sin() * 0.5 + 0.5;
                mix(self.palette[0], self.palette[1], v * v * v)
            }
            PatternKind::Checker => {
                let (cx, cy) = ((x / p).floor() as i32, (y / p).floor() as i32);
                let c = if (cx + cy) % 2 == 0 {
                    self.pick(hash3(cx, cy, seed))
                } else {
                    scale(self.pick(hash3(cx, cy, seed ^ 0x5555)), 0.35)
                };
                scale(c, 0.8 + 0.4 * fbm(x / (0.5 * p), y / (0.5 * p), 2, seed))
            }
            PatternKind::Stripes => {
                let (sa, ca) = self.angle.sin_cos();
                let along = x * ca + y * sa;
                let across = -x * sa + y * ca;
                let wobble = 0.6 * fbm(across / (4.0 * p), 0.0, 2, seed);
                let k = (along / p + wobble).floor() as i32;
                let c = self.pick(hash3(k, 0, seed));
                scale(
                    c,
                    0.85 + 0.3 * value_noise(along / 2.0, across / 40.0, seed ^ 7),
                )
            }
            PatternKind::Wood => {
                let (sa, ca) = self.angle.sin_cos();
                let along = x * ca + y * sa;
                let across = -x * sa + y * ca;
                let distort = 1.5 * fbm(along / (2.0 * p), across / (0.3 * p), 4, seed);
                let rings = ((across / p + distort) * self.aux).rem_euclid(1.0);
                let grain = value_noise(along / 30.0, across / 1.5, seed ^ 99);
                let t = (rings.sqrt() * 0.8 + 0.2 * grain).clamp(0.0, 1.0);
                mix(self.wood[0], self.wood[1], t)
            }
            PatternKind::Bricks => {
                let h = p;
                let w = p * self.aux;
                let row = (y / h).floor() as i32;
                let shift = if row % 2 == 0 { 0.0 } else { 0.5 * w };
                let col = ((x + shift) / w).floor() as i32;
                let (lx, ly) = ((x + shift) - col as f32 * w, y - row as f32 * h);
                let mortar = 0.08 * h;
                if lx < mortar || ly < mortar {
                    scale(
                        self.palette[0],
                        0.6 + 0.3 * value_noise(x / 3.0, y / 3.0, seed),
                    )
                } else {
                    let c = self.pick(hash3(col, row, seed).wrapping_add(1));
                    scale(
                        c,
                        0.75 + 0.5 * fbm(x / (0.4 * h), y / (0.4 * h), 3, seed ^ 3),
                    )
                }
            }
            PatternKind::Mosaic => {
                let (gx, gy) = ((x / p).floor() as i32, (y / p).floor() as i32);
                let mut best = (f32::MAX, 0u32);
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (cx, cy) = (gx + dx, gy + dy);
                        let px = (cx as f32 + hash_unit(cx, cy, seed)) * p;
                        let py = (cy as f32 + hash_unit(cx, cy, seed ^ 0x77)) * p;
                        let d = (px - x) * (px - x) + (py - y) * (py - y);
                        if d < best.0 {
                            best = (d, hash3(cx, cy, seed ^ 0x1234));
                        }
                    }
                }
                let c = self.pick(best.1);
                scale(c, 0.7 + 0.6 * ((best.1 >> 8) & 0xFF) as f32 / 255.0)
            }
            PatternKind::Collage => {
                let mut c = scale(
                    self.palette[0],
                    0.8 + 0.4 * fbm(x / 40.0, y / 40.0, 3, seed),
                );
                for (blob, color) in &self.blobs {
                    let inside = match *blob {
                        Blob::Rect { x0, y0, x1, y1 } => x >= x0 && x < x1 && y >= y0 && y < y1,
                        Blob::Disc { x: bx, y: by, r2 } => {
                            (x - bx) * (x - bx) + (y - by) * (y - by) < r2
                        }
                    };
                    if inside {
                        c = *color;
                    }
                }
                c
            }
        };
        let g = 1.0 - self.grain + 2.0 * self.grain * fbm(x / 2.0, y / 2.0, 2, seed ^ 0xF00D);
        [
            (base[0] * g).clamp(0.0, 1.0),
            (base[1] * g).clamp(0.0, 1.0),
            (base[2] * g).clamp(0.0, 1.0),
        ]
    }
}

/// Bakes a procedural texture of `size x size` texels. `dark` draws a dark palette
/// (surfaces that return no structured-light depth). Deterministic in `rng`'s state.
pub fn procedural(
    kind: PatternKind,
    size: usize,
    dark: bool,
    rng: &mut ChaCha8Rng,
) -> Result<Texture, RgbdError> {
    if size < 4 {
        return Err(RgbdError::InvalidArgument {
            reason: format!("texture size must be at least 4 texels, got {size}"),
        });
    }
    let params = PatternParams::draw(kind, size, dark, rng);
    let mut texels = vec![[0.0f32; 3]; size * size];
    texels
        .par_chunks_mut(size)
        .enumerate()
        .for_each(|(y, row)| {
            for (x, t) in row.iter_mut().enumerate() {
                *t = params.eval(x as f32 + 0.5, y as f32 + 0.5);
            }
        });
    Texture::from_texels(size, texels)
}

/// Photographs to crop textures from (the `--textures` folder).
#[derive(Debug, Clone, Default)]
pub struct PhotoLibrary {
    photos: Vec<(PathBuf, RgbImage)>,
}

impl PhotoLibrary {
    /// Loads every `.png`, `.jpg` and `.jpeg` file of `dir` (not recursive), in name
    /// order so that scenes are reproducible. Fails on an unreadable directory, a
    /// corrupt image, or a directory without images.
    pub fn load(dir: &Path) -> Result<Self, RgbdError> {
        let entries = std::fs::read_dir(dir).map_err(|source| RgbdError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let mut paths = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|source| RgbdError::Io {
                path: dir.to_path_buf(),
                source,
            })?;
            let path = entry.path();
            let ext = path
                .extension()
                .and_then(|e| e.to_str())
                .map(str::to_ascii_lowercase);
            if matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) {
                paths.push(path);
            }
        }
        paths.sort();
        if paths.is_empty() {
            return Err(RgbdError::EmptySequence {
                path: dir.to_path_buf(),
            });
        }
        let mut photos = Vec::with_capacity(paths.len());
        for path in paths {
            let img = image::open(&path).map_err(|e| RgbdError::BadImage {
                path: path.clone(),
                reason: e.to_string(),
            })?;
            let rgb = img.to_rgb8();
            if rgb.width() < 16 || rgb.height() < 16 {
                return Err(RgbdError::BadImage {
                    path,
                    reason: format!("photo of {}x{} is too small", rgb.width(), rgb.height()),
                });
            }
            photos.push((path, rgb));
        }
        Ok(Self { photos })
    }

    /// Number of photographs.
    pub fn len(&self) -> usize {
        self.photos.len()
    }

    /// Whether the library holds no photograph.
    pub fn is_empty(&self) -> bool {
        self.photos.is_empty()
    }

    /// A random square crop of a random photograph, resized to `size x size` texels.
    pub fn crop(&self, size: usize, rng: &mut ChaCha8Rng) -> Result<Texture, RgbdError> {
        if self.photos.is_empty() {
            return Err(RgbdError::InvalidArgument {
                reason: "no photographs to crop textures from".into(),
            });
        }
        let (_, photo) = &self.photos[rng.random_range(0..self.photos.len())];
        let (w, h) = (photo.width(), photo.height());
        let max_side = w.min(h);
        let side = rng.random_range((max_side / 3).max(8)..=max_side);
        let x0 = rng.random_range(0..=w - side);
        let y0 = rng.random_range(0..=h - side);
        let crop = image::imageops::crop_imm(photo, x0, y0, side, side).to_image();
        let resized = image::imageops::resize(
            &crop,
            size as u32,
            size as u32,
            image::imageops::FilterType::Triangle,
        );
        let texels = resized
            .pixels()
            .map(|p| {
                [
                    srgb_to_linear(p[0] as f32 / 255.0),
                    srgb_to_linear(p[1] as f32 / 255.0),
                    srgb_to_linear(p[2] as f32 / 255.0),
                ]
            })
            .collect();
        Texture::from_texels(size, texels)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn noise_is_bounded_and_deterministic() {
        for i in 0..500 {
            let (x, y) = (i as f32 * 0.37 - 50.0, i as f32 * 0.71 - 80.0);
            let v = value_noise(x, y, 3);
            assert!((0.0..=1.0).contains(&v));
            let g = gradient_noise(x, y, 3);
            assert!((-1.5..=1.5).contains(&g));
            assert_eq!(fbm(x, y, 4, 9), fbm(x, y, 4, 9));
        }
    }

    #[test]
    fn every_pattern_bakes_with_contrast() {
        for kind in PatternKind::ALL {
            let mut rng = ChaCha8Rng::seed_from_u64(11);
            let tex = procedural(kind, 64, false, &mut rng).unwrap();
            assert_eq!(tex.size(), 64);
            let lum: Vec<f32> = tex.levels[0]
                .texels
                .iter()
                .map(|t| t[0] + t[1] + t[2])
                .collect();
            let mean = lum.iter().sum::<f32>() / lum.len() as f32;
            let var = lum.iter().map(|l| (l - mean).powi(2)).sum::<f32>() / lum.len() as f32;
            assert!(var > 1e-4, "{kind:?} has no contrast (variance {var})");
            assert!(lum.iter().all(|l| l.is_finite() && *l >= 0.0 && *l <= 3.0));
        }
    }

    #[test]
    fn mirror_sampling_is_continuous_across_tiles() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let tex = procedural(PatternKind::Plaster, 32, false, &mut rng).unwrap();
        // Either side of the tile edge reflects the same texels.
        let a = tex.sample(32.0 - 0.25, 10.0, 1.0);
        let b = tex.sample(32.0 + 0.25, 10.0, 1.0);
        for c in 0..3 {
            approx::assert_relative_eq!(a[c], b[c], epsilon = 1e-6);
        }
        let far = tex.sample(-1.0e6, 3.0e6, 1.0);
        assert!(far.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn dark_palette_is_dark() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let tex = procedural(PatternKind::Mosaic, 32, true, &mut rng).unwrap();
        let m = tex.mean();
        assert!(m.iter().all(|c| *c < 0.05), "mean {m:?}");
    }

    #[test]
    fn rejects_bad_tiles() {
        assert!(Texture::from_texels(4, vec![[0.0; 3]; 15]).is_err());
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        assert!(procedural(PatternKind::Wood, 2, false, &mut rng).is_err());
        assert!(PhotoLibrary::default().crop(8, &mut rng).is_err());
    }
}
