//! Which frames to read together: training clips, test pairs and pair lists.
//!
//! All indices here are positions in a [`Sequence`]'s frame list (after the loaders drop
//! frames without a valid pose), not dataset frame ids; [`resolve_pair_list`] turns a
//! pair list's frame ids into positions.
//!
//! - Training clips ([`ClipSampler`]): `views` frames `gap` apart, `[s, s + gap, ...,
//!   s + (views - 1) gap]` (the paper: 6 views, 20 apart), from start frames `s` a
//!   `start_stride` apart; epochs are shuffled deterministically by seed.
//! - UR&R test pairs ([`urr_test_pairs`]): the sequence subsampled as `frames[::gap]`,
//!   consecutive subsampled frames paired: `(0, gap), (gap, 2 gap), ...`.
//! - Sliding pairs ([`sliding_pairs`]): `(i, i + gap)` for every `i`.
//! - Pair list files ([`parse_pair_list`]); accepted lines (blank lines and `#` comments
//!   are skipped):
//!   - `SCENE ID_I ID_J`: a scene (sequence) name and two integer frame ids;
//!   - the SuperGlue ScanNet format, `NAME_I NAME_J [ROT_I ROT_J [K_I(9) K_J(9)
//!     T_ij(16)]]` with 2, 4 or 38 tokens, where the names are image paths such as
//!     `scene0711_00_frame-001680.jpg` or `scans_test/scene0711_00/color/1680.jpg`: the
//!     scene is the `sceneXXXX_YY` part, the frame id the last run of digits in the file
//!     stem after the scene. The EXIF rotations and intrinsics are not used; `T_ij`
//!     (SuperGlue's `T_0to1`, row-major 4x4 mapping camera-`i` points into camera `j`)
//!     is kept as the pair's reference pose.

use std::path::Path;

use anchorreg_geometry::Se3;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::RgbdError;
use crate::loaders::Sequence;
use crate::loaders::text::pose_from_matrix;

/// Training clips of `views` frames `gap` apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ClipSampler {
    /// Frames per clip.
    pub views: usize,
    /// Frames between consecutive views.
    pub gap: usize,
    /// Frames between consecutive clip starts in [`ClipSampler::clips`].
    pub start_stride: usize,
}

/// One clip: a sequence (its position in the caller's list) and the frame positions.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClipRef {
    /// Which sequence.
    pub sequence: usize,
    /// Frame positions in that sequence, increasing.
    pub frames: Vec<usize>,
}

impl ClipSampler {
    /// The paper's setting: 6 views 20 frames apart, a clip starting at every frame.
    pub fn paper() -> Self {
        Self {
            views: 6,
            gap: 20,
            start_stride: 1,
        }
    }

    fn check(&self) -> Result<(), RgbdError> {
        if self.views == 0 || self.gap == 0 || self.start_stride == 0 {
            return Err(RgbdError::InvalidArgument {
                reason: format!(
                    "clip sampler needs views, gap and start_stride >= 1, got {self:?}"
                ),
            });
        }
        Ok(())
    }

    /// Frames spanned by one clip, `(views - 1) * gap + 1`.
    pub fn span(&self) -> usize {
        (self.views.saturating_sub(1))
            .saturating_mul(self.gap)
            .saturating_add(1)
    }

    /// The clip starting at frame `start`.
    pub fn clip_at(&self, start: usize) -> Vec<usize> {
        (0..self.views).map(|v| start + v * self.gap).collect()
    }

    /// Number of valid clip starts in a sequence of `len` frames (all, ignoring the stride).
    fn valid_starts(&self, len: usize) -> usize {
        (len + 1).saturating_sub(self.span())
    }

    /// Every clip of a `len`-frame sequence, starts `start_stride` apart from frame 0.
    pub fn clips(&self, len: usize) -> Result<Vec<Vec<usize>>, RgbdError> {
        self.check()?;
        Ok((0..self.valid_starts(len))
            .step_by(self.start_stride)
            .map(|s| self.clip_at(s))
            .collect())
    }

