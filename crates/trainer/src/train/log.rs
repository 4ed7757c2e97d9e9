//! Metrics as JSON lines: one object per training step in `steps.jsonl`, one per
//! validation in `validation.jsonl`, appended and flushed line by line so a crashed run
//! keeps everything up to its last step. On resume, lines of steps at or after the
//! resumed step are dropped first, so each step appears once.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::TrainerError;
use crate::pipeline::{SkipCounts, StageTimes};

/// Seconds per stage of one training step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StepSeconds {
    /// Backbone and descriptor heads.
    pub features: f64,
    /// Coarse Sinkhorn between every pair.
    pub coarse_matching: f64,
    /// Multi-matching, initial poses and anchor refinement.
    pub multi_matching: f64,
    /// Attention, windows, costs and pixel Sinkhorn.
    pub fine_matching: f64,
    /// Kabsch, GRU, retraction and synchronization.
    pub pose_block: f64,
    /// The backward pass through the tape and the network.
    pub backward: f64,
    /// Preparing the clip (rendering or loading included).
    pub data: f64,
    /// The whole step.
    pub total: f64,
}

impl StepSeconds {
    /// The forward stages of `times`, the rest zero.
    pub fn from_stages(times: &StageTimes) -> Self {
        Self {
            features: times.features,
            coarse_matching: times.coarse_matching,
            multi_matching: times.multi_matching,
            fine_matching: times.fine_matching,
            pose_block: times.pose_block,
            ..Self::default()
        }
    }
}

/// One training step's line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// The step index (0-based).
    pub step: usize,
    /// The total loss (`None` when not finite).
    pub loss: Option<f64>,
    /// The cycle-consistency loss.
    pub cycle: Option<f64>,
    /// The weighted registration loss.
    pub registration: Option<f64>,
    /// Anchors found.
    pub anchors: usize,
    /// The multi-matching's cycle error.
    pub anchor_cycle_error: Option<f64>,
    /// The gradient's global norm before clipping (`None` when not finite or not computed).
    pub grad_norm: Option<f64>,
    /// Whether the gradient was scaled down to `optim.grad_clip`.
    pub clipped: bool,
    /// Why the step was skipped (non-finite loss or gradient, every pair failed), if it
    /// was.
    pub skipped: Option<String>,
    /// What the forward pass left out (pairs, windows, anchors, fallbacks); all zero when
    /// nothing was, and for logs written before the counts existed.
    #[serde(default)]
    pub left_out: SkipCounts,
    /// The source the clip came from, where several are mixed (`data.sources`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// The learning rate of the step's update (absent in logs written before it was
    /// recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learning_rate: Option<f64>,
    /// Seconds per stage.
    pub seconds: StepSeconds,
}

/// A finite value or `None` (JSON has no NaN).
pub fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// An append-only JSON-lines file.
pub struct JsonLines {
    path: PathBuf,
    file: File,
}

impl JsonLines {
    /// Opens `path` for appending, first dropping every line whose `step` field is at
    /// least `keep_below` (lines without one are kept).
    pub fn open(path: &Path, keep_below: usize) -> Result<Self, TrainerError> {
        let io = |source| TrainerError::Io {
            path: path.to_path_buf(),
            source,
        };
        if path.exists() {
            let reader = BufReader::new(File::open(path).map_err(io)?);
            let mut kept = String::new();
            for line in reader.lines() {
                let line = line.map_err(io)?;
                let step = serde_json::from_str::<serde_json::Value>(&line)
                    .ok()
                    .and_then(|v| v.get("step").and_then(serde_json::Value::as_u64));
                if step.is_none_or(|s| (s as usize) < keep_below) && !line.trim().is_empty() {
                    kept.push_str(&line);
                    kept.push('\n');
                }
            }
            anchorreg_rgbd::writer::write_atomic(path, kept.as_bytes())?;
        }
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io)?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Appends one object as a line and flushes.
    pub fn write<T: Serialize>(&mut self, value: &T) -> Result<(), TrainerError> {
        let mut line = serde_json::to_string(value).map_err(|e| TrainerError::Config {
            reason: format!("serializing a line of {}: {e}", self.path.display()),
        })?;
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .and_then(|()| self.file.flush())
            .map_err(|source| TrainerError::Io {
                path: self.path.clone(),
                source,
            })
    }
}

/// Reads every step record of a `steps.jsonl` file.
pub fn read_steps(path: &Path) -> Result<Vec<StepRecord>, TrainerError> {
    let text = std::fs::read_to_string(path).map_err(|source| TrainerError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(k, l)| {
            serde_json::from_str(l).map_err(|e| TrainerError::Data {
                reason: format!("{} line {}: {e}", path.display(), k + 1),
            })
        })
        .collect()
}
