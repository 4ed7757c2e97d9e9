//! The synthetic RGB-D renderer: procedurally generated rooms ray cast from handheld
//! trajectories, with exact poses, Lambertian shading under a few point lights,
//! exposure and lighting changes between frames and a structured-light sensor model.
//!
//! - [`scene`]: rooms, furniture, objects, lights and the camera's free region;
//! - [`texture`]: procedural and photographic textures baked into mip-mapped tiles;
//! - [`raycast`]: ray-primitive intersections with per-frame constants;
//! - [`noise`]: the depth sensor model (Nguyen et al. 2012) and colour noise;
//! - [`trajectory`]: handheld camera motion and its 20-frame motion statistics;
//! - [`lighting`]: per-frame exposure, white balance and light gains.
//!
//! A frame is rendered by [`render_frame`], row-parallel with rayon. Every random draw
//! comes from a generator seeded by (frame seed, row), so the output is byte-identical
//! for a seed whatever the thread count. Depth is z-depth in metres (`0` = invalid), as
//! the loaders return it; colour is 8-bit RGB.
//!
//! ```
//! use anchorreg_rgbd::render::{RenderSettings, SyntheticSequence, SequenceConfig};
//!
//! let settings = RenderSettings::square(32).unwrap();
//! let config = SequenceConfig { texture_size: 16, ..SequenceConfig::default() };
//! let seq = SyntheticSequence::generate(7, 3, &settings, &config, None).unwrap();
//! let frame = seq.frame(0).unwrap();
//! assert_eq!(frame.depth.len(), 32 * 32);
//! assert!(frame.pose.is_some());
//! ```

pub mod lighting;
pub mod noise;
pub mod raycast;
pub mod scene;
pub mod texture;
pub mod trajectory;

use std::sync::OnceLock;

use anchorreg_geometry::{PinholeCamera, Se3};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use lighting::FrameLighting;
pub use noise::SensorNoise;
pub use scene::{Scene, SceneConfig};
pub use texture::PhotoLibrary;
pub use trajectory::{MotionStats, TrajectoryConfig, motion_statistics};

use crate::{Clip, RgbdError, RgbdFrame};
use noise::{PixelRng, splitmix};
use raycast::PreparedScene;

/// Camera, sensor and range settings of a rendered sequence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RenderSettings {
    /// Intrinsics and image size.
    pub camera: PinholeCamera,
    /// The sensor model.
    pub noise: SensorNoise,
    /// Nearest valid depth, metres.
    pub min_depth: f32,
    /// Farthest valid depth, metres.
    pub max_depth: f32,
    /// Scale of the exposure and lighting drifts between frames (`0` = constant).
    pub lighting_variation: f64,
    /// Brightness fall-off towards the image corners (`0` = none).
    pub vignetting: f32,
}

impl RenderSettings {
    /// A Kinect-like camera of `width x height` pixels: the field of view of a
    /// 640x480 image with `fx = fy = 525`, i.e. `fx = 525 width / 640`,
    /// `fy = 525 height / 480`, the principal point at the image centre. A square size
    /// therefore matches real 640x480 frames resized to that square.
    pub fn kinect(width: u32, height: u32) -> Result<Self, RgbdError> {
        let camera = PinholeCamera::new(
            525.0 * f64::from(width) / 640.0,
            525.0 * f64::from(height) / 480.0,
            (f64::from(width) - 1.0) / 2.0,
            (f64::from(height) - 1.0) / 2.0,
            width,
            height,
        )
        .map_err(|source| RgbdError::Geometry {
            context: format!("render camera {width}x{height}"),
            source,
        })?;
        Ok(Self {
            camera,
            noise: SensorNoise::kinect(),
            min_depth: 0.4,
            max_depth: 6.0,
            lighting_variation: 1.0,
            vignetting: 0.25,
        })
    }

    /// [`Self::kinect`] at `size x size` pixels.
    pub fn square(size: u32) -> Result<Self, RgbdError> {
        Self::kinect(size, size)
    }

    /// The same settings with every sensor-noise effect off.
    pub fn without_noise(mut self) -> Self {
        self.noise = SensorNoise::none();
        self
    }

