//! TUM RGB-D sequences:
//!
//! ```text
//! <seq>/rgb.txt          timestamp rgb/<t>.png       (8-bit RGB, 640x480)
//! <seq>/depth.txt        timestamp depth/<t>.png     (uint16, metres = value / 5000)
//! <seq>/groundtruth.txt  timestamp tx ty tz qx qy qz qw   (camera-to-world, optional)
//! <seq>/associations.txt t_rgb rgb/<t>.png t_depth depth/<t>.png   (optional)
//! ```
//!
//! Colour and depth are associated like TUM's `associate.py`: every pair with
//! `|t_rgb - (t_depth + offset)| < max_difference` is a candidate, candidates are taken
//! in order of increasing difference while neither image is used yet, and the result is
//! sorted by colour time.
//!
//! A prepared association file, as `associate.py rgb.txt depth.txt` writes one, is used
//! instead when [`TumOptions::associations`] names one or the directory holds
//! `associations.txt`: its rows pair the images (`rgb.txt` and `depth.txt` are then not
//! read, and the offset is not used). Each row holds at least the four columns
//! `t_rgb rgb_file t_depth depth_file`, files relative to the sequence directory;
//! further columns (poses some scripts append) are ignored, blank lines and `#` comments
//! skipped. Rows are sorted by colour time and numbered in that order
//! ([`FrameEntry::frame_id`]). A malformed row, or one naming an image that does not
//! exist, is [`RgbdError::Parse`] naming the association file and the line.
//!
//! Either way, each associated frame takes its pose from `groundtruth.txt` at its colour
//! timestamp: interpolated between the two rows around it (translation linearly, rotation
//! along the geodesic, [`Se3::interpolate`]) when both lie within `max_difference` of it,
//! else the nearest row within `max_difference`; a frame with neither is dropped. Without
//! a `groundtruth.txt` frames have no pose. (The motion capture runs at 100 Hz: the
//! nearest row alone can be 5 ms off, half a degree in a 100 degrees-per-second turn.)
//!
//! Intrinsics come from a named preset or a user file. Lens distortion is ignored: the
//! images are used as published, without undistortion. The fr1 and fr2 colour cameras
//! have radial distortion (fr1 `d0..d4 = 0.2624 -0.9531 -0.0054 0.0026 1.1633`), a few
//! pixels near the corners and well under one pixel in the centre; fr3's published
//! coefficients are zero. TUM's depth images are already registered to the colour
//! images by the sensor driver, so colour and depth share one grid and one camera; TUM
//! recommends the ROS default intrinsics (525, 525, 319.5, 239.5) for that registered
//! depth because undistorting pre-registered depth is not trivial.

use std::path::{Path, PathBuf};

use anchorreg_geometry::Se3;

use super::text::{Intrinsics, parse_intrinsics_user, parse_tum_list, parse_tum_trajectory};
use super::{ColorRegistration, FrameEntry, Sequence, dir_name, image_io, read_text};
use crate::RgbdError;

/// Raw depth units to metres (TUM stores depth times 5000).
pub const DEPTH_SCALE: f32 = 1.0 / 5000.0;

/// The prepared association file a sequence directory may hold.
pub const ASSOCIATIONS_FILE: &str = "associations.txt";

/// TUM's default association window in seconds (as in `associate.py`).
pub const DEFAULT_MAX_DIFFERENCE: f64 = 0.02;

/// Where a TUM sequence's intrinsics come from.
#[derive(Debug, Clone, PartialEq)]
pub enum TumIntrinsics {
    /// Official freiburg1 calibration: 517.3 516.5 318.6 255.3.
    Freiburg1,
    /// Official freiburg2 calibration: 520.9 521.0 325.1 249.7.
    Freiburg2,
    /// Official freiburg3 calibration: 535.4 539.2 320.1 247.6.
    Freiburg3,
    /// The ROS default: 525.0 525.0 319.5 239.5.
    RosDefault,
    /// A user file: `fx fy cx cy [d0..d4]` or a 3x3 `K` (distortion numbers are ignored).
    File(PathBuf),
    /// Given values.
    Custom(Intrinsics),
}

impl TumIntrinsics {
    /// The official preset for a sequence named like `rgbd_dataset_freiburg2_desk`.
    pub fn from_sequence_name(name: &str) -> Option<Self> {
        if name.contains("freiburg1") || name.contains("fr1") {
            Some(Self::Freiburg1)
        } else if name.contains("freiburg2") || name.contains("fr2") {
            Some(Self::Freiburg2)
        } else if name.contains("freiburg3") || name.contains("fr3") {
            Some(Self::Freiburg3)
        } else {
            None
        }
    }

