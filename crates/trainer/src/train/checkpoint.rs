//! Training checkpoints: everything a run needs to take exactly the next step it would
//! have taken uninterrupted.
//!
//! `RUN_DIR/checkpoints/step-XXXXXXXX/` holds
//! - `network.safetensors` + `network.json`: the network's `VarStore` (batch-norm running
//!   statistics included) with its metadata, as the network crate writes them;
//! - `adam.safetensors`: Adam's moments and step count;
//! - `state.json`: [`TrainState`] (the step counter, which also fixes the data position
//!   and every seed of the next step, see [`super::data`]).
//!
//! A checkpoint is assembled in a hidden temporary directory and renamed into place, and
//! `checkpoints/latest` (the directory's name) is rewritten atomically afterwards, so an
//! interruption never leaves a half-written checkpoint behind `latest`. Parameters that
//! are not finite are refused before anything is written.

use std::path::{Path, PathBuf};

use anchorreg_network::FeatureNetwork;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use anchorreg_rgbd::writer::write_atomic;

use crate::adam::Adam;
use crate::config::TrainConfig;
use crate::{TrainerError, adam};

/// The weights file a path names: the path itself, or a checkpoint or model directory's
/// `network.safetensors`.
pub fn weights_file(path: &Path) -> PathBuf {
    if path.is_dir() {
        path.join("network.safetensors")
    } else {
        path.to_path_buf()
    }
}

/// The bookkeeping of a run beside the network and optimizer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainState {
    /// The next training step to run (steps `0..step` are done).
    pub step: usize,
    /// Steps skipped because their loss or gradients were not finite.
    pub skipped: usize,
    /// The run's configuration.
    pub config: TrainConfig,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainerError + '_ {
    move |source| TrainerError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The name of the first variable holding a NaN or infinity, if any.
pub fn first_non_finite(variables: &[(String, Tensor)]) -> Option<String> {
    variables
        .iter()
        .find(|(_, t)| t.isfinite().all().int64_value(&[]) == 0)
        .map(|(n, _)| n.clone())
}

/// The checkpoint directory of a run.
pub fn checkpoints_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

/// Writes a checkpoint of `state.step` into `run_dir` and points `latest` at it.
/// Returns the checkpoint's directory.
pub fn save(
    run_dir: &Path,
    net: &FeatureNetwork,
    optimizer: &Adam,
    state: &TrainState,
) -> Result<PathBuf, TrainerError> {
    let variables: Vec<(String, Tensor)> = net.var_store().variables().into_iter().collect();
    if let Some(name) = first_non_finite(&variables) {
        return Err(TrainerError::NonFinite {
            what: format!(
                "parameter {name} at step {}; checkpoint not written",
                state.step
            ),
        });
    }
    let root = checkpoints_dir(run_dir);
    std::fs::create_dir_all(&root).map_err(io(&root))?;
    let name = format!("step-{:08}", state.step);
    let tmp = root.join(format!(".{name}.{}.tmp", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    net.save(tmp.join("network.safetensors"))?;
    optimizer.save(&tmp.join("adam.safetensors"))?;
    let json = serde_json::to_string_pretty(state).map_err(|e| TrainerError::Config {
        reason: format!("serializing the training state: {e}"),
    })?;
    std::fs::write(tmp.join("state.json"), json).map_err(io(&tmp))?;
    let dir = root.join(&name);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(io(&dir))?;
    }
    std::fs::rename(&tmp, &dir).map_err(io(&dir))?;
    write_atomic(&root.join("latest"), name.as_bytes())?;
    Ok(dir)
}

/// The directory `checkpoints/latest` names, if the run has a checkpoint.
pub fn latest(run_dir: &Path) -> Result<Option<PathBuf>, TrainerError> {
    let pointer = checkpoints_dir(run_dir).join("latest");
    if !pointer.exists() {
        return Ok(None);
    }
    let name = std::fs::read_to_string(&pointer).map_err(io(&pointer))?;
    let dir = checkpoints_dir(run_dir).join(name.trim());
    if !dir.join("state.json").exists() {
        return Err(TrainerError::Data {
            reason: format!(
                "{} names {}, which holds no state.json",
                pointer.display(),
                dir.display()
            ),
        });
    }
    Ok(Some(dir))
}

/// Reads a checkpoint's state.
pub fn read_state(dir: &Path) -> Result<TrainState, TrainerError> {
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    serde_json::from_str(&text).map_err(|e| TrainerError::Config {
        reason: format!("{}: {e}", path.display()),
    })
}

/// Loads a checkpoint into `net` (which must have the checkpoint's configuration) and a
/// fresh optimizer with `config`'s hyper-parameters; returns the state.
pub fn load(
    dir: &Path,
    net: &mut FeatureNetwork,
    config: &TrainConfig,
) -> Result<(Adam, TrainState), TrainerError> {
    let state = read_state(dir)?;
    // Any kernel and batch-norm mode: a resume may freeze the backbone (and its batch
    // norms), which changes no parameter; the run's configuration was compared already.
    net.load_weights_any_kernel(dir.join("network.safetensors"))?;
    let o = &config.optim;
    let mut optimizer = adam::Adam::new(o.learning_rate, o.betas, o.epsilon);
    optimizer.load(&dir.join("adam.safetensors"))?;
    Ok((optimizer, state))
}