    /// Checks the range, the noise parameters and the image size.
    pub fn validate(&self) -> Result<(), RgbdError> {
        self.noise.validate()?;
        if !(self.min_depth.is_finite()
            && self.max_depth.is_finite()
            && self.min_depth >= 0.0
            && self.min_depth < self.max_depth)
        {
            return Err(RgbdError::InvalidArgument {
                reason: format!(
                    "depth range [{}, {}] must be finite, non-negative and increasing",
                    self.min_depth, self.max_depth
                ),
            });
        }
        let lighting_ok = self.lighting_variation.is_finite() && self.lighting_variation >= 0.0;
        let vignetting_ok = self.vignetting.is_finite() && (0.0..1.0).contains(&self.vignetting);
        if !(lighting_ok && vignetting_ok) {
            return Err(RgbdError::InvalidArgument {
                reason: format!(
                    "lighting_variation {} must be >= 0 and vignetting {} in [0, 1)",
                    self.lighting_variation, self.vignetting
                ),
            });
        }
        let c = &self.camera;
        if c.width == 0 || c.height == 0 || c.width > 8192 || c.height > 8192 {
            return Err(RgbdError::InvalidArgument {
                reason: format!("image size {}x{} is outside 1..=8192", c.width, c.height),
            });
        }
        let focal_ok = c.fx.is_finite() && c.fy.is_finite() && c.fx > 0.0 && c.fy > 0.0;
        if !(focal_ok && c.cx.is_finite() && c.cy.is_finite()) {
            return Err(RgbdError::InvalidArgument {
                reason: format!("bad intrinsics {c:?}"),
            });
        }
        Ok(())
    }
}

/// A rendered image pair.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedFrame {
    /// Row-major RGB, `3 * width * height` bytes.
    pub color: Vec<u8>,
    /// Row-major z-depth in metres, `0.0` where invalid.
    pub depth: Vec<f32>,
}

/// Tone curve: linear radiance to 8-bit sRGB-like values (gamma 1/2.2), indexed by the
/// square root of the radiance for resolution in the shadows.
fn tone_lut() -> &'static [u8; 4097] {
    static LUT: OnceLock<[u8; 4097]> = OnceLock::new();
    LUT.get_or_init(|| {
        let mut lut = [0u8; 4097];
        for (i, v) in lut.iter_mut().enumerate() {
            let s = i as f64 / 4096.0;
            *v = (255.0 * (s * s).powf(1.0 / 2.2)).round() as u8;
        }
        lut
    })
}

#[inline]
fn tone(c: f32) -> f32 {
    let idx = (c.max(0.0).sqrt() * 4096.0).min(4096.0) as usize;
    tone_lut()[idx] as f32
}

