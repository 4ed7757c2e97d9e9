//! Procedural indoor scenes: a room box (floor, ceiling, four walls) with furniture-like
//! boxes, tables with legs, objects on tables and on the floor (boxes, cylinders,
//! spheres), pictures on the walls, a few point lights, and the region the handheld
//! camera may move in.
//!
//! World frame: `z` up, the floor at `z = 0`, the room spans `[0, size.x] x [0, size.y]
//! x [0, size.z]`. Everything taller than [`MAX_CENTRAL_HEIGHT`] stands against a wall,
//! so the camera region (inset from the walls, above the furniture) stays free.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::texture::{PatternKind, PhotoLibrary, Rgb, Texture, procedural};
use crate::RgbdError;

/// Height below which furniture may stand away from the walls, in metres.
pub const MAX_CENTRAL_HEIGHT: f32 = 1.0;

/// An analytic primitive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A box rotated by `yaw` (radians) about the vertical axis through its centre.
    Cuboid {
        /// Centre, metres.
        center: Vector3<f32>,
        /// Half extents along the box's own axes, metres.
        half: Vector3<f32>,
        /// Rotation about `z`, radians.
        yaw: f32,
    },
    /// A sphere.
    Sphere {
        /// Centre, metres.
        center: Vector3<f32>,
        /// Radius, metres.
        radius: f32,
    },
    /// A vertical cylinder with flat caps.
    Cylinder {
        /// Centre of the axis, metres.
        center: Vector3<f32>,
        /// Radius, metres.
        radius: f32,
        /// Half of the height, metres.
        half_height: f32,
    },
}

impl Shape {
    /// The world-axis-aligned bounding box `(min, max)`.
    pub fn bounds(&self) -> (Vector3<f32>, Vector3<f32>) {
        match *self {
            Shape::Cuboid { center, half, yaw } => {
                let (s, c) = yaw.sin_cos();
                let ex = c.abs() * half.x + s.abs() * half.y;
                let ey = s.abs() * half.x + c.abs() * half.y;
                let e = Vector3::new(ex, ey, half.z);
                (center - e, center + e)
            }
            Shape::Sphere { center, radius } => {
                let e = Vector3::repeat(radius);
                (center - e, center + e)
            }
            Shape::Cylinder {
                center,
                radius,
                half_height,
            } => {
                let e = Vector3::new(radius, radius, half_height);
                (center - e, center + e)
            }
        }
    }
}

/// How a surface reflects light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Index into [`Scene::textures`].
    pub texture: usize,
    /// Size of one finest-level texel on the surface, metres.
    pub texel_size: f32,
    /// Strength of the glossy highlight in `[0, 1]`; glossy surfaces also lose
    /// structured-light depth.
    pub specular: f32,
}

/// A primitive with its material.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Object {
    /// The geometry.
    pub shape: Shape,
    /// Index into [`Scene::materials`].
    pub material: usize,
}

/// A point light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Position, metres.
    pub position: Vector3<f32>,
    /// Intensity: irradiance on a facing surface at 1 m.
    pub intensity: f32,
    /// Colour (linear RGB, around 1).
    pub color: Rgb,
}

/// What [`Scene::generate`] may vary.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneConfig {
    /// Side of the baked texture tiles, texels (a power of two keeps the full pyramid).
    pub texture_size: usize,
    /// Number of distinct textures per scene.
    pub texture_count: usize,
    /// Share of textures cropped from photographs when a [`PhotoLibrary`] is given.
    pub photo_fraction: f32,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            texture_size: 512,
            texture_count: 12,
            photo_fraction: 0.5,
        }
    }
}

/// A generated room.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The seed the scene was generated from.
    pub seed: u64,
    /// Room extents (the room is `[0, size]`), metres.
    pub size: Vector3<f32>,
    /// Materials of the room faces, in the order `-x, +x, -y, +y, floor, ceiling`.
    pub room_materials: [usize; 6],
    /// Furniture and objects.
    pub objects: Vec<Object>,
    /// Point lights.
    pub lights: Vec<Light>,
    /// Ambient irradiance.
    pub ambient: f32,
    /// Materials referenced by the room and the objects.
    pub materials: Vec<Material>,
    /// Textures referenced by the materials.
    pub textures: Vec<Texture>,
    /// Box `(min, max)` the camera centre stays in.
    pub camera_region: (Vector3<f32>, Vector3<f32>),
    /// Box `(min, max)` the camera's look-at target stays in.
    pub target_region: (Vector3<f32>, Vector3<f32>),
}

