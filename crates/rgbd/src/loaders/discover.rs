//! Opening a dataset directory without being told its layout.
//!
//! A directory is one sequence when it holds
//!
//! - `color/` and `depth/` directories: ScanNet ([`super::scannet`]);
//! - `rgb.txt` and `depth.txt`: TUM RGB-D ([`super::tum`]), with the official intrinsics
//!   its path names (`freiburg1`/`fr1`, `fr2`, `fr3`), else freiburg1's;
//! - `frame-*` files: 3DMatch / 7-Scenes / SUN3D ([`super::threedmatch`]);
//!
//! checked in that order. [`open_dataset`] takes a directory that is one sequence, or
//! else each subdirectory (in name order) that is one or is a 3DMatch scene of `seq-*`
//! folders. [`open_sequence`] opens exactly one sequence, of a given or detected layout;
//! [`open_sequence_with`] adds a user's intrinsics file and depth scale for TUM.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use super::{Sequence, list_dir, scannet, threedmatch, tum};
use crate::RgbdError;
use crate::user::intrinsics::read_intrinsics;

/// A dataset layout the loaders read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Layout {
    /// 3DMatch / 7-Scenes / SUN3D (`frame-XXXXXX.{color,depth}.png`, `.pose.txt`,
    /// `camera-intrinsics.txt`; also what `anchorreg-render` writes).
    Threedmatch,
    /// ScanNet as exported by SensReader (`color/`, `depth/`, `pose/`, `intrinsic/`).
    Scannet,
    /// TUM RGB-D (`rgb.txt`, `depth.txt`, `groundtruth.txt`).
    Tum,
}

impl Layout {
    /// Every layout, in detection order.
    pub const ALL: [Self; 3] = [Self::Scannet, Self::Tum, Self::Threedmatch];

    /// The layout's name on a command line: `3dmatch`, `scannet` or `tum`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Threedmatch => "3dmatch",
            Self::Scannet => "scannet",
            Self::Tum => "tum",
        }
    }

    /// The layout of `dir` when it is one sequence (see the module docs), else `None`.
    pub fn detect(dir: &Path) -> Option<Self> {
        if dir.join("color").is_dir() && dir.join("depth").is_dir() {
            return Some(Self::Scannet);
        }
        if dir.join("rgb.txt").is_file() && dir.join("depth.txt").is_file() {
            return Some(Self::Tum);
        }
        let has_frames = std::fs::read_dir(dir).is_ok_and(|entries| {
            entries
                .filter_map(Result::ok)
                .any(|e| e.file_name().to_string_lossy().starts_with("frame-"))
        });
        has_frames.then_some(Self::Threedmatch)
    }
}

impl std::fmt::Display for Layout {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Layout {
    type Err = RgbdError;

    /// Reads `3dmatch` (or `threedmatch`), `scannet` or `tum`, in any case.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "3dmatch" | "threedmatch" => Ok(Self::Threedmatch),
            "scannet" => Ok(Self::Scannet),
            "tum" => Ok(Self::Tum),
            _ => Err(RgbdError::InvalidArgument {
                reason: format!("unknown layout `{s}`; expected 3dmatch, scannet or tum"),
            }),
        }
    }
}

/// How [`open_sequence_with`] opens one sequence.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OpenOptions {
    /// The layout; `None` detects it.
    pub layout: Option<Layout>,
    /// A user intrinsics file (any form [`read_intrinsics`] reads). TUM only: the other
    /// layouts carry their own calibration. A size it states must be the images'.
    pub intrinsics: Option<PathBuf>,
    /// Raw depth units per metre (TUM only; the other layouts fix millimetres). `None`
    /// keeps TUM's 5000.
    pub depth_units_per_metre: Option<f32>,
    /// Leave poses unread: no pose file or `groundtruth.txt` is opened, and every frame is
    /// kept without a pose (training on unlabeled video never sees the ground truth).
    pub without_poses: bool,
}

/// A directory that must exist, as an I/O error naming it.
fn require_dir(dir: &Path) -> Result<(), RgbdError> {
    if dir.is_dir() {
        return Ok(());
    }
    Err(RgbdError::Io {
        path: dir.to_path_buf(),
        source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such directory"),
    })
}