    /// The intrinsics, and the path that error messages should name.
    fn resolve(&self, dir: &Path) -> Result<(Intrinsics, PathBuf), RgbdError> {
        let preset = |fx, fy, cx, cy| Intrinsics { fx, fy, cx, cy };
        let here = dir.join("rgb.txt");
        Ok(match self {
            Self::Freiburg1 => (preset(517.3, 516.5, 318.6, 255.3), here),
            Self::Freiburg2 => (preset(520.9, 521.0, 325.1, 249.7), here),
            Self::Freiburg3 => (preset(535.4, 539.2, 320.1, 247.6), here),
            Self::RosDefault => (preset(525.0, 525.0, 319.5, 239.5), here),
            Self::Custom(k) => (*k, here),
            Self::File(path) => (
                parse_intrinsics_user(&read_text(path)?, path)?,
                path.clone(),
            ),
        })
    }
}

/// Settings of [`open`].
#[derive(Debug, Clone, PartialEq)]
pub struct TumOptions {
    /// Intrinsics source.
    pub intrinsics: TumIntrinsics,
    /// Association window in seconds.
    pub max_difference: f64,
    /// Added to depth timestamps before association (`associate.py`'s `--offset`).
    pub offset: f64,
    /// Raw depth to metres.
    pub depth_scale: f32,
    /// A prepared association file to pair colour and depth by (see the module docs);
    /// `None` uses `<seq>/associations.txt` where it exists, else associates `rgb.txt`
    /// and `depth.txt`.
    pub associations: Option<PathBuf>,
    /// Whether `groundtruth.txt` is read. `false` (training on unlabeled video) leaves every
    /// frame without a pose and keeps the frames the ground truth does not cover.
    pub read_ground_truth: bool,
}

impl TumOptions {
    /// The given intrinsics with TUM's defaults: 0.02 s window, no offset, depth / 5000.
    pub fn new(intrinsics: TumIntrinsics) -> Self {
        Self {
            intrinsics,
            max_difference: DEFAULT_MAX_DIFFERENCE,
            offset: 0.0,
            depth_scale: DEPTH_SCALE,
            associations: None,
            read_ground_truth: true,
        }
    }
}

/// Indices of `values` in increasing order (ties by index).
fn sorted_order(values: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]).then(a.cmp(&b)));
    order
}

/// Associates two timestamp lists like TUM's `associate.py`: candidates with
/// `|first[i] - (second[j] + offset)| < max_difference`, taken greedily by increasing
/// difference with each index used at most once; returns `(i, j)` sorted by `first[i]`.
pub fn associate(
    first: &[f64],
    second: &[f64],
    offset: f64,
    max_difference: f64,
) -> Vec<(usize, usize)> {
    let order = sorted_order(second);
    let sorted: Vec<f64> = order.iter().map(|&j| second[j] + offset).collect();
    let mut candidates = Vec::new();
    for (i, &a) in first.iter().enumerate() {
        let start = sorted.partition_point(|&b| b <= a - max_difference);
        for (k, &b) in sorted.iter().enumerate().skip(start) {
            if b >= a + max_difference {
                break;
            }
            let diff = (a - b).abs();
            if diff < max_difference {
                candidates.push((diff, i, order[k]));
            }
        }
    }
    candidates.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    let mut used_first = vec![false; first.len()];
    let mut used_second = vec![false; second.len()];
    let mut matches = Vec::new();
    for (_, i, j) in candidates {
        if !used_first[i] && !used_second[j] {
            used_first[i] = true;
            used_second[j] = true;
            matches.push((i, j));
        }
    }
    matches.sort_by(|x, y| first[x.0].total_cmp(&first[y.0]).then(x.0.cmp(&y.0)));
    matches
}

/// One row of a prepared association file.
#[derive(Debug, Clone, PartialEq)]
pub struct TumAssociation {
    /// Colour timestamp, seconds.
    pub rgb_timestamp: f64,
    /// The colour image, relative to the sequence directory.
    pub rgb_file: String,
    /// Depth timestamp, seconds.
    pub depth_timestamp: f64,
    /// The depth image, relative to the sequence directory.
    pub depth_file: String,
    /// 1-based line in the association file.
    pub line: usize,
}