/// A floor footprint (axis-aligned after the yaw), for overlap tests while placing.
#[derive(Debug, Clone, Copy)]
struct Footprint {
    min: [f32; 2],
    max: [f32; 2],
}

impl Footprint {
    fn of(shape: &Shape, margin: f32) -> Self {
        let (lo, hi) = shape.bounds();
        Self {
            min: [lo.x - margin, lo.y - margin],
            max: [hi.x + margin, hi.y + margin],
        }
    }

    fn overlaps(&self, other: &Footprint) -> bool {
        self.min[0] < other.max[0]
            && other.min[0] < self.max[0]
            && self.min[1] < other.max[1]
            && other.min[1] < self.max[1]
    }
}

struct Builder<'a> {
    rng: ChaCha8Rng,
    size: Vector3<f32>,
    config: &'a SceneConfig,
    photos: Option<&'a PhotoLibrary>,
    textures: Vec<Texture>,
    dark_textures: Vec<usize>,
    materials: Vec<Material>,
    objects: Vec<Object>,
    footprints: Vec<Footprint>,
}

impl Builder<'_> {
    fn texture(&mut self, kinds: &[PatternKind], dark: bool) -> Result<usize, RgbdError> {
        let size = self.config.texture_size;
        let tex = match self.photos {
            Some(lib) if !dark && self.rng.random::<f32>() < self.config.photo_fraction => {
                lib.crop(size, &mut self.rng)?
            }
            _ => {
                let kind = kinds[self.rng.random_range(0..kinds.len())];
                procedural(kind, size, dark, &mut self.rng)?
            }
        };
        self.textures.push(tex);
        Ok(self.textures.len() - 1)
    }

    /// A material; `texel_size` is given for 512-texel tiles and scaled to the configured
    /// tile size, so a pattern covers the same area at any texture resolution.
    fn material(&mut self, texture: usize, texel_size: f32, specular: f32) -> usize {
        self.materials.push(Material {
            texture,
            texel_size: texel_size * 512.0 / self.config.texture_size as f32,
            specular,
        });
        self.materials.len() - 1
    }

    /// A material for an object: any texture of the pool at object scale; some glossy,
    /// some dark.
    fn object_material(&mut self, pool: &[usize]) -> usize {
        let dark = !self.dark_textures.is_empty() && self.rng.random::<f32>() < 0.12;
        let texture = if dark {
            self.dark_textures[self.rng.random_range(0..self.dark_textures.len())]
        } else {
            pool[self.rng.random_range(0..pool.len())]
        };
        let specular = if self.rng.random::<f32>() < 0.2 {
            self.rng.random_range(0.3..1.0)
        } else {
            0.0
        };
        let texel = self.rng.random_range(0.001..0.004);
        self.material(texture, texel, specular)
    }

    fn push(&mut self, shape: Shape, material: usize) {
        self.objects.push(Object { shape, material });
    }

    /// Tries to place a footprint of half extents `(hx, hy)` (before yaw) so it overlaps
    /// nothing placed so far; returns its centre.
    fn place(
        &mut self,
        hx: f32,
        hy: f32,
        yaw: f32,
        region: ([f32; 2], [f32; 2]),
        probe_z: f32,
    ) -> Option<Vector3<f32>> {
        for _ in 0..40 {
            let (lo, hi) = region;
            if hi[0] <= lo[0] || hi[1] <= lo[1] {
                return None;
            }
            let x = self.rng.random_range(lo[0]..hi[0]);
            let y = self.rng.random_range(lo[1]..hi[1]);
            let c = Vector3::new(x, y, probe_z);
            let probe = Shape::Cuboid {
                center: c,
                half: Vector3::new(hx, hy, 0.1),
                yaw,
            };
            let fp = Footprint::of(&probe, 0.05);
            let (blo, bhi) = probe.bounds();
            let inside =
                blo.x >= 0.0 && blo.y >= 0.0 && bhi.x <= self.size.x && bhi.y <= self.size.y;
            if inside && !self.footprints.iter().any(|f| f.overlaps(&fp)) {
                self.footprints.push(fp);
                return Some(c);
            }
        }
        None
    }

    /// Small objects standing on a horizontal surface at height `z` within `(lo, hi)`.
    fn clutter(&mut self, lo: [f32; 2], hi: [f32; 2], z: f32, count: usize, pool: &[usize]) {
        let mut placed: Vec<Footprint> = Vec::new();
        for _ in 0..count {
            let material = self.object_material(pool);
            let kind = self.rng.random_range(0..3);
            let shape = match kind {
                0 => {
                    let half = Vector3::new(
                        self.rng.random_range(0.03..0.16),
                        self.rng.random_range(0.03..0.16),
                        self.rng.random_range(0.02..0.14),
                    );
                    let c = [
                        self.rng.random_range(lo[0]..hi[0]),
                        self.rng.random_range(lo[1]..hi[1]),
                    ];
                    Shape::Cuboid {
                        center: Vector3::new(c[0], c[1], z + half.z),
                        half,
                        yaw: self.rng.random_range(0.0..std::f32::consts::PI),
                    }
                }
                1 => {
                    let radius = self.rng.random_range(0.025..0.09);
                    let half_height = self.rng.random_range(0.04..0.15);
                    Shape::Cylinder {
                        center: Vector3::new(
                            self.rng.random_range(lo[0]..hi[0]),
                            self.rng.random_range(lo[1]..hi[1]),
                            z + half_height,
                        ),
                        radius,
                        half_height,
                    }
                }
                _ => {
                    let radius = self.rng.random_range(0.04..0.12);
                    Shape::Sphere {
                        center: Vector3::new(
                            self.rng.random_range(lo[0]..hi[0]),
                            self.rng.random_range(lo[1]..hi[1]),
                            z + radius,
                        ),
                        radius,
                    }
                }
            };
            let fp = Footprint::of(&shape, 0.01);
            let (blo, bhi) = shape.bounds();
            let fits = blo.x >= lo[0] - 0.05
                && blo.y >= lo[1] - 0.05
                && bhi.x <= hi[0] + 0.05
                && bhi.y <= hi[1] + 0.05;
            if fits && !placed.iter().any(|f| f.overlaps(&fp)) {
                placed.push(fp);
                self.push(shape, material);
            }
        }
    }
}

