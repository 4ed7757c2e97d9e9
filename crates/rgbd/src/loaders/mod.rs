//! Dataset readers. Each opens a sequence directory into a [`Sequence`]: a list of frame
//! entries (file paths, pose, timestamp) built once, with images decoded only when frame
//! `k` is asked for, so a 5000-frame ScanNet scene costs a few hundred kilobytes until
//! it is read.
//!
//! - [`threedmatch`]: the 3DMatch / 7-Scenes / SUN3D layout (`frame-XXXXXX.*`).
//! - [`scannet`]: ScanNet as exported by its SensReader (`color/`, `depth/`, `pose/`,
//!   `intrinsic/`), colour resampled onto the depth grid.
//! - [`tum`]: TUM RGB-D (`rgb.txt`, `depth.txt`, `groundtruth.txt`, or a prepared
//!   `associations.txt`).
//!
//! [`logfile`] reads and writes the `.log` trajectory format of Redwood, Open3D and the
//! 3DMatch benchmark (`gt.log`), and converts its poses into the workspace's conventions.
//!
//! [`discover`] opens a directory of any of these layouts (or of several sequences)
//! without being told which.
//!
//! Every loaded [`RgbdFrame`] holds colour and depth in register on the depth image's
//! grid, depth in metres with `0.0` for invalid pixels, and the camera-to-world pose.

pub mod discover;
pub mod image_io;
pub mod logfile;
pub mod scannet;
pub mod text;
pub mod threedmatch;
pub mod tum;

use std::path::{Path, PathBuf};

use anchorreg_geometry::{PinholeCamera, Se3};
use rayon::prelude::*;

use crate::preprocess::{AxisMap, ColorFilter, resample_rgb};
use crate::{Clip, FramePair, RgbdError, RgbdFrame};

/// One frame of a sequence, before its images are read.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameEntry {
    /// The dataset's own number for the frame (the `XXXXXX` of `frame-XXXXXX`, ScanNet's
    /// `N`, the row of TUM's `rgb.txt`); pair lists refer to frames by it.
    pub frame_id: u64,
    /// A name for messages (`frame-003160`, `scene0707_00/15`, the TUM colour file stem).
    pub name: String,
    /// Colour image.
    pub color_path: PathBuf,
    /// Depth image.
    pub depth_path: PathBuf,
    /// Camera-to-world pose `T_wc`, where the dataset has one.
    pub pose: Option<Se3>,
    /// Seconds (TUM) or the frame id (datasets without a clock).
    pub timestamp: f64,
}

/// How a sequence's colour relates to its depth grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ColorRegistration {
    /// Colour and depth share one grid (3DMatch, TUM's registered depth): sizes must match.
    SameGrid,
    /// Colour has its own camera with the same optical centre and orientation as the
    /// depth camera (ScanNet: different sizes and intrinsics); it is resampled onto the
    /// depth grid through both intrinsics.
    Resample {
        /// The colour camera.
        color_camera: PinholeCamera,
    },
}

/// A lazily read RGB-D sequence: frame entries plus what is needed to decode one.
#[derive(Debug, Clone)]
pub struct Sequence {
    name: String,
    root: PathBuf,
    entries: Vec<FrameEntry>,
    camera: PinholeCamera,
    depth_scale: f32,
    registration: ColorRegistration,
}

impl Sequence {
    /// Builds a sequence from its parts. `camera` describes the depth grid (and the
    /// loaded frames); raw depth times `depth_scale` is metres. Fails with
    /// [`RgbdError::EmptySequence`] when `entries` is empty.
    pub fn new(
        name: String,
        root: PathBuf,
        entries: Vec<FrameEntry>,
        camera: PinholeCamera,
        depth_scale: f32,
        registration: ColorRegistration,
    ) -> Result<Self, RgbdError> {
        if entries.is_empty() {
            return Err(RgbdError::EmptySequence { path: root });
        }
        if !(depth_scale.is_finite() && depth_scale > 0.0) {
            return Err(RgbdError::InvalidArgument {
                reason: format!("depth scale must be positive, got {depth_scale}"),
            });
        }
        Ok(Self {
            name,
            root,
            entries,
            camera,
            depth_scale,
            registration,
        })
    }

    /// The sequence's name (its directory name).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Renames the sequence (e.g. `scene/seq-01`).
    pub fn rename(&mut self, name: String) {
        self.name = name;
    }

    /// The sequence directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Always `false`: an empty sequence cannot be built.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// All frame entries in temporal order.
    pub fn entries(&self) -> &[FrameEntry] {
        &self.entries
    }

    /// The camera of the loaded frames (the depth grid).
    pub fn camera(&self) -> &PinholeCamera {
        &self.camera
    }

    /// Raw depth units to metres.
    pub fn depth_scale(&self) -> f32 {
        self.depth_scale
    }

    /// How colour is brought onto the depth grid.
    pub fn registration(&self) -> ColorRegistration {
        self.registration
    }

    /// The position of the frame with dataset id `frame_id`, if present.
    pub fn position_of(&self, frame_id: u64) -> Option<usize> {
        self.entries
            .binary_search_by_key(&frame_id, |e| e.frame_id)
            .ok()
            .or_else(|| self.entries.iter().position(|e| e.frame_id == frame_id))
    }