/// Reads an association file's text (`path` names it in messages): rows
/// `t_rgb rgb_file t_depth depth_file [more columns]`, blank lines and `#` comments
/// skipped. A row with fewer than four columns, a timestamp that is not a finite number,
/// or a fourth column that is a number (an association with `groundtruth.txt`, not with
/// `depth.txt`) is [`RgbdError::Parse`] naming the line.
pub fn parse_associations(text: &str, path: &Path) -> Result<Vec<TumAssociation>, RgbdError> {
    let error = |line, reason: String| RgbdError::Parse {
        path: path.to_path_buf(),
        line,
        reason,
    };
    let mut out = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let line_no = index + 1;
        if line.trim_start().starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let columns: Vec<&str> = line.split_whitespace().collect();
        let [t_rgb, rgb_file, t_depth, depth_file, ..] = columns[..] else {
            return Err(error(
                line_no,
                format!(
                    "expected `t_rgb rgb_file t_depth depth_file`, found {} columns",
                    columns.len()
                ),
            ));
        };
        let stamp = |token: &str| match token.parse::<f64>() {
            Ok(t) if t.is_finite() => Ok(t),
            _ => Err(error(
                line_no,
                format!("timestamp `{token}` is not a finite number"),
            )),
        };
        let rgb_timestamp = stamp(t_rgb)?;
        let depth_timestamp = stamp(t_depth)?;
        if depth_file.parse::<f64>().is_ok() {
            return Err(error(
                line_no,
                format!(
                    "fourth column `{depth_file}` is a number, not a depth image; expected \
                     `t_rgb rgb_file t_depth depth_file` (rgb.txt associated with depth.txt)"
                ),
            ));
        }
        out.push(TumAssociation {
            rgb_timestamp,
            rgb_file: rgb_file.to_string(),
            depth_timestamp,
            depth_file: depth_file.to_string(),
            line: line_no,
        });
    }
    Ok(out)
}

/// A colour and a depth image paired, before the ground truth is looked up.
struct Paired {
    /// Colour time, seconds.
    timestamp: f64,
    /// Colour file, relative to the sequence directory.
    color: String,
    /// Depth file, relative to the sequence directory.
    depth: String,
    /// [`FrameEntry::frame_id`].
    frame_id: u64,
}

/// The pairs of an association file, sorted by colour time, each image checked to
/// exist.
fn read_associations(dir: &Path, path: &Path) -> Result<Vec<Paired>, RgbdError> {
    let mut rows = parse_associations(&read_text(path)?, path)?;
    for row in &rows {
        for (what, file) in [("colour", &row.rgb_file), ("depth", &row.depth_file)] {
            let full = dir.join(file);
            if !full.is_file() {
                return Err(RgbdError::Parse {
                    path: path.to_path_buf(),
                    line: row.line,
                    reason: format!("{what} image {} does not exist", full.display()),
                });
            }
        }
    }
    rows.sort_by(|a, b| a.rgb_timestamp.total_cmp(&b.rgb_timestamp));
    Ok(rows
        .into_iter()
        .enumerate()
        .map(|(k, row)| Paired {
            timestamp: row.rgb_timestamp,
            color: row.rgb_file,
            depth: row.depth_file,
            frame_id: k as u64,
        })
        .collect())
}

/// The pairs `associate` finds between `rgb.txt` and `depth.txt`, sorted by colour time;
/// frame ids are the colour rows' ranks by time.
fn associate_lists(dir: &Path, options: &TumOptions) -> Result<Vec<Paired>, RgbdError> {
    let rgb_path = dir.join("rgb.txt");
    let depth_path = dir.join("depth.txt");
    let rgb = parse_tum_list(&read_text(&rgb_path)?, &rgb_path)?;
    let depth = parse_tum_list(&read_text(&depth_path)?, &depth_path)?;
    let rgb_times: Vec<f64> = rgb.iter().map(|e| e.timestamp).collect();
    let depth_times: Vec<f64> = depth.iter().map(|e| e.timestamp).collect();
    let rgb_rank = {
        let order = sorted_order(&rgb_times);
        let mut rank = vec![0u64; order.len()];
        for (r, &i) in order.iter().enumerate() {
            rank[i] = r as u64;
        }
        rank
    };
    Ok(associate(
        &rgb_times,
        &depth_times,
        options.offset,
        options.max_difference,
    )
    .into_iter()
    .map(|(i, j)| Paired {
        timestamp: rgb_times[i],
        color: rgb[i].file.clone(),
        depth: depth[j].file.clone(),
        frame_id: rgb_rank[i],
    })
    .collect())
}