/// Opens `dir` as one sequence of `layout` (detected when `None`). A directory of no
/// known layout is [`RgbdError::NoSequence`], a missing one [`RgbdError::Io`].
///
/// ```
/// use anchorreg_rgbd::loaders::discover::{Layout, open_sequence};
/// use anchorreg_rgbd::samples::{TUM_FR1_XYZ_10, sample_dir};
///
/// let dir = sample_dir(TUM_FR1_XYZ_10);
/// assert_eq!(Layout::detect(&dir), Some(Layout::Tum));
/// let seq = open_sequence(&dir, None)?;
/// assert_eq!(seq.len(), 10);
/// assert_eq!(seq.camera().fx, 517.3); // freiburg1, from the directory's name
/// # Ok::<(), anchorreg_rgbd::RgbdError>(())
/// ```
pub fn open_sequence(dir: &Path, layout: Option<Layout>) -> Result<Sequence, RgbdError> {
    open_sequence_with(
        dir,
        &OpenOptions {
            layout,
            ..OpenOptions::default()
        },
    )
}

/// Opens `dir` as one sequence with `options`. An intrinsics file or depth scale given
/// for a layout other than TUM is [`RgbdError::InvalidArgument`]; the intrinsics file's
/// errors are [`RgbdError::Intrinsics`] naming it.
pub fn open_sequence_with(dir: &Path, options: &OpenOptions) -> Result<Sequence, RgbdError> {
    require_dir(dir)?;
    let layout = match options.layout {
        Some(layout) => layout,
        None => Layout::detect(dir).ok_or_else(|| RgbdError::NoSequence {
            path: dir.to_path_buf(),
        })?,
    };
    if layout != Layout::Tum {
        if let Some(units) = options.depth_units_per_metre {
            return Err(RgbdError::InvalidArgument {
                reason: format!(
                    "a depth scale ({units} units per metre) applies to frame files and TUM; \
                     the {layout} layout of {} fixes millimetres",
                    dir.display()
                ),
            });
        }
        if let Some(path) = &options.intrinsics {
            return Err(RgbdError::InvalidArgument {
                reason: format!(
                    "an intrinsics file ({}) applies to frame files and TUM; the {layout} \
                     layout of {} has its own",
                    path.display(),
                    dir.display()
                ),
            });
        }
    }
    let read_poses = !options.without_poses;
    match layout {
        Layout::Threedmatch => threedmatch::open_with(dir, read_poses),
        Layout::Scannet => scannet::open_with(dir, read_poses),
        Layout::Tum => open_tum(dir, options),
    }
}

/// A TUM sequence with the user's intrinsics and depth scale, where given.
fn open_tum(dir: &Path, options: &OpenOptions) -> Result<Sequence, RgbdError> {
    let user = options
        .intrinsics
        .as_deref()
        .map(read_intrinsics)
        .transpose()?;
    let intrinsics = match &user {
        Some(k) => tum::TumIntrinsics::Custom(super::text::Intrinsics {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        }),
        None => tum::TumIntrinsics::from_sequence_name(&dir.to_string_lossy())
            .unwrap_or(tum::TumIntrinsics::Freiburg1),
    };
    let mut tum_options = tum::TumOptions::new(intrinsics);
    tum_options.read_ground_truth = !options.without_poses;
    if let Some(units) = options.depth_units_per_metre {
        if !(units.is_finite() && units > 0.0) {
            return Err(RgbdError::InvalidArgument {
                reason: format!("depth scale must be positive units per metre, got {units}"),
            });
        }
        tum_options.depth_scale = 1.0 / units;
    }
    let sequence = tum::open(dir, &tum_options)?;
    if let Some(k) = &user {
        // The loader takes no image size: check one the file states, and the principal
        // point, against the sequence's camera here.
        let camera = sequence.camera();
        k.camera(camera.width, camera.height)?;
    }
    Ok(sequence)
}

/// Whether `dir` holds `seq-*` directories (a 3DMatch scene).
fn has_seq_dirs(dir: &Path) -> bool {
    list_dir(dir).is_ok_and(|names| {
        names
            .iter()
            .any(|n| n.starts_with("seq-") && dir.join(n).is_dir())
    })
}