    /// One epoch: every clip of every sequence (lengths `lens`), shuffled by `seed`.
    pub fn epoch(&self, lens: &[usize], seed: u64) -> Result<Vec<ClipRef>, RgbdError> {
        let mut all = Vec::new();
        for (sequence, &len) in lens.iter().enumerate() {
            for frames in self.clips(len)? {
                all.push(ClipRef { sequence, frames });
            }
        }
        self.check()?;
        all.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
        Ok(all)
    }

    /// `count` clips drawn uniformly (with replacement) over all valid starts of all
    /// sequences, ignoring the stride; the same seed gives the same clips.
    pub fn sample(
        &self,
        lens: &[usize],
        count: usize,
        seed: u64,
    ) -> Result<Vec<ClipRef>, RgbdError> {
        self.check()?;
        let starts: Vec<usize> = lens.iter().map(|&l| self.valid_starts(l)).collect();
        let total: usize = starts.iter().sum();
        if total == 0 {
            return Err(RgbdError::InvalidArgument {
                reason: format!(
                    "no sequence among {} has the {} frames a clip spans",
                    lens.len(),
                    self.span()
                ),
            });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::with_capacity(count);
        for _ in 0..count {
            let mut k = rng.random_range(0..total);
            let mut sequence = 0;
            while k >= starts[sequence] {
                k -= starts[sequence];
                sequence += 1;
            }
            out.push(ClipRef {
                sequence,
                frames: self.clip_at(k),
            });
        }
        Ok(out)
    }
}

fn check_gap(gap: usize) -> Result<(), RgbdError> {
    if gap == 0 {
        return Err(RgbdError::InvalidArgument {
            reason: "pair gap must be at least 1".into(),
        });
    }
    Ok(())
}

/// The UR&R test pairs of a `len`-frame sequence: `frames[::gap]` paired consecutively,
/// `(0, gap), (gap, 2 gap), ...`.
pub fn urr_test_pairs(len: usize, gap: usize) -> Result<Vec<(usize, usize)>, RgbdError> {
    check_gap(gap)?;
    let kept: Vec<usize> = (0..len).step_by(gap).collect();
    Ok(kept.windows(2).map(|w| (w[0], w[1])).collect())
}

/// Every pair `(i, i + gap)` of a `len`-frame sequence.
pub fn sliding_pairs(len: usize, gap: usize) -> Result<Vec<(usize, usize)>, RgbdError> {
    check_gap(gap)?;
    Ok((0..len.saturating_sub(gap)).map(|i| (i, i + gap)).collect())
}

/// One line of a pair list.
#[derive(Debug, Clone, PartialEq)]
pub struct PairListEntry {
    /// The scene / sequence name.
    pub scene: String,
    /// Dataset frame id of the source frame `i`.
    pub frame_i: u64,
    /// Dataset frame id of the target frame `j`.
    pub frame_j: u64,
    /// The list's reference `T_ij` (maps camera-`i` points into camera `j`), where given.
    pub relative_pose: Option<Se3>,
    /// 1-based line in the file.
    pub line: usize,
}

fn pair_error(path: &Path, line: usize, reason: impl Into<String>) -> RgbdError {
    RgbdError::Parse {
        path: path.to_path_buf(),
        line,
        reason: reason.into(),
    }
}

/// Finds `sceneXXXX_YY` in a token.
fn scannet_scene(token: &str) -> Option<&str> {
    let b = token.as_bytes();
    (0..b.len()).find_map(|start| {
        let s = token.get(start..start + 12)?;
        let sb = s.as_bytes();
        let ok = s.starts_with("scene")
            && sb[5..9].iter().all(u8::is_ascii_digit)
            && sb[9] == b'_'
            && sb[10..12].iter().all(u8::is_ascii_digit);
        ok.then_some(s)
    })
}

/// The frame id of an image name: the last digit run of the file stem after the scene.
fn frame_id_of(token: &str, scene: &str) -> Option<u64> {
    let file = token.rsplit('/').next()?;
    let stem = file.rsplit_once('.').map_or(file, |(s, _)| s);
    let stem = stem
        .find(scene)
        .map_or(stem, |at| &stem[at + scene.len()..]);
    // `end` follows an ASCII digit, so it is a char boundary; so is the start of the
    // digit run (the first byte after a possibly multi-byte non-digit).
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let head = stem[..end].trim_end_matches(|c: char| c.is_ascii_digit());
    stem[head.len()..end].parse().ok()
}

/// Parses a pair list (formats in the module documentation).
pub fn parse_pair_list(text: &str, path: &Path) -> Result<Vec<PairListEntry>, RgbdError> {
    let mut out = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let line_no = index + 1;
        if line.trim_start().starts_with('#') {
            continue;
        }
        let tokens: Vec<&str> = line.split_whitespace().collect();
        if tokens.is_empty() {
            continue;
        }
        if tokens.len() == 3
            && let (Ok(i), Ok(j)) = (tokens[1].parse::<u64>(), tokens[2].parse::<u64>())
        {
            out.push(PairListEntry {
                scene: tokens[0].to_string(),
                frame_i: i,
                frame_j: j,
                relative_pose: None,
                line: line_no,
            });
            continue;
        }
        if !matches!(tokens.len(), 2 | 4 | 38) {
            return Err(pair_error(
                path,
                line_no,
                format!(
                    "expected `SCENE ID_I ID_J` or 2, 4 or 38 SuperGlue tokens, found {}",
                    tokens.len()
                ),
            ));
        }
        let scene_of = |t: &'_ str| -> Result<String, RgbdError> {
            scannet_scene(t)
                .map(str::to_string)
                .ok_or_else(|| pair_error(path, line_no, format!("no sceneXXXX_YY name in `{t}`")))
        };
        let scene = scene_of(tokens[0])?;
        let scene_j = scene_of(tokens[1])?;
        let scene = scene.as_str();
        if scene != scene_j {
            return Err(pair_error(
                path,
                line_no,
                format!("pair spans two scenes, {scene} and {scene_j}"),
            ));
        }
        let id = |t: &str| {
            frame_id_of(t, scene)
                .ok_or_else(|| pair_error(path, line_no, format!("no frame number in `{t}`")))
        };
        let relative_pose = if tokens.len() == 38 {
            let mut values = [0.0f64; 16];
            for (v, t) in values.iter_mut().zip(&tokens[22..38]) {
                *v = t
                    .parse()
                    .map_err(|_| pair_error(path, line_no, format!("`{t}` is not a number")))?;
            }
            let m = nalgebra::Matrix4::from_row_slice(&values);
            let pose = pose_from_matrix(&m, path).map_err(|e| match e {
                RgbdError::Parse { reason, .. } => pair_error(path, line_no, reason),
                other => other,
            })?;
            Some(pose.ok_or_else(|| pair_error(path, line_no, "non-finite T_0to1"))?)
        } else {
            None
        };
        out.push(PairListEntry {
            scene: scene.to_string(),
            frame_i: id(tokens[0])?,
            frame_j: id(tokens[1])?,
            relative_pose,
            line: line_no,
        });
    }
    Ok(out)
}

