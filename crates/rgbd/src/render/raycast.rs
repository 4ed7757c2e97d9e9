//! Ray casting against the scene's analytic primitives: the room box seen from inside,
//! yawed boxes (slab test in the box frame), spheres and vertical cylinders.
//!
//! All rays of a frame leave the camera centre `o`, so everything that depends on `o`
//! alone is computed once per frame in [`PreparedScene`]. A ray is `o + t d` with the
//! camera-frame direction `d_c = ((u - cx) / fx, (v - cy) / fy, 1)` rotated into the
//! world: because `d_c` has unit `z`, the hit parameter `t` IS the z-depth of the hit.
//! Each primitive also gets a conservative pixel rectangle (projected bounding-box
//! corners), so a pixel only tests the primitives that can cover it.

use nalgebra::{Matrix3, Vector3};

use super::scene::{Scene, Shape};

/// The nearest surface along a ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Ray parameter; with a unit-`z` camera direction this is the z-depth, metres.
    pub t: f32,
    /// Unit surface normal in the world, facing the camera.
    pub normal: Vector3<f32>,
    /// Surface coordinates of the hit, metres (for texturing).
    pub uv: [f32; 2],
    /// Material index into [`Scene::materials`].
    pub material: usize,
    /// An id of the surface (object and face), to give each surface its own texture
    /// offset.
    pub surface: u32,
}

/// A primitive with its per-frame constants.
#[derive(Debug, Clone, Copy)]
enum Prepared {
    Cuboid {
        /// `(cos yaw, sin yaw)`.
        rot: (f32, f32),
        /// Camera centre in the box frame.
        local_origin: Vector3<f32>,
        half: Vector3<f32>,
    },
    Sphere {
        /// `o - c`.
        oc: Vector3<f32>,
        /// `|o - c|^2 - r^2`.
        c_term: f32,
        radius: f32,
    },
    Cylinder {
        oc: Vector3<f32>,
        /// `|oc_xy|^2 - r^2`.
        c_term: f32,
        radius: f32,
        half_height: f32,
    },
}

#[derive(Debug, Clone, Copy)]
struct PreparedObject {
    prim: Prepared,
    material: usize,
    /// Inclusive pixel rectangle `[u0, u1] x [v0, v1]` the primitive can cover.
    rect: [i32; 4],
}

/// The scene as seen from one camera pose: per-frame constants of every primitive and
/// its pixel rectangle.
#[derive(Debug, Clone)]
pub struct PreparedScene {
    origin: Vector3<f32>,
    room: Vector3<f32>,
    room_materials: [usize; 6],
    objects: Vec<PreparedObject>,
}

/// Smallest accepted hit parameter (guards against self-hits and the camera plane).
const T_MIN: f32 = 1e-4;

impl PreparedScene {
    /// Prepares `scene` for a camera at `origin` with camera-to-world rotation `r_wc`
    /// and the given intrinsics and image size.
    pub fn new(
        scene: &Scene,
        origin: Vector3<f32>,
        r_wc: &Matrix3<f32>,
        intrinsics: [f32; 4],
        width: usize,
        height: usize,
    ) -> Self {
        let r_cw = r_wc.transpose();
        let [fx, fy, cx, cy] = intrinsics;
        let full = [0, width as i32 - 1, 0, height as i32 - 1];
        let objects = scene
            .objects
            .iter()
            .map(|o| {
                let prim = match o.shape {
                    Shape::Cuboid { center, half, yaw } => {
                        let (s, c) = yaw.sin_cos();
                        let rel = origin - center;
                        Prepared::Cuboid {
                            rot: (c, s),
                            local_origin: Vector3::new(
                                c * rel.x + s * rel.y,
                                -s * rel.x + c * rel.y,
                                rel.z,
                            ),
                            half,
                        }
                    }
                    Shape::Sphere { center, radius } => {
                        let oc = origin - center;
                        Prepared::Sphere {
                            oc,
                            c_term: oc.norm_squared() - radius * radius,
                            radius,
                        }
                    }
                    Shape::Cylinder {
                        center,
                        radius,
                        half_height,
                    } => {
                        let oc = origin - center;
                        Prepared::Cylinder {
                            oc,
                            c_term: oc.x * oc.x + oc.y * oc.y - radius * radius,
                            radius,
                            half_height,
                        }
                    }
                };
                let rect = screen_rect(&o.shape, &origin, &r_cw, [fx, fy, cx, cy], full);
                PreparedObject {
                    prim,
                    material: o.material,
                    rect,
                }
            })
            .collect();
        Self {
            origin,
            room: scene.size,
            room_materials: scene.room_materials,
            objects,
        }
    }