/// The ground-truth pose at time `t` from rows sorted by time (`times` their
/// timestamps): interpolated between the rows on either side of `t` when both are within
/// `max_difference` (strictly), else the nearest row within it.
fn pose_at(rows: &[(f64, Se3)], times: &[f64], t: f64, max_difference: f64) -> Option<Se3> {
    let k = times.partition_point(|&s| s <= t);
    if k > 0 && k < times.len() {
        let (t0, t1) = (times[k - 1], times[k]);
        if t - t0 < max_difference && t1 - t < max_difference {
            return Some(rows[k - 1].1.interpolate(&rows[k].1, (t - t0) / (t1 - t0)));
        }
    }
    nearest(times, t, max_difference).map(|k| rows[k].1)
}

/// Index of the value in `sorted` nearest to `t`, if within `max_difference` (strictly).
fn nearest(sorted: &[f64], t: f64, max_difference: f64) -> Option<usize> {
    let k = sorted.partition_point(|&s| s < t);
    let mut best: Option<(f64, usize)> = None;
    for c in [k.checked_sub(1), Some(k)].into_iter().flatten() {
        if let Some(&s) = sorted.get(c) {
            let d = (s - t).abs();
            if d < max_difference && best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, c));
            }
        }
    }
    best.map(|(_, c)| c)
}

