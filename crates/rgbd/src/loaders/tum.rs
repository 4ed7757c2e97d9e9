//! TUM RGB-D sequences:
//!
//! ```text
//! <seq>/rgb.txt          timestamp rgb/<t>.png       (8-bit RGB, 640x480)
//! <seq>/depth.txt        timestamp depth/<t>.png     (uint16, metres = value / 5000)
//! <seq>/groundtruth.txt  timestamp tx ty tz qx qy qz qw   (camera-to-world, optional)
//! ```
//!
//! Colour and depth are associated like TUM's `associate.py`: every pair with
//! `|t_rgb - (t_depth + offset)| < max_difference` is a candidate, candidates are taken
//! in order of increasing difference while neither image is used yet, and the result is
//! sorted by colour time. Each associated frame takes the ground-truth row nearest to its
//! colour timestamp if that is within `max_difference`, and is dropped otherwise; without
//! a `groundtruth.txt` frames have no pose.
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

use super::text::{Intrinsics, parse_intrinsics_user, parse_tum_list, parse_tum_trajectory};
use super::{ColorRegistration, FrameEntry, Sequence, dir_name, image_io, read_text};
use crate::RgbdError;

/// Raw depth units to metres (TUM stores depth times 5000).
pub const DEPTH_SCALE: f32 = 1.0 / 5000.0;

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
}

impl TumOptions {
    /// The given intrinsics with TUM's defaults: 0.02 s window, no offset, depth / 5000.
    pub fn new(intrinsics: TumIntrinsics) -> Self {
        Self {
            intrinsics,
            max_difference: DEFAULT_MAX_DIFFERENCE,
            offset: 0.0,
            depth_scale: DEPTH_SCALE,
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

/// Opens a TUM sequence directory. The lists and ground truth are read now, images when
/// loaded.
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
    let rgb_path = dir.join("rgb.txt");
    let depth_path = dir.join("depth.txt");
    let rgb = parse_tum_list(&read_text(&rgb_path)?, &rgb_path)?;
    let depth = parse_tum_list(&read_text(&depth_path)?, &depth_path)?;
    let gt_path = dir.join("groundtruth.txt");
    let ground_truth = if gt_path.is_file() {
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
    let mut entries = Vec::new();
    for (i, j) in associate(
        &rgb_times,
        &depth_times,
        options.offset,
        options.max_difference,
    ) {
        let pose = match &ground_truth {
            None => None,
            Some(rows) => match nearest(&gt_times, rgb_times[i], options.max_difference) {
                Some(k) => Some(rows[k].1),
                None => continue,
            },
        };
        let color_path = dir.join(&rgb[i].file);
        let name = color_path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or(&rgb[i].file)
            .to_string();
        entries.push(FrameEntry {
            frame_id: rgb_rank[i],
            name,
            color_path,
            depth_path: dir.join(&depth[j].file),
            pose,
            timestamp: rgb_times[i],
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
}