    /// Indices of the objects whose pixel rectangle covers row `v`, written into `out`.
    pub fn row_candidates(&self, v: usize, out: &mut Vec<u32>) {
        out.clear();
        let v = v as i32;
        for (i, o) in self.objects.iter().enumerate() {
            if o.rect[2] <= v && v <= o.rect[3] && o.rect[0] <= o.rect[1] {
                out.push(i as u32);
            }
        }
    }

    /// The nearest hit of the ray `origin + t d` (world direction `d`) at pixel column
    /// `u`, testing the room and the `candidates` of the pixel's row. A ray from inside
    /// the room always hits the room box, so this always returns a hit for a camera
    /// inside the room; `None` means the camera is outside it.
    #[inline]
    pub fn cast(&self, d: &Vector3<f32>, u: usize, candidates: &[u32]) -> Option<Hit> {
        let mut best = self.room_hit(d)?;
        let u = u as i32;
        for &i in candidates {
            let o = &self.objects[i as usize];
            if u < o.rect[0] || u > o.rect[1] {
                continue;
            }
            if let Some(mut h) = intersect(&o.prim, d, best.t) {
                h.material = o.material;
                h.surface = h.surface.wrapping_add(8 * (i + 1));
                best = h;
            }
        }
        Some(best)
    }

    /// The exit point of the ray through the room box.
    #[inline]
    fn room_hit(&self, d: &Vector3<f32>) -> Option<Hit> {
        let o = &self.origin;
        if (0..3).any(|k| o[k] <= 0.0 || o[k] >= self.room[k]) {
            return None;
        }
        let mut best_t = f32::INFINITY;
        let mut face = 0usize;
        for k in 0..3 {
            if d[k] > 0.0 {
                let t = (self.room[k] - o[k]) / d[k];
                if t < best_t {
                    best_t = t;
                    face = 2 * k + 1;
                }
            } else if d[k] < 0.0 {
                let t = -o[k] / d[k];
                if t < best_t {
                    best_t = t;
                    face = 2 * k;
                }
            }
        }
        if !best_t.is_finite() {
            return None;
        }
        let axis = face / 2;
        let mut normal = Vector3::zeros();
        normal[axis] = if face % 2 == 1 { -1.0 } else { 1.0 };
        let p = o + d * best_t;
        let uv = match axis {
            0 => [p.y, p.z],
            1 => [p.x, p.z],
            _ => [p.x, p.y],
        };
        Some(Hit {
            t: best_t,
            normal,
            uv,
            material: self.room_materials[face],
            surface: face as u32,
        })
    }
}