impl Scene {
    /// Generates a room from `seed`. The same seed, config and photo library always give
    /// the same scene. Fails only on an invalid config.
    pub fn generate(
        seed: u64,
        config: &SceneConfig,
        photos: Option<&PhotoLibrary>,
    ) -> Result<Scene, RgbdError> {
        if config.texture_count < 4 {
            return Err(RgbdError::InvalidArgument {
                reason: format!(
                    "a scene needs at least 4 textures, got texture_count = {}",
                    config.texture_count
                ),
            });
        }
        if !(0.0..=1.0).contains(&config.photo_fraction) {
            return Err(RgbdError::InvalidArgument {
                reason: format!("photo_fraction {} is outside [0, 1]", config.photo_fraction),
            });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let size = Vector3::new(
            rng.random_range(3.6..7.5f32),
            rng.random_range(3.2..6.5f32),
            rng.random_range(2.5..3.2f32),
        );
        let mut b = Builder {
            rng,
            size,
            config,
            photos,
            textures: Vec::new(),
            dark_textures: Vec::new(),
            materials: Vec::new(),
            objects: Vec::new(),
            footprints: Vec::new(),
        };
        use PatternKind as P;

        // Room surfaces: floors are wood, tiles or stone; walls anything but collage.
        let floor_tex = b.texture(
            &[P::Wood, P::Checker, P::Bricks, P::Mosaic, P::Marble],
            false,
        )?;
        let ceiling_tex = b.texture(&[P::Plaster, P::Marble], false)?;
        let wall_kinds = [
            P::Plaster,
            P::Stripes,
            P::Bricks,
            P::Marble,
            P::Mosaic,
            P::Checker,
        ];
        let wall_a = b.texture(&wall_kinds, false)?;
        let wall_b = b.texture(&wall_kinds, false)?;
        let floor = {
            let texel = b.rng.random_range(0.003..0.007);
            let spec = if b.rng.random::<f32>() < 0.3 {
                0.3
            } else {
                0.0
            };
            b.material(floor_tex, texel, spec)
        };
        let ceiling = b.material(ceiling_tex, 0.008, 0.0);
        let wall_mat_a = {
            let texel = b.rng.random_range(0.004..0.008);
            b.material(wall_a, texel, 0.0)
        };
        let wall_mat_b = {
            let texel = b.rng.random_range(0.004..0.008);
            b.material(wall_b, texel, 0.0)
        };
        let mut walls = [wall_mat_a; 4];
        for w in &mut walls {
            if b.rng.random::<f32>() < 0.4 {
                *w = wall_mat_b;
            }
        }
        let room_materials = [walls[0], walls[1], walls[2], walls[3], floor, ceiling];

        // The object texture pool, plus one or two dark textures.
        let mut pool = vec![wall_a, floor_tex];
        while b.textures.len() < config.texture_count - 1 {
            let t = b.texture(&PatternKind::ALL, false)?;
            pool.push(t);
        }
        let dark = b.texture(&PatternKind::ALL, true)?;
        b.dark_textures.push(dark);

        // Pictures and posters on the walls (thin boxes).
        let n_pictures = b.rng.random_range(2..7);
        for _ in 0..n_pictures {
            let wall = b.rng.random_range(0..4);
            let w = b.rng.random_range(0.3..1.3f32);
            let h = b.rng.random_range(0.3..1.0f32);
            let zc = b.rng.random_range(1.0..(size.z - 0.3 - h / 2.0).max(1.1));
            let along_len = if wall < 2 { size.y } else { size.x };
            if along_len < w + 0.4 {
                continue;
            }
            let along = b.rng.random_range(0.2 + w / 2.0..along_len - 0.2 - w / 2.0);
            let thick = 0.015;
            let (center, half) = match wall {
                0 => (
                    Vector3::new(thick, along, zc),
                    Vector3::new(thick, w / 2.0, h / 2.0),
                ),
                1 => (
                    Vector3::new(size.x - thick, along, zc),
                    Vector3::new(thick, w / 2.0, h / 2.0),
                ),
                2 => (
                    Vector3::new(along, thick, zc),
                    Vector3::new(w / 2.0, thick, h / 2.0),
                ),
                _ => (
                    Vector3::new(along, size.y - thick, zc),
                    Vector3::new(w / 2.0, thick, h / 2.0),
                ),
            };
            let tex = b.texture(&[P::Collage, P::Mosaic, P::Stripes], false)?;
            // One tile spans the picture (sizes are given for 512-texel tiles).
            let texel = w.max(h) / 512.0;
            let spec = if b.rng.random::<f32>() < 0.3 {
                0.6
            } else {
                0.0
            };
            let m = b.material(tex, texel, spec);
            b.push(
                Shape::Cuboid {
                    center,
                    half,
                    yaw: 0.0,
                },
                m,
            );
        }

        // Tall furniture against the walls: cabinets, shelves, wardrobes.
        let n_tall = b.rng.random_range(1..5);
        for _ in 0..n_tall {
            let wall = b.rng.random_range(0..4);
            let depth = b.rng.random_range(0.3..0.6f32);
            let width = b.rng.random_range(0.5..1.6f32);
            let height = b.rng.random_range(0.5..2.1f32).min(size.z - 0.2);
            let (hx, hy, region) = match wall {
                0 => (
                    depth / 2.0,
                    width / 2.0,
                    ([depth / 2.0, 0.0], [depth / 2.0 + 0.001, size.y]),
                ),
                1 => (
                    depth / 2.0,
                    width / 2.0,
                    (
                        [size.x - depth / 2.0 - 0.001, 0.0],
                        [size.x - depth / 2.0, size.y],
                    ),
                ),
                2 => (
                    width / 2.0,
                    depth / 2.0,
                    ([0.0, depth / 2.0], [size.x, depth / 2.0 + 0.001]),
                ),
                _ => (
                    width / 2.0,
                    depth / 2.0,
                    (
                        [0.0, size.y - depth / 2.0 - 0.001],
                        [size.x, size.y - depth / 2.0],
                    ),
                ),
            };
            if let Some(c) = b.place(hx, hy, 0.0, region, height / 2.0) {
                let m = b.object_material(&pool);
                let half = Vector3::new(hx, hy, height / 2.0);
                b.push(
                    Shape::Cuboid {
                        center: c,
                        half,
                        yaw: 0.0,
                    },
                    m,
                );
                if height < MAX_CENTRAL_HEIGHT + 0.3 {
                    let count = b.rng.random_range(0..4);
                    b.clutter(
                        [c.x - hx + 0.05, c.y - hy + 0.05],
                        [c.x + hx - 0.05, c.y + hy - 0.05],
                        height,
                        count,
                        &pool,
                    );
                }
            }
        }

        // Tables with legs and clutter, away from the walls.
        let inner = ([0.5, 0.5], [size.x - 0.5, size.y - 0.5]);
        let n_tables = b.rng.random_range(1..4);
        for _ in 0..n_tables {
            let hx = b.rng.random_range(0.35..0.8f32);
            let hy = b.rng.random_range(0.3..0.5f32);
            let top_z = b.rng.random_range(0.68..0.78f32);
            let yaw = if b.rng.random::<f32>() < 0.5 {
                0.0
            } else {
                b.rng.random_range(0.0..std::f32::consts::PI)
            };
            let Some(c) = b.place(hx, hy, yaw, inner, top_z) else {
                continue;
            };
            let top_mat = b.object_material(&pool);
            let leg_mat = b.object_material(&pool);
            let thick = 0.02;
            b.push(
                Shape::Cuboid {
                    center: Vector3::new(c.x, c.y, top_z - thick),
                    half: Vector3::new(hx, hy, thick),
                    yaw,
                },
                top_mat,
            );
            let (s, co) = yaw.sin_cos();
            let leg = 0.025;
            for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
                let lx = sx * (hx - 2.0 * leg);
                let ly = sy * (hy - 2.0 * leg);
                let center = Vector3::new(
                    c.x + co * lx - s * ly,
                    c.y + s * lx + co * ly,
                    (top_z - 2.0 * thick) / 2.0,
                );
                b.push(
                    Shape::Cuboid {
                        center,
                        half: Vector3::new(leg, leg, (top_z - 2.0 * thick) / 2.0),
                        yaw,
                    },
                    leg_mat,
                );
            }
            let count = b.rng.random_range(1..6);
            // Clutter within the axis-aligned box inscribed in the rotated top.
            let r = hx.min(hy) * 0.7;
            b.clutter([c.x - r, c.y - r], [c.x + r, c.y + r], top_z, count, &pool);
        }

        // Low furniture and things on the floor: boxes, stools, bins, balls.
        let n_floor = b.rng.random_range(2..7);
        for _ in 0..n_floor {
            let m = b.object_material(&pool);
            let kind = b.rng.random_range(0..4);
            match kind {
                0 | 1 => {
                    let half = Vector3::new(
                        b.rng.random_range(0.1..0.45f32),
                        b.rng.random_range(0.1..0.45f32),
                        b.rng.random_range(0.1..0.45f32),
                    );
                    let yaw = b.rng.random_range(0.0..std::f32::consts::PI);
                    if let Some(c) = b.place(
                        half.x,
                        half.y,
                        yaw,
                        ([0.1, 0.1], [size.x - 0.1, size.y - 0.1]),
                        half.z,
                    ) {
                        b.push(
                            Shape::Cuboid {
                                center: c,
                                half,
                                yaw,
                            },
                            m,
                        );
                    }
                }
                2 => {
                    let radius = b.rng.random_range(0.1..0.3f32);
                    let half_height = b.rng.random_range(0.1..0.4f32);
                    if let Some(c) = b.place(
                        radius,
                        radius,
                        0.0,
                        ([0.1, 0.1], [size.x - 0.1, size.y - 0.1]),
                        half_height,
                    ) {
                        b.push(
                            Shape::Cylinder {
                                center: c,
                                radius,
                                half_height,
                            },
                            m,
                        );
                    }
                }
                _ => {
                    let radius = b.rng.random_range(0.1..0.3f32);
                    if let Some(c) = b.place(
                        radius,
                        radius,
                        0.0,
                        ([0.1, 0.1], [size.x - 0.1, size.y - 0.1]),
                        radius,
                    ) {
                        b.push(Shape::Sphere { center: c, radius }, m);
                    }
                }
            }
        }

        // Ceiling lights.
        let n_lights = b.rng.random_range(2..4);
        let mut lights = Vec::with_capacity(n_lights);
        for _ in 0..n_lights {
            let warm = b.rng.random_range(-0.15..0.15f32);
            lights.push(Light {
                position: Vector3::new(
                    b.rng.random_range(0.5..size.x - 0.5),
                    b.rng.random_range(0.5..size.y - 0.5),
                    size.z - 0.15,
                ),
                intensity: b.rng.random_range(1.5..4.0),
                color: [1.0 + warm, 1.0, 1.0 - warm],
            });
        }
        let ambient = b.rng.random_range(0.12..0.3);

        let top = (size.z - 0.6).clamp(1.3, 1.75);
        let camera_region = (
            Vector3::new(0.9, 0.9, 1.25),
            Vector3::new(size.x - 0.9, size.y - 0.9, top),
        );
        let target_region = (
            Vector3::new(0.3, 0.3, 0.2),
            Vector3::new(size.x - 0.3, size.y - 0.3, 1.6),
        );
        Ok(Scene {
            seed,
            size,
            room_materials,
            objects: b.objects,
            lights,
            ambient,
            materials: b.materials,
            textures: b.textures,
            camera_region,
            target_region,
        })
    }