    /// The frames at positions `start..end` only, as their own sequence (a training or
    /// validation split of one video); a range outside the sequence or an empty one is
    /// [`RgbdError::InvalidArgument`] naming the sequence.
    pub fn restrict(&self, start: usize, end: usize) -> Result<Sequence, RgbdError> {
        if start >= end || end > self.entries.len() {
            return Err(RgbdError::InvalidArgument {
                reason: format!(
                    "frames {start}..{end} are not a non-empty range of {} ({} frames)",
                    self.name,
                    self.entries.len()
                ),
            });
        }
        Ok(Sequence {
            name: format!("{}[{start}..{end}]", self.name),
            entries: self.entries[start..end].to_vec(),
            ..self.clone()
        })
    }

    /// The camera-to-world poses of all frames (no image is read).
    pub fn poses(&self) -> Vec<Option<Se3>> {
        self.entries.iter().map(|e| e.pose).collect()
    }

    fn entry(&self, k: usize) -> Result<&FrameEntry, RgbdError> {
        self.entries
            .get(k)
            .ok_or_else(|| RgbdError::InvalidArgument {
                reason: format!(
                    "frame {k} out of range for {} ({} frames)",
                    self.name,
                    self.entries.len()
                ),
            })
    }

    /// Reads frame `k`: decodes its depth and colour, checks their sizes against the
    /// camera, and brings colour onto the depth grid.
    pub fn load(&self, k: usize) -> Result<RgbdFrame, RgbdError> {
        let entry = self.entry(k)?;
        let expected = (self.camera.width, self.camera.height);
        let depth = image_io::read_depth(&entry.depth_path)?;
        if (depth.width, depth.height) != expected {
            return Err(RgbdError::SizeMismatch {
                path: entry.depth_path.clone(),
                expected,
                found: (depth.width, depth.height),
            });
        }
        let color = image_io::read_color(&entry.color_path)?;
        let color = match self.registration {
            ColorRegistration::SameGrid => {
                if (color.width, color.height) != expected {
                    return Err(RgbdError::SizeMismatch {
                        path: entry.color_path.clone(),
                        expected,
                        found: (color.width, color.height),
                    });
                }
                color.data
            }
            ColorRegistration::Resample { color_camera } => {
                let color_size = (color_camera.width, color_camera.height);
                if (color.width, color.height) != color_size {
                    return Err(RgbdError::SizeMismatch {
                        path: entry.color_path.clone(),
                        expected: color_size,
                        found: (color.width, color.height),
                    });
                }
                let (map_x, map_y) = color_to_depth_maps(&color_camera, &self.camera);
                resample_rgb(
                    &color.data,
                    color.width as usize,
                    color.height as usize,
                    expected.0 as usize,
                    expected.1 as usize,
                    map_x,
                    map_y,
                    ColorFilter::Area,
                )?
            }
        };
        Ok(RgbdFrame {
            color,
            depth: image_io::depth_to_metres(&depth.data, self.depth_scale),
            camera: self.camera,
            pose: entry.pose,
            timestamp: entry.timestamp,
            name: entry.name.clone(),
        })
    }

    /// Reads several frames in parallel, in the given order.
    pub fn load_many(&self, indices: &[usize]) -> Result<Vec<RgbdFrame>, RgbdError> {
        indices.par_iter().map(|&k| self.load(k)).collect()
    }

    /// Reads the frames of a clip.
    pub fn load_clip(&self, indices: &[usize]) -> Result<Clip, RgbdError> {
        Ok(Clip {
            frames: self.load_many(indices)?,
        })
    }

    /// Reads the pair (`i` source, `j` target); its ground truth is `T_ij`, mapping
    /// camera-`i` points into camera `j`.
    pub fn load_pair(&self, i: usize, j: usize) -> Result<FramePair, RgbdError> {
        let (source, target) = rayon::join(|| self.load(i), || self.load(j));
        Ok(FramePair {
            source: source?,
            target: target?,
        })
    }
}

/// Axis maps from depth-grid pixel centres to colour-image coordinates for two cameras
/// with a common optical centre and orientation: the ray of depth pixel `u_d` is
/// `x = (u_d - cx_d) / fx_d`, which the colour camera sees at `u_c = fx_c x + cx_c`.
pub fn color_to_depth_maps(color: &PinholeCamera, depth: &PinholeCamera) -> (AxisMap, AxisMap) {
    let sx = color.fx / depth.fx;
    let sy = color.fy / depth.fy;
    (
        AxisMap {
            scale: sx,
            offset: color.cx - sx * depth.cx,
        },
        AxisMap {
            scale: sy,
            offset: color.cy - sy * depth.cy,
        },
    )
}

/// Reads a text file, naming it on failure.
pub(crate) fn read_text(path: &Path) -> Result<String, RgbdError> {
    let bytes = std::fs::read(path).map_err(|source| RgbdError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    String::from_utf8(bytes).map_err(|e| RgbdError::Parse {
        path: path.to_path_buf(),
        line: 1,
        reason: format!("not UTF-8 text: {e}"),
    })
}

/// Lists a directory's file names, naming it on failure.
pub(crate) fn list_dir(dir: &Path) -> Result<Vec<String>, RgbdError> {
    let read = std::fs::read_dir(dir).map_err(|source| RgbdError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut names = Vec::new();
    for entry in read {
        let entry = entry.map_err(|source| RgbdError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        if let Some(name) = entry.file_name().to_str() {
            names.push(name.to_string());
        }
    }
    Ok(names)
}

/// The last path component as a string, for sequence names.
pub(crate) fn dir_name(dir: &Path) -> String {
    dir.file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("sequence")
        .to_string()
}