/// The hit of ray `d` with a prepared primitive nearer than `t_max`, if any; `material`
/// is left for the caller, `surface` holds the face number.
#[inline]
fn intersect(prim: &Prepared, d: &Vector3<f32>, t_max: f32) -> Option<Hit> {
    match *prim {
        Prepared::Cuboid {
            rot: (c, s),
            local_origin: o,
            half,
        } => {
            let dl = Vector3::new(c * d.x + s * d.y, -s * d.x + c * d.y, d.z);
            let mut t_near = f32::NEG_INFINITY;
            let mut t_far = f32::INFINITY;
            let mut axis = 0usize;
            for k in 0..3 {
                if dl[k].abs() < 1e-12 {
                    if o[k].abs() > half[k] {
                        return None;
                    }
                    continue;
                }
                let inv = 1.0 / dl[k];
                let mut t0 = (-half[k] - o[k]) * inv;
                let mut t1 = (half[k] - o[k]) * inv;
                if t0 > t1 {
                    std::mem::swap(&mut t0, &mut t1);
                }
                if t0 > t_near {
                    t_near = t0;
                    axis = k;
                }
                t_far = t_far.min(t1);
            }
            if t_near > t_far || t_near < T_MIN || t_near >= t_max {
                return None;
            }
            let p = o + dl * t_near;
            let sign = if dl[axis] > 0.0 { -1.0 } else { 1.0 };
            let mut nl = Vector3::zeros();
            nl[axis] = sign;
            // Back to the world: rotate by +yaw.
            let normal = Vector3::new(c * nl.x - s * nl.y, s * nl.x + c * nl.y, nl.z);
            let uv = match axis {
                0 => [p.y + half.y, p.z + half.z],
                1 => [p.x + half.x, p.z + half.z],
                _ => [p.x + half.x, p.y + half.y],
            };
            Some(Hit {
                t: t_near,
                normal,
                uv,
                material: 0,
                surface: (2 * axis + usize::from(sign > 0.0)) as u32,
            })
        }
        Prepared::Sphere { oc, c_term, radius } => {
            let a = d.norm_squared();
            let b = oc.dot(d);
            let disc = b * b - a * c_term;
            if disc < 0.0 {
                return None;
            }
            let t = (-b - disc.sqrt()) / a;
            if t < T_MIN || t >= t_max {
                return None;
            }
            let n = (oc + d * t) / radius;
            let uv = [
                n.y.atan2(n.x) * radius,
                n.z.clamp(-1.0, 1.0).acos() * radius,
            ];
            Some(Hit {
                t,
                normal: n,
                uv,
                material: 0,
                surface: 0,
            })
        }
        Prepared::Cylinder {
            oc,
            c_term,
            radius,
            half_height,
        } => {
            let mut best: Option<Hit> = None;
            let mut limit = t_max;
            let a = d.x * d.x + d.y * d.y;
            if a > 1e-12 {
                let b = oc.x * d.x + oc.y * d.y;
                let disc = b * b - a * c_term;
                if disc >= 0.0 {
                    let t = (-b - disc.sqrt()) / a;
                    let z = oc.z + t * d.z;
                    if t >= T_MIN && t < limit && z.abs() <= half_height {
                        let px = oc.x + t * d.x;
                        let py = oc.y + t * d.y;
                        limit = t;
                        best = Some(Hit {
                            t,
                            normal: Vector3::new(px / radius, py / radius, 0.0),
                            uv: [py.atan2(px) * radius, z + half_height],
                            material: 0,
                            surface: 0,
                        });
                    }
                }
            }
            if d.z.abs() > 1e-12 {
                // The cap facing the camera.
                let (cap, nz) = if oc.z > half_height {
                    (half_height, 1.0)
                } else if oc.z < -half_height {
                    (-half_height, -1.0)
                } else {
                    return best;
                };
                let t = (cap - oc.z) / d.z;
                if t >= T_MIN && t < limit {
                    let px = oc.x + t * d.x;
                    let py = oc.y + t * d.y;
                    if px * px + py * py <= radius * radius {
                        best = Some(Hit {
                            t,
                            normal: Vector3::new(0.0, 0.0, nz),
                            uv: [px + radius, py + radius],
                            material: 0,
                            surface: 1,
                        });
                    }
                }
            }
            best
        }
    }
}