    /// Distance from `p` to the nearest object's bounding box (metres; `inf` when the
    /// room is empty). Used to keep the camera clear of furniture.
    pub fn clearance(&self, p: &Vector3<f32>) -> f32 {
        self.objects
            .iter()
            .map(|o| {
                let (lo, hi) = o.shape.bounds();
                let d = Vector3::new(
                    (lo.x - p.x).max(p.x - hi.x).max(0.0),
                    (lo.y - p.y).max(p.y - hi.y).max(0.0),
                    (lo.z - p.z).max(p.z - hi.z).max(0.0),
                );
                d.norm()
            })
            .fold(f32::INFINITY, f32::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> SceneConfig {
        SceneConfig {
            texture_size: 32,
            ..SceneConfig::default()
        }
    }

    #[test]
    fn same_seed_same_scene() {
        let a = Scene::generate(7, &small(), None).unwrap();
        let b = Scene::generate(7, &small(), None).unwrap();
        assert_eq!(a.objects, b.objects);
        assert_eq!(a.lights, b.lights);
        assert_eq!(a.materials, b.materials);
        let c = Scene::generate(8, &small(), None).unwrap();
        assert_ne!(a.objects, c.objects);
    }

    #[test]
    fn objects_stay_in_the_room_and_clear_of_the_camera_region() {
        for seed in 0..20 {
            let s = Scene::generate(seed, &small(), None).unwrap();
            assert!(
                s.objects.len() >= 4,
                "seed {seed}: only {} objects",
                s.objects.len()
            );
            let (cmin, cmax) = s.camera_region;
            assert!(cmin.iter().zip(cmax.iter()).all(|(a, b)| a < b));
            for o in &s.objects {
                let (lo, hi) = o.shape.bounds();
                assert!(lo.iter().all(|v| *v >= -1e-4), "seed {seed}: {o:?}");
                assert!(hi.iter().zip(s.size.iter()).all(|(h, m)| *h <= *m + 1e-4));
                assert!(o.material < s.materials.len());
                // Nothing intrudes into the camera region.
                let intrudes = (0..3).all(|k| lo[k] < cmax[k] && hi[k] > cmin[k]);
                assert!(
                    !intrudes,
                    "seed {seed}: {o:?} intrudes into {cmin:?}..{cmax:?}"
                );
            }
            for m in &s.materials {
                assert!(m.texture < s.textures.len());
            }
        }
    }

    #[test]
    fn rejects_bad_configs() {
        let cfg = SceneConfig {
            texture_count: 2,
            ..small()
        };
        assert!(Scene::generate(1, &cfg, None).is_err());
        let cfg = SceneConfig {
            photo_fraction: 1.5,
            ..small()
        };
        assert!(Scene::generate(1, &cfg, None).is_err());
    }
}