/// Renders one frame of `scene` from camera-to-world pose `t_wc` under `lighting`.
/// `frame_seed` drives every random effect of the sensor model. Fails when the settings
/// are invalid, the lighting does not match the scene's lights, or the camera is not
/// inside the room.
pub fn render_frame(
    scene: &Scene,
    t_wc: &Se3,
    lighting: &FrameLighting,
    settings: &RenderSettings,
    frame_seed: u64,
) -> Result<RenderedFrame, RgbdError> {
    settings.validate()?;
    if lighting.light_gains.len() != scene.lights.len() {
        return Err(RgbdError::InvalidArgument {
            reason: format!(
                "lighting has {} light gains for a scene with {} lights",
                lighting.light_gains.len(),
                scene.lights.len()
            ),
        });
    }
    let cam = &settings.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let (fx, fy, cx, cy) = (cam.fx as f32, cam.fy as f32, cam.cx as f32, cam.cy as f32);
    let origin: Vector3<f32> = t_wc.translation.map(|v| v as f32);
    let r_wc: Matrix3<f32> = t_wc.rotation.matrix().map(|v| v as f32);
    if !origin.iter().all(|v| v.is_finite())
        || (0..3).any(|k| origin[k] <= 0.0 || origin[k] >= scene.size[k])
    {
        return Err(RgbdError::InvalidArgument {
            reason: format!(
                "camera centre {:?} is not inside the room [0, {:?}]",
                t_wc.translation,
                scene.size.as_slice()
            ),
        });
    }
    let prepared = PreparedScene::new(scene, origin, &r_wc, [fx, fy, cx, cy], w, h);
    let noise = &settings.noise;
    let col0: Vector3<f32> = r_wc.column(0).into_owned();
    let col1: Vector3<f32> = r_wc.column(1).into_owned();
    let col2: Vector3<f32> = r_wc.column(2).into_owned();
    let lights: Vec<(Vector3<f32>, [f32; 3])> = scene
        .lights
        .iter()
        .zip(&lighting.light_gains)
        .map(|(l, g)| {
            let i = l.intensity * g;
            (l.position, [i * l.color[0], i * l.color[1], i * l.color[2]])
        })
        .collect();
    let ambient = scene.ambient * lighting.ambient_gain;
    let gain = [
        lighting.exposure * lighting.white_balance[0],
        lighting.exposure * lighting.white_balance[1],
        lighting.exposure * lighting.white_balance[2],
    ];
    let inv_r2 = 1.0 / (cx * cx + cy * cy).max(1.0);
    let surface_seed = scene.seed as u32 ^ (scene.seed >> 32) as u32;
    let rng = PixelRng::new(splitmix(frame_seed ^ 0xC010_0C01));

    let mut color = vec![0u8; 3 * w * h];
    let mut depth = vec![0.0f32; w * h];
    let mut cosines = vec![1.0f32; w * h];
    color
        .par_chunks_mut(3 * w)
        .zip(depth.par_chunks_mut(w))
        .zip(cosines.par_chunks_mut(w))
        .enumerate()
        .for_each(|(v, ((crow, drow), cosrow))| {
            let mut candidates = Vec::with_capacity(scene.objects.len());
            prepared.row_candidates(v, &mut candidates);
            let dcy = (v as f32 - cy) / fy;
            let base = col1 * dcy + col2;
            let dv2 = (v as f32 - cy) * (v as f32 - cy);
            for u in 0..w {
                let dcx = (u as f32 - cx) / fx;
                let d = base + col0 * dcx;
                let Some(hit) = prepared.cast(&d, u, &candidates) else {
                    continue;
                };
                let material = &scene.materials[hit.material];
                let tex = &scene.textures[material.texture];
                let dn = d.norm();
                let cos_inc = (hit.normal.dot(&d) / dn).abs();
                // A per-surface offset into the tile (multiply-shift instead of a modulo).
                let size = tex.size() as u64;
                let offset = |k: i32| {
                    ((texture::hash3(hit.surface as i32, k, surface_seed) as u64 * size) >> 32)
                        as f32
                };
                let (ou, ov) = (offset(1), offset(2));
                let inv_texel = 1.0 / material.texel_size;
                let footprint = hit.t * dn / (fx * cos_inc.max(0.25)) * inv_texel;
                let albedo = tex.sample(
                    hit.uv[0] * inv_texel + ou,
                    hit.uv[1] * inv_texel + ov,
                    footprint,
                );
                let p = origin + d * hit.t;
                let mut radiance = [
                    albedo[0] * ambient,
                    albedo[1] * ambient,
                    albedo[2] * ambient,
                ];
                for (lp, li) in &lights {
                    let to_light = lp - p;
                    let dist2 = to_light.norm_squared().max(1e-4);
                    let inv_dist = 1.0 / dist2.sqrt();
                    let l = to_light * inv_dist;
                    let ndl = hit.normal.dot(&l);
                    if ndl <= 0.0 {
                        continue;
                    }
                    let e = ndl / dist2;
                    for c in 0..3 {
                        radiance[c] += albedo[c] * li[c] * e;
                    }
                    if material.specular > 0.0 {
                        // Blinn-Phong highlight: half vector of light and view.
                        let half = (l - d / dn).normalize();
                        let s = hit.normal.dot(&half).max(0.0).powi(32) * material.specular / dist2;
                        for c in 0..3 {
                            radiance[c] += 0.5 * li[c] * s;
                        }
                    }
                }
                let du = u as f32 - cx;
                let vig = 1.0 - settings.vignetting * (du * du + dv2) * inv_r2;
                for c in 0..3 {
                    let mut value = tone(radiance[c] * gain[c] * vig);
                    if noise.color_sigma > 0.0 {
                        let sigma = (noise.color_sigma * noise.color_sigma + 0.02 * value).sqrt();
                        value += sigma * rng.gaussian(v * w + u, c as u64);
                    }
                    crow[3 * u + c] = (value + 0.5).clamp(0.0, 255.0) as u8;
                }
                let luminance = 0.2126 * albedo[0] + 0.7152 * albedo[1] + 0.0722 * albedo[2];
                cosrow[u] = cos_inc;
                let lost = noise.holes
                    && noise.dropout(
                        cos_inc,
                        luminance,
                        material.specular,
                        rng.uniform(v * w + u, 3),
                    );
                drow[u] = if lost { 0.0 } else { hit.t };
            }
        });
    let depth = noise.apply_depth(
        &depth,
        &cosines,
        w,
        fx,
        (settings.min_depth, settings.max_depth),
        splitmix(frame_seed ^ 0xDE97_0000),
    );
    Ok(RenderedFrame { color, depth })
}