/// Conservative inclusive pixel rectangle of a shape's bounding box; the full image
/// when a corner lies behind (or nearly on) the camera plane, an empty one when the
/// box is entirely behind the camera.
fn screen_rect(
    shape: &Shape,
    origin: &Vector3<f32>,
    r_cw: &Matrix3<f32>,
    k: [f32; 4],
    full: [i32; 4],
) -> [i32; 4] {
    let [fx, fy, cx, cy] = k;
    let corners: Vec<Vector3<f32>> = match *shape {
        Shape::Cuboid { center, half, yaw } => {
            let (s, c) = yaw.sin_cos();
            let mut v = Vec::with_capacity(8);
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    for sz in [-1.0, 1.0] {
                        let (lx, ly) = (sx * half.x, sy * half.y);
                        v.push(
                            center + Vector3::new(c * lx - s * ly, s * lx + c * ly, sz * half.z),
                        );
                    }
                }
            }
            v
        }
        _ => {
            let (lo, hi) = shape.bounds();
            let mut v = Vec::with_capacity(8);
            for x in [lo.x, hi.x] {
                for y in [lo.y, hi.y] {
                    for z in [lo.z, hi.z] {
                        v.push(Vector3::new(x, y, z));
                    }
                }
            }
            v
        }
    };
    const NEAR: f32 = 1e-3;
    let cam: Vec<Vector3<f32>> = corners.iter().map(|p| r_cw * (p - origin)).collect();
    if cam.iter().all(|p| p.z <= NEAR) {
        return [0, -1, 0, -1];
    }
    // Clip at the near plane: the corners in front plus the near-plane crossings of
    // every corner pair (edges and interior segments of the convex box) bound the
    // visible part.
    let mut points: Vec<Vector3<f32>> = cam.iter().copied().filter(|p| p.z > NEAR).collect();
    for (i, a) in cam.iter().enumerate() {
        for b in &cam[i + 1..] {
            if (a.z > NEAR) != (b.z > NEAR) {
                let s = (NEAR - a.z) / (b.z - a.z);
                points.push(a + (b - a) * s);
            }
        }
    }
    let (mut u0, mut u1, mut v0, mut v1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for p in &points {
        let p = Vector3::new(p.x, p.y, p.z.max(NEAR));
        let u = fx * p.x / p.z + cx;
        let v = fy * p.y / p.z + cy;
        u0 = u0.min(u);
        u1 = u1.max(u);
        v0 = v0.min(v);
        v1 = v1.max(v);
    }
    let clamp_u = |x: f32| (x.clamp(-1.0, full[1] as f32 + 1.0)) as i32;
    let clamp_v = |x: f32| (x.clamp(-1.0, full[3] as f32 + 1.0)) as i32;
    [
        clamp_u(u0.floor() - 1.0).max(0),
        clamp_u(u1.ceil() + 1.0).min(full[1]),
        clamp_v(v0.floor() - 1.0).max(0),
        clamp_v(v1.ceil() + 1.0).min(full[3]),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::scene::{Material, Object, SceneConfig};
    use approx::assert_relative_eq;

    fn empty_scene() -> Scene {
        let mut s = Scene::generate(
            1,
            &SceneConfig {
                texture_size: 16,
                texture_count: 4,
                photo_fraction: 0.0,
            },
            None,
        )
        .unwrap();
        s.objects.clear();
        s.size = Vector3::new(4.0, 5.0, 3.0);
        s.materials = vec![Material {
            texture: 0,
            texel_size: 0.01,
            specular: 0.0,
        }];
        s.room_materials = [0; 6];
        s
    }

    fn looking_along_x() -> Matrix3<f32> {
        // Camera x = world -y, camera y = world -z, camera z = world +x.
        Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0)
    }

    #[test]
    fn room_walls_from_inside() {
        let s = empty_scene();
        let o = Vector3::new(1.0, 2.0, 1.5);
        let p = PreparedScene::new(
            &s,
            o,
            &looking_along_x(),
            [100.0, 100.0, 32.0, 32.0],
            64,
            64,
        );
        let h = p.cast(&Vector3::new(1.0, 0.0, 0.0), 0, &[]).unwrap();
        assert_relative_eq!(h.t, 3.0, epsilon = 1e-6);
        assert_relative_eq!(h.normal, Vector3::new(-1.0, 0.0, 0.0));
        let h = p.cast(&Vector3::new(0.0, -0.5, -1.0), 0, &[]).unwrap();
        assert_relative_eq!(h.t, 1.5, epsilon = 1e-6);
        assert_eq!(h.surface, 4);
        // A camera outside the room sees nothing.
        let p = PreparedScene::new(
            &s,
            Vector3::new(-1.0, 2.0, 1.5),
            &looking_along_x(),
            [100.0, 100.0, 32.0, 32.0],
            64,
            64,
        );
        assert!(p.cast(&Vector3::new(1.0, 0.0, 0.0), 0, &[]).is_none());
    }

    #[test]
    fn primitives_hit_where_expected() {
        let mut s = empty_scene();
        s.objects = vec![
            Object {
                shape: Shape::Cuboid {
                    center: Vector3::new(3.0, 2.0, 1.5),
                    half: Vector3::new(0.2, 0.3, 0.4),
                    yaw: std::f32::consts::FRAC_PI_2,
                },
                material: 0,
            },
            Object {
                shape: Shape::Sphere {
                    center: Vector3::new(3.5, 2.6, 1.5),
                    radius: 0.2,
                },
                material: 0,
            },
            Object {
                shape: Shape::Cylinder {
                    center: Vector3::new(1.0, 4.0, 0.5),
                    radius: 0.25,
                    half_height: 0.5,
                },
                material: 0,
            },
        ];
        let o = Vector3::new(1.0, 2.0, 1.5);
        let p = PreparedScene::new(
            &s,
            o,
            &looking_along_x(),
            [100.0, 100.0, 32.0, 32.0],
            64,
            64,
        );
        let all = [0u32, 1, 2];
        // Yawed by 90 degrees the box's y half extent (0.3) faces the camera along x.
        let h = p.cast(&Vector3::new(1.0, 0.0, 0.0), 32, &all).unwrap();
        assert_relative_eq!(h.t, 1.7, epsilon = 1e-5);
        assert_relative_eq!(h.normal, Vector3::new(-1.0, 0.0, 0.0), epsilon = 1e-6);
        // The sphere's centre projects to column 32 - 100 * 0.6 / 2.5 = 8.
        let d = Vector3::new(1.0, 0.6 / 2.5, 0.0);
        let h = p.cast(&d, 8, &all).unwrap();
        let dist = (Vector3::new(3.5, 2.6, 1.5) - o).norm() - 0.2;
        assert_relative_eq!(h.t * d.norm(), dist, epsilon = 1e-5);
        // Straight down onto the cylinder's top cap from above.
        let p = PreparedScene::new(
            &s,
            Vector3::new(1.0, 4.0, 2.0),
            &Matrix3::from_columns(&[Vector3::x(), -Vector3::y(), -Vector3::z()]),
            [100.0, 100.0, 32.0, 32.0],
            64,
            64,
        );
        let h = p.cast(&Vector3::new(0.0, 0.0, -1.0), 32, &all).unwrap();
        assert_relative_eq!(h.t, 1.0, epsilon = 1e-6);
        assert_relative_eq!(h.normal, Vector3::new(0.0, 0.0, 1.0));
        // Sideways into the cylinder's wall.
        let p = PreparedScene::new(
            &s,
            Vector3::new(1.0, 3.0, 0.5),
            &Matrix3::from_columns(&[Vector3::x(), -Vector3::z(), Vector3::y()]),
            [100.0, 100.0, 32.0, 32.0],
            64,
            64,
        );
        let h = p.cast(&Vector3::new(0.0, 1.0, 0.0), 32, &all).unwrap();
        assert_relative_eq!(h.t, 0.75, epsilon = 1e-6);
        assert_relative_eq!(h.normal, Vector3::new(0.0, -1.0, 0.0), epsilon = 1e-6);
    }

    #[test]
    fn culling_never_drops_a_visible_primitive() {
        use rand::{Rng, SeedableRng};
        let mut s = empty_scene();
        s.objects = vec![
            Object {
                shape: Shape::Cuboid {
                    center: Vector3::new(2.0, 2.5, 1.0),
                    half: Vector3::new(0.8, 0.3, 1.0),
                    yaw: 0.4,
                },
                material: 0,
            },
            Object {
                shape: Shape::Cylinder {
                    center: Vector3::new(1.0, 1.0, 0.5),
                    radius: 0.3,
                    half_height: 0.5,
                },
                material: 0,
            },
            Object {
                shape: Shape::Sphere {
                    center: Vector3::new(3.0, 4.0, 1.0),
                    radius: 0.4,
                },
                material: 0,
            },
        ];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let k = [20.0, 20.0, 15.5, 15.5];
        let mut hits = 0;
        for _ in 0..40 {
            // Cameras close to the objects, so that boxes straddle the camera plane.
            let o = Vector3::new(
                rng.random_range(0.2..3.8f32),
                rng.random_range(0.2..4.8f32),
                rng.random_range(0.2..2.8f32),
            );
            let yaw: f32 = rng.random_range(0.0..std::f32::consts::TAU);
            let pitch: f32 = rng.random_range(-1.0..1.0);
            let f = Vector3::new(
                yaw.cos() * pitch.cos(),
                yaw.sin() * pitch.cos(),
                pitch.sin(),
            );
            let right = f.cross(&Vector3::z()).normalize();
            let down = f.cross(&right);
            let r = Matrix3::from_columns(&[right, down, f]);
            let p = PreparedScene::new(&s, o, &r, k, 32, 32);
            let mut cand = Vec::new();
            for v in 0..32 {
                p.row_candidates(v, &mut cand);
                for u in 0..32 {
                    let dc = Vector3::new((u as f32 - k[2]) / k[0], (v as f32 - k[3]) / k[1], 1.0);
                    let d = r * dc;
                    let Some(room) = p.room_hit(&d) else { continue };
                    let mut brute = room.t;
                    for obj in &p.objects {
                        if let Some(h) = intersect(&obj.prim, &d, brute) {
                            brute = h.t;
                        }
                    }
                    let culled = p.cast(&d, u, &cand).unwrap();
                    assert_eq!(culled.t, brute, "camera {o:?} pixel ({u}, {v})");
                    hits += usize::from(brute < room.t);
                }
            }
        }
        assert!(hits > 1000, "objects too rarely visible ({hits} pixels)");
    }

    #[test]
    fn screen_rects_are_conservative() {
        let mut s = empty_scene();
        s.objects = vec![Object {
            shape: Shape::Sphere {
                center: Vector3::new(3.0, 2.0, 1.5),
                radius: 0.3,
            },
            material: 0,
        }];
        let o = Vector3::new(1.0, 2.0, 1.5);
        let r = looking_along_x();
        let k = [100.0, 100.0, 32.0, 32.0];
        let p = PreparedScene::new(&s, o, &r, k, 64, 64);
        let mut cand = Vec::new();
        for v in 0..64 {
            p.row_candidates(v, &mut cand);
            for u in 0..64 {
                let dc = Vector3::new((u as f32 - k[2]) / k[0], (v as f32 - k[3]) / k[1], 1.0);
                let d = r * dc;
                let with = p.cast(&d, u, &cand).unwrap();
                let brute = p.cast(&d, u, &[]).unwrap();
                let direct = intersect(&p.objects[0].prim, &d, brute.t);
                match direct {
                    Some(h) => assert_relative_eq!(with.t, h.t),
                    None => assert_relative_eq!(with.t, brute.t),
                }
            }
        }
    }
}