/// Opens every sequence under `dir`: the directory itself when it is one sequence of any
/// layout, else each subdirectory that is one, or a 3DMatch scene of `seq-*` folders (in
/// name order, one level deep). Finding none is [`RgbdError::NoSequence`].
///
/// ```
/// use anchorreg_rgbd::loaders::discover::open_dataset;
/// use anchorreg_rgbd::samples::{SUN3D_OFFICE_FRAGMENT, sample_dir, samples_root};
///
/// let one = open_dataset(&sample_dir(SUN3D_OFFICE_FRAGMENT))?;
/// assert_eq!((one.len(), one[0].len()), (1, 50));
/// let all = open_dataset(&samples_root())?; // the SUN3D and the TUM sample
/// assert_eq!(all.len(), 2);
/// # Ok::<(), anchorreg_rgbd::RgbdError>(())
/// ```
pub fn open_dataset(dir: &Path) -> Result<Vec<Sequence>, RgbdError> {
    open_dataset_with(dir, false)
}

/// As [`open_dataset`]; with `without_poses` no pose file or ground truth is read
/// ([`OpenOptions::without_poses`]).
pub fn open_dataset_with(dir: &Path, without_poses: bool) -> Result<Vec<Sequence>, RgbdError> {
    require_dir(dir)?;
    let options = |layout| OpenOptions {
        layout: Some(layout),
        without_poses,
        ..OpenOptions::default()
    };
    if let Some(layout) = Layout::detect(dir) {
        return Ok(vec![open_sequence_with(dir, &options(layout))?]);
    }
    let mut subdirs: Vec<PathBuf> = list_dir(dir)?
        .into_iter()
        .map(|n| dir.join(n))
        .filter(|p| p.is_dir())
        .collect();
    subdirs.sort();
    let mut out = Vec::new();
    for sub in subdirs {
        if let Some(layout) = Layout::detect(&sub) {
            out.push(open_sequence_with(&sub, &options(layout))?);
        } else if has_seq_dirs(&sub) {
            out.extend(threedmatch::open_scene_with(&sub, !without_poses)?);
        }
    }
    if out.is_empty() {
        return Err(RgbdError::NoSequence {
            path: dir.to_path_buf(),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::samples::{SUN3D_OFFICE_FRAGMENT, TUM_FR1_XYZ_10, sample_dir};

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("anchorreg-discover-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn layouts_are_detected_and_named() {
        let sun3d = sample_dir(SUN3D_OFFICE_FRAGMENT);
        let tum = sample_dir(TUM_FR1_XYZ_10);
        assert_eq!(Layout::detect(&sun3d), Some(Layout::Threedmatch));
        assert_eq!(Layout::detect(&tum), Some(Layout::Tum));
        assert_eq!(Layout::detect(&tum.join("rgb")), None);
        for layout in Layout::ALL {
            assert_eq!(layout.name().parse::<Layout>().unwrap(), layout);
        }
        assert_eq!(
            "ThreeDMatch".parse::<Layout>().unwrap(),
            Layout::Threedmatch
        );
        assert!("kitti".parse::<Layout>().is_err());
    }

    #[test]
    fn one_sequence_of_a_given_or_detected_layout() {
        let sun3d = sample_dir(SUN3D_OFFICE_FRAGMENT);
        let seq = open_sequence(&sun3d, None).unwrap();
        assert_eq!(seq.len(), 50);
        assert_eq!(seq.name(), SUN3D_OFFICE_FRAGMENT);
        // The wrong layout fails on that layout's files.
        assert!(open_sequence(&sun3d, Some(Layout::Tum)).is_err());
        match open_sequence(&sun3d.join("missing"), None) {
            Err(RgbdError::Io { path, .. }) => assert_eq!(path, sun3d.join("missing")),
            other => panic!("{other:?}"),
        }
        let empty = scratch("none");
        assert!(matches!(
            open_sequence(&empty, None),
            Err(RgbdError::NoSequence { path }) if path == empty
        ));
        std::fs::remove_dir_all(&empty).unwrap();
    }

    #[test]
    fn tum_takes_a_user_intrinsics_file_and_depth_scale() {
        let tum = sample_dir(TUM_FR1_XYZ_10);
        let dir = scratch("tum");
        let json = dir.join("camera.json");
        std::fs::write(
            &json,
            r#"{"width": 640, "height": 480,
                "intrinsic_matrix": [525, 0, 0, 0, 525, 0, 319.5, 239.5, 1]}"#,
        )
        .unwrap();
        let options = OpenOptions {
            layout: Some(Layout::Tum),
            intrinsics: Some(json.clone()),
            depth_units_per_metre: Some(1000.0),
            ..OpenOptions::default()
        };
        let seq = open_sequence_with(&tum, &options).unwrap();
        assert_eq!((seq.camera().fx, seq.camera().cx), (525.0, 319.5));
        approx::assert_relative_eq!(seq.depth_scale(), 1e-3);
        // A stated size that differs from TUM's 640x480 names the file and both sizes.
        let small = dir.join("small.json");
        std::fs::write(
            &small,
            r#"{"fx": 525, "fy": 525, "cx": 159.5, "cy": 119.5, "width": 320, "height": 240}"#,
        )
        .unwrap();
        let options = OpenOptions {
            intrinsics: Some(small.clone()),
            ..OpenOptions::default()
        };
        match open_sequence_with(&tum, &options) {
            Err(RgbdError::Intrinsics { path, reason }) => {
                assert_eq!(path, small);
                assert!(
                    reason.contains("320x240") && reason.contains("640x480"),
                    "{reason}"
                );
            }
            other => panic!("{other:?}"),
        }
        let bad_scale = OpenOptions {
            depth_units_per_metre: Some(-1.0),
            ..OpenOptions::default()
        };
        assert!(matches!(
            open_sequence_with(&tum, &bad_scale),
            Err(RgbdError::InvalidArgument { .. })
        ));
        // Other layouts have their own calibration and depth units.
        let sun3d = sample_dir(SUN3D_OFFICE_FRAGMENT);
        for options in [
            OpenOptions {
                intrinsics: Some(json.clone()),
                ..OpenOptions::default()
            },
            OpenOptions {
                depth_units_per_metre: Some(1000.0),
                ..OpenOptions::default()
            },
        ] {
            match open_sequence_with(&sun3d, &options) {
                Err(RgbdError::InvalidArgument { reason }) => {
                    assert!(reason.contains("3dmatch"), "{reason}")
                }
                other => panic!("{other:?}"),
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_directory_of_sequences_and_scenes() {
        let root = scratch("root");
        let sun3d = sample_dir(SUN3D_OFFICE_FRAGMENT);
        // A 3DMatch scene with its intrinsics beside two `seq-*` folders of 2 frames each.
        let scene = root.join("b-scene");
        for seq in ["seq-01", "seq-02"] {
            let out = scene.join(seq);
            std::fs::create_dir_all(&out).unwrap();
            for frame in ["frame-003160", "frame-003161"] {
                for ext in ["color.png", "depth.png", "pose.txt"] {
                    let name = format!("{frame}.{ext}");
                    std::fs::copy(sun3d.join(&name), out.join(&name)).unwrap();
                }
            }
        }
        std::fs::copy(
            sun3d.join("camera-intrinsics.txt"),
            scene.join("camera-intrinsics.txt"),
        )
        .unwrap();
        std::fs::create_dir_all(root.join("a-notes")).unwrap();
        std::fs::write(root.join("README.md"), "not a sequence").unwrap();
        let seqs = open_dataset(&root).unwrap();
        let names: Vec<&str> = seqs.iter().map(Sequence::name).collect();
        assert_eq!(names, ["b-scene/seq-01", "b-scene/seq-02"]);
        assert!(seqs.iter().all(|s| s.len() == 2));
        // A scene given directly: its `seq-*` folders, as subdirectories.
        let direct = open_dataset(&scene).unwrap();
        let names: Vec<&str> = direct.iter().map(Sequence::name).collect();
        assert_eq!(names, ["seq-01", "seq-02"]);
        assert_eq!(open_dataset(&scene.join("seq-02")).unwrap().len(), 1);
        let empty = root.join("a-notes");
        assert!(matches!(
            open_dataset(&empty),
            Err(RgbdError::NoSequence { path }) if path == empty
        ));
        assert!(matches!(
            open_dataset(&root.join("nope")),
            Err(RgbdError::Io { .. })
        ));
        std::fs::remove_dir_all(&root).unwrap();
    }
}