/// The seed of scene `index` of a set rendered with seed `base`.
pub fn scene_seed(base: u64, index: u64) -> u64 {
    splitmix(base ^ splitmix(index.wrapping_add(0x5EED)))
}

/// Scene and motion settings of a generated sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceConfig {
    /// Side of the baked texture tiles, texels.
    pub texture_size: usize,
    /// The handheld motion model.
    pub trajectory: TrajectoryConfig,
}

impl Default for SequenceConfig {
    fn default() -> Self {
        Self {
            texture_size: SceneConfig::default().texture_size,
            trajectory: TrajectoryConfig::default(),
        }
    }
}

impl SequenceConfig {
    /// Defaults with textures as fine as an image of `width x height` needs: 256-texel
    /// tiles up to 320 pixels, 512 above (the tiles cover the same area either way).
    pub fn for_image(width: u32, height: u32) -> Self {
        Self {
            texture_size: if width.max(height) <= 320 { 256 } else { 512 },
            ..Self::default()
        }
    }
}

/// A synthetic sequence: a scene, a trajectory and the lighting of every frame, all
/// derived from one seed. Frames are rendered on demand by [`SyntheticSequence::frame`].
#[derive(Debug, Clone)]
pub struct SyntheticSequence {
    /// The sequence seed.
    pub seed: u64,
    /// The room.
    pub scene: Scene,
    /// Camera-to-world pose `T_wc` of each frame.
    pub poses: Vec<Se3>,
    /// Lighting of each frame.
    pub lighting: Vec<FrameLighting>,
    /// Camera and sensor settings.
    pub settings: RenderSettings,
    /// Frame rate of the trajectory, frames per second.
    pub fps: f64,
}

impl SyntheticSequence {
    /// Generates the scene, trajectory and lighting of a `frames`-frame sequence from
    /// `seed` (textures from `photos` where given). Fails on invalid settings or zero
    /// frames.
    pub fn generate(
        seed: u64,
        frames: usize,
        settings: &RenderSettings,
        config: &SequenceConfig,
        photos: Option<&PhotoLibrary>,
    ) -> Result<Self, RgbdError> {
        settings.validate()?;
        if frames == 0 {
            return Err(RgbdError::InvalidArgument {
                reason: "a sequence needs at least one frame".into(),
            });
        }
        let scene_config = SceneConfig {
            texture_size: config.texture_size,
            ..SceneConfig::default()
        };
        let scene = Scene::generate(splitmix(seed ^ 0x5CE4E), &scene_config, photos)?;
        let poses =
            trajectory::handheld(&scene, frames, splitmix(seed ^ 0x7EA1), &config.trajectory)?;
        let lighting = lighting::schedule(
            scene.lights.len(),
            frames,
            splitmix(seed ^ 0x116E7),
            settings.lighting_variation,
        );
        Ok(Self {
            seed,
            scene,
            poses,
            lighting,
            settings: *settings,
            fps: config.trajectory.fps,
        })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Whether the sequence has no frame.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Renders frame `k` as an [`RgbdFrame`] named `frame-XXXXXX` with its exact pose
    /// and a timestamp of `k / fps` seconds.
    pub fn frame(&self, k: usize) -> Result<RgbdFrame, RgbdError> {
        let (Some(pose), Some(lighting)) = (self.poses.get(k), self.lighting.get(k)) else {
            return Err(RgbdError::InvalidArgument {
                reason: format!("frame {k} of a {}-frame sequence", self.len()),
            });
        };
        let frame_seed = splitmix(self.seed ^ splitmix(k as u64 ^ 0xF4A3E));
        let r = render_frame(&self.scene, pose, lighting, &self.settings, frame_seed)?;
        Ok(RgbdFrame {
            color: r.color,
            depth: r.depth,
            camera: self.settings.camera,
            pose: Some(*pose),
            timestamp: k as f64 / self.fps,
            name: format!("frame-{k:06}"),
        })
    }

    /// Renders the frames at `indices` as a clip.
    pub fn clip(&self, indices: &[usize]) -> Result<Clip, RgbdError> {
        let frames = indices
            .iter()
            .map(|&k| self.frame(k))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Clip { frames })
    }
}