/// Opens a TUM sequence directory. The lists (or the association file) and ground truth
/// are read now, images when loaded.
pub fn open(dir: &Path, options: &TumOptions) -> Result<Sequence, RgbdError> {
    let valid = options.max_difference.is_finite()
        && options.max_difference > 0.0
        && options.offset.is_finite();
    if !valid {
        return Err(RgbdError::InvalidArgument {
            reason: format!(
                "association window {} s and offset {} s must be finite, window positive",
                options.max_difference, options.offset
            ),
        });
    }
    let (intrinsics, intrinsics_path) = options.intrinsics.resolve(dir)?;
    let associations = options.associations.clone().or_else(|| {
        let path = dir.join(ASSOCIATIONS_FILE);
        path.is_file().then_some(path)
    });
    let pairs = match &associations {
        Some(path) => read_associations(dir, path)?,
        None => associate_lists(dir, options)?,
    };
    let gt_path = dir.join("groundtruth.txt");
    let ground_truth = if options.read_ground_truth && gt_path.is_file() {
        let mut rows = parse_tum_trajectory(&read_text(&gt_path)?, &gt_path)?;
        rows.sort_by(|a, b| a.0.total_cmp(&b.0));
        Some(rows)
    } else {
        None
    };
    let gt_times: Vec<f64> = ground_truth
        .as_ref()
        .map(|rows| rows.iter().map(|r| r.0).collect())
        .unwrap_or_default();

    let mut entries = Vec::new();
    for pair in pairs {
        let pose = match &ground_truth {
            None => None,
            Some(rows) => {
                let Some(pose) = pose_at(rows, &gt_times, pair.timestamp, options.max_difference)
                else {
                    continue;
                };
                Some(pose)
            }
        };
        let color_path = dir.join(&pair.color);
        let name = color_path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or(&pair.color)
            .to_string();
        entries.push(FrameEntry {
            frame_id: pair.frame_id,
            name,
            color_path,
            depth_path: dir.join(&pair.depth),
            pose,
            timestamp: pair.timestamp,
        });
    }
    let Some(first) = entries.first() else {
        return Err(RgbdError::EmptySequence {
            path: dir.to_path_buf(),
        });
    };
    let (width, height) = image_io::image_size(&first.depth_path)?;
    let camera = intrinsics.camera(width, height, &intrinsics_path)?;
    Sequence::new(
        dir_name(dir),
        dir.to_path_buf(),
        entries,
        camera,
        options.depth_scale,
        ColorRegistration::SameGrid,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn association_is_greedy_and_unique() {
        let rgb = [1.000, 1.033, 1.066, 2.0];
        let depth = [1.005, 1.030, 1.070, 1.071];
        let m = associate(&rgb, &depth, 0.0, 0.02);
        assert_eq!(m, vec![(0, 0), (1, 1), (2, 2)]);
        // The window is strict.
        assert!(associate(&[1.0], &[1.02], 0.0, 0.02).is_empty());
        // The offset shifts the second list.
        assert_eq!(associate(&[1.0], &[0.5], 0.5, 0.02), vec![(0, 0)]);
        // Unsorted input still pairs by time.
        assert_eq!(
            associate(&[2.0, 1.0], &[1.001, 2.001], 0.0, 0.02),
            vec![(1, 0), (0, 1)]
        );
    }

    #[test]
    fn nearest_within_window() {
        let t = [1.0, 1.01, 1.02];
        assert_eq!(nearest(&t, 1.012, 0.02), Some(1));
        assert_eq!(nearest(&t, 0.5, 0.02), None);
        assert_eq!(nearest(&t, 1.5, 0.02), None);
        assert_eq!(nearest(&[], 1.0, 0.02), None);
    }

    #[test]
    fn ground_truth_is_interpolated_between_the_rows_around_a_frame() {
        use anchorreg_geometry::So3;
        use approx::assert_relative_eq;
        use nalgebra::Vector3;
        let pose = |x: f64, yaw: f64| {
            Se3::new(
                So3::exp(&Vector3::new(0.0, 0.0, yaw)),
                Vector3::new(x, 0.0, 0.0),
            )
        };
        let rows = [
            (1.00, pose(0.0, 0.0)),
            (1.01, pose(1.0, 0.1)),
            (1.05, pose(2.0, 0.2)),
        ];
        let times: Vec<f64> = rows.iter().map(|r| r.0).collect();
        // 3 ms past the first row: 30 % of the way to the second.
        let p = pose_at(&rows, &times, 1.003, 0.02).unwrap();
        assert_relative_eq!(p.translation.x, 0.3, epsilon = 1e-9);
        assert_relative_eq!(p.rotation.angle(), 0.03, epsilon = 1e-9);
        // On a row: that row.
        let p = pose_at(&rows, &times, 1.01, 0.02).unwrap();
        assert_relative_eq!(p.translation.x, 1.0, epsilon = 1e-12);
        // Rows 40 ms apart (a gap in the track): the nearest within the window instead.
        let p = pose_at(&rows, &times, 1.045, 0.02).unwrap();
        assert_relative_eq!(p.translation.x, 2.0, epsilon = 1e-12);
        // Beyond the track: the last row while within the window, then nothing.
        assert_relative_eq!(
            pose_at(&rows, &times, 1.06, 0.02).unwrap().translation.x,
            2.0
        );
        assert!(pose_at(&rows, &times, 1.08, 0.02).is_none());
        assert!(pose_at(&[], &[], 1.0, 0.02).is_none());
    }

    #[test]
    fn presets_by_name() {
        assert_eq!(
            TumIntrinsics::from_sequence_name("rgbd_dataset_freiburg2_desk"),
            Some(TumIntrinsics::Freiburg2)
        );
        assert_eq!(
            TumIntrinsics::from_sequence_name("tum-fr1-xyz-10"),
            Some(TumIntrinsics::Freiburg1)
        );
        assert_eq!(TumIntrinsics::from_sequence_name("office"), None);
    }

    /// A scratch TUM directory with frames 1 and 2 of the fr1/xyz sample and its full
    /// `rgb.txt`, `depth.txt` and `groundtruth.txt`.
    fn scratch_sequence(name: &str) -> PathBuf {
        let sample = crate::samples::sample_dir(crate::samples::TUM_FR1_XYZ_10);
        let dir = std::env::temp_dir().join(format!("anchorreg-tum-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for sub in ["rgb", "depth"] {
            std::fs::create_dir_all(dir.join(sub)).unwrap();
            for k in [1, 2] {
                let file = format!("{sub}/{k}.png");
                std::fs::copy(sample.join(&file), dir.join(&file)).unwrap();
            }
        }
        for file in ["rgb.txt", "depth.txt", "groundtruth.txt"] {
            std::fs::copy(sample.join(file), dir.join(file)).unwrap();
        }
        dir
    }

    fn fr1() -> TumOptions {
        TumOptions::new(TumIntrinsics::Freiburg1)
    }

    #[test]
    fn association_file_pairs_the_images() {
        let dir = scratch_sequence("assoc");
        // Without an association file the lists are associated (frames 3..10 are listed
        // but not copied; opening reads only the first depth image).
        let listed = open(&dir, &fr1()).unwrap();
        assert_eq!(listed.len(), 10);
        assert!(listed.entries()[0].depth_path.ends_with("depth/1.png"));
        // A prepared file crossing the pairs, as no re-association would, with Windows
        // line ends, a comment, extra columns, and rows out of time order.
        std::fs::write(
            dir.join(ASSOCIATIONS_FILE),
            "# associate.py rgb.txt depth.txt\r\n\
             1305031102.2058 rgb/2.png 1305031102.1658 depth/1.png 1 2 3\r\n\
             \r\n\
             1305031102.1658 rgb/1.png 1305031102.2058 depth/2.png\r\n",
        )
        .unwrap();
        let seq = open(&dir, &fr1()).unwrap();
        assert_eq!(seq.len(), 2);
        let e = seq.entries();
        assert_eq!((e[0].frame_id, e[1].frame_id), (0, 1));
        assert!(e[0].color_path.ends_with("rgb/1.png"));
        assert!(e[0].depth_path.ends_with("depth/2.png"));
        assert!(e[1].depth_path.ends_with("depth/1.png"));
        assert_eq!(e[0].name, "1");
        assert!((e[0].timestamp - 1305031102.1658).abs() < 1e-6);
        // Poses still come from groundtruth.txt by colour time.
        assert_eq!(e[0].pose, listed.entries()[0].pose);
        assert!(e[1].pose.is_some());
        let frame = seq.load(0).unwrap();
        assert_eq!(frame.depth.len(), 640 * 480);
        // An explicit file elsewhere wins over associations.txt.
        let elsewhere = dir.join("pairs-one.txt");
        std::fs::write(
            &elsewhere,
            "1305031102.2058 rgb/2.png 1305031102.2058 depth/2.png\n",
        )
        .unwrap();
        let options = TumOptions {
            associations: Some(elsewhere),
            ..fr1()
        };
        let one = open(&dir, &options).unwrap();
        assert_eq!(one.len(), 1);
        assert!(one.entries()[0].color_path.ends_with("rgb/2.png"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn association_errors_name_the_file_and_line() {
        let dir = scratch_sequence("assoc-bad");
        let path = dir.join(ASSOCIATIONS_FILE);
        let parse_line = |text: &str| {
            std::fs::write(&path, text).unwrap();
            match open(&dir, &fr1()) {
                Err(err @ RgbdError::Parse { .. }) => {
                    let message = err.to_string();
                    assert!(message.contains("associations.txt"), "{message}");
                    let RgbdError::Parse { path: p, line, .. } = err else {
                        unreachable!()
                    };
                    assert_eq!(p, path);
                    (line, message)
                }
                other => panic!("expected a parse error, got {other:?}"),
            }
        };
        let good = "1305031102.1658 rgb/1.png 1305031102.1658 depth/1.png\n";
        let (line, message) = parse_line(&format!(
            "{good}# c\n1305031102.2359 rgb/3.png 1305031102.2359 depth/3.png\n"
        ));
        assert_eq!(line, 3);
        assert!(
            message.contains("rgb/3.png") && message.contains("does not exist"),
            "{message}"
        );
        let (line, message) = parse_line(&format!(
            "{good}1305031102.2058 rgb/2.png 1305031102.2058 depth/7.png\n"
        ));
        assert_eq!(line, 2);
        assert!(
            message.contains("depth image") && message.contains("depth/7.png"),
            "{message}"
        );
        let (line, message) = parse_line(&format!("{good}1305031102.2058 rgb/2.png\n"));
        assert_eq!(line, 2);
        assert!(message.contains("found 2 columns"), "{message}");
        let (line, message) = parse_line("x rgb/1.png 1.0 depth/1.png\n");
        assert_eq!(line, 1);
        assert!(message.contains("`x`"), "{message}");
        let (_, message) = parse_line("1.0 rgb/1.png nan depth/1.png\n");
        assert!(message.contains("`nan`"), "{message}");
        // rgb.txt associated with groundtruth.txt instead of depth.txt.
        let (line, message) = parse_line(
            "1305031102.1658 rgb/1.png 1305031102.1658 1.3434 0.6271 1.6606 0.6583 0.6112 -0.2938 -0.3266\n",
        );
        assert_eq!(line, 1);
        assert!(message.contains("`1.3434` is a number"), "{message}");
        // An explicit file that does not exist is an I/O error naming it.
        let missing = dir.join("missing.txt");
        let options = TumOptions {
            associations: Some(missing.clone()),
            ..fr1()
        };
        match open(&dir, &options) {
            Err(RgbdError::Io { path, .. }) => assert_eq!(path, missing),
            other => panic!("{other:?}"),
        }
        // An association file without rows leaves an empty sequence.
        std::fs::write(&path, "# nothing\n").unwrap();
        assert!(matches!(
            open(&dir, &fr1()),
            Err(RgbdError::EmptySequence { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