/// Reads and parses a pair list file.
pub fn read_pair_list(path: &Path) -> Result<Vec<PairListEntry>, RgbdError> {
    let bytes = std::fs::read(path).map_err(|source| RgbdError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let text = String::from_utf8_lossy(&bytes);
    parse_pair_list(&text, path)
}

/// The positions in `sequence` of the list's pairs whose scene is the sequence's name; a
/// frame id the sequence lacks (e.g. dropped for an invalid pose) is an error naming the
/// list line.
pub fn resolve_pair_list(
    entries: &[PairListEntry],
    sequence: &Sequence,
    list_path: &Path,
) -> Result<Vec<(usize, usize)>, RgbdError> {
    entries
        .iter()
        .filter(|e| e.scene == sequence.name())
        .map(|e| {
            let find = |id: u64| {
                sequence.position_of(id).ok_or_else(|| {
                    pair_error(
                        list_path,
                        e.line,
                        format!("frame {id} is not in sequence {}", sequence.name()),
                    )
                })
            };
            Ok((find(e.frame_i)?, find(e.frame_j)?))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clips_are_gap_apart_and_fit() {
        let s = ClipSampler {
            views: 3,
            gap: 5,
            start_stride: 4,
        };
        assert_eq!(s.span(), 11);
        let clips = s.clips(20).unwrap();
        assert_eq!(clips[0], vec![0, 5, 10]);
        assert_eq!(clips.last().unwrap(), &vec![8, 13, 18]);
        assert_eq!(clips.len(), 3);
        assert!(s.clips(10).unwrap().is_empty());
        assert_eq!(s.clips(11).unwrap(), vec![vec![0, 5, 10]]);
    }

    #[test]
    fn sampling_is_deterministic_by_seed() {
        let s = ClipSampler::paper();
        let lens = [150, 90, 300];
        let a = s.sample(&lens, 64, 7).unwrap();
        let b = s.sample(&lens, 64, 7).unwrap();
        let c = s.sample(&lens, 64, 8).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        for clip in &a {
            assert_ne!(clip.sequence, 1, "sequence 1 is shorter than a clip");
            assert_eq!(clip.frames.len(), 6);
            assert!(*clip.frames.last().unwrap() < lens[clip.sequence]);
            assert!(clip.frames.windows(2).all(|w| w[1] - w[0] == 20));
        }
        let e1 = s.epoch(&lens, 3).unwrap();
        assert_eq!(e1, s.epoch(&lens, 3).unwrap());
        assert_eq!(e1.len(), (150 - 100) + (300 - 100));
        assert!(s.sample(&[10], 1, 0).is_err());
        let bad = ClipSampler { gap: 0, ..s };
        assert!(bad.clips(100).is_err());
    }

    #[test]
    fn sliding_pairs_cover_every_start() {
        assert_eq!(sliding_pairs(5, 2).unwrap(), vec![(0, 2), (1, 3), (2, 4)]);
        assert!(sliding_pairs(2, 2).unwrap().is_empty());
        assert!(sliding_pairs(5, 0).is_err());
    }

    #[test]
    fn pair_list_formats() {
        let text = "# pairs\n\
            scene0707_00 0 15\n\
            office 3160 3180\n\
            scene0711_00_frame-001680.jpg scene0711_00_frame-001995.jpg 0 0\n\
            scans_test/scene0712_01/color/15.jpg scans_test/scene0712_01/color/30.jpg\n";
        let p = Path::new("pairs.txt");
        let rows = parse_pair_list(text, p).unwrap();
        assert_eq!(rows.len(), 4);
        assert_eq!(
            (rows[0].scene.as_str(), rows[0].frame_i, rows[0].frame_j),
            ("scene0707_00", 0, 15)
        );
        assert_eq!(rows[1].scene, "office");
        assert_eq!(
            (rows[2].scene.as_str(), rows[2].frame_i, rows[2].frame_j),
            ("scene0711_00", 1680, 1995)
        );
        assert_eq!(
            (rows[3].scene.as_str(), rows[3].frame_i, rows[3].frame_j),
            ("scene0712_01", 15, 30)
        );
        assert_eq!(rows[3].line, 5);

        let mut full =
            String::from("scene0711_00_frame-001680.jpg scene0711_00_frame-001995.jpg 0 0");
        for _ in 0..2 {
            full.push_str(" 1163.45 0 653.626 0 1164.79 481.6 0 0 1");
        }
        full.push_str(" 1 0 0 0.5 0 1 0 0 0 0 1 0 0 0 0 1\n");
        let rows = parse_pair_list(&full, p).unwrap();
        let t = rows[0].relative_pose.unwrap();
        assert_eq!(t.translation.x, 0.5);

        // Non-ASCII text around the numbers (found by fuzzing) must not split a char.
        let rows = parse_pair_list("scene0001_00_é7.jpg scene0001_00_ü8.jpg\n", p).unwrap();
        assert_eq!((rows[0].frame_i, rows[0].frame_j), (7, 8));

        for bad in [
            "scene0707_00 0\n",
            "a.jpg b.jpg\n",
            "scene0707_00_1.jpg scene0708_00_2.jpg\n",
            "scene0707_00_frame.jpg scene0707_00_frame-2.jpg\n",
            "scene0707_00_1.jpg scene0707_00_2.jpg 0 0 1 2 3\n",
        ] {
            assert!(
                matches!(parse_pair_list(bad, p), Err(RgbdError::Parse { .. })),
                "{bad}"
            );
        }
    }
}
