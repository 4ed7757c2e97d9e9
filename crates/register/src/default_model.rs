//! The default model: the network trained with the CPU preset on rendered clips, embedded
//! in the library so that registering two frames needs no download and no path.
//!
//! The files live in the repository's `models/default/` (`network.safetensors`, its
//! `network.json` metadata and the `train-config.toml` it was trained with) and are
//! compiled into the crate. libtorch reads checkpoints from files, so the first call writes
//! them once into the cache directory (`$ANCHORREG_CACHE_DIR`, else
//! `$XDG_CACHE_HOME/anchorreg`, else `~/.cache/anchorreg`, else the system's temporary
//! directory), in a folder named by a hash of the weights, through a temporary folder and
//! a rename, so a crashed write is never read back and different models never collide.
//!
//! ```no_run
//! use anchorreg::default_model;
//! use anchorreg::RegistrarConfig;
//!
//! let registrar = default_model::registrar(RegistrarConfig::default())?;
//! # Ok::<(), anchorreg::RegisterError>(())
//! ```

use std::path::{Path, PathBuf};

use anchorreg_network::FeatureNetwork;

use crate::RegisterError;
use crate::registrar::{Registrar, RegistrarConfig};

/// The default model's weights (safetensors).
pub const WEIGHTS: &[u8] = include_bytes!("../../../models/default/network.safetensors");
/// The default model's checkpoint metadata (the network configuration, JSON).
pub const METADATA: &[u8] = include_bytes!("../../../models/default/network.json");
/// The training configuration (TOML) the default model was trained with.
pub const TRAIN_CONFIG: &str = include_str!("../../../models/default/train-config.toml");

/// The default model's checkpoint file, written to the cache directory on first use.
pub fn checkpoint_path() -> Result<PathBuf, RegisterError> {
    materialize(&cache_root())
}

/// The default network on libtorch's default device.
pub fn network() -> Result<FeatureNetwork, RegisterError> {
    network_on(anchorreg_network::default_device())
}

/// The default network on `device`.
pub fn network_on(device: tch::Device) -> Result<FeatureNetwork, RegisterError> {
    let path = checkpoint_path()?;
    Ok(FeatureNetwork::load(&path, device)?)
}

/// A [`Registrar`] with the default network and `config`.
pub fn registrar(config: RegistrarConfig) -> Result<Registrar, RegisterError> {
    Ok(Registrar::new(network()?, config))
}

/// A [`Registrar`] with the default network on `device` and `config`.
pub fn registrar_on(config: RegistrarConfig, device: tch::Device) -> Result<Registrar, RegisterError> {
    Ok(Registrar::new(network_on(device)?, config))
}

/// The folder the embedded files are written under.
fn cache_root() -> PathBuf {
    let from_env = |name: &str| std::env::var_os(name).filter(|v| !v.is_empty());
    if let Some(dir) = from_env("ANCHORREG_CACHE_DIR") {
        return PathBuf::from(dir);
    }
    if let Some(dir) = from_env("XDG_CACHE_HOME") {
        return PathBuf::from(dir).join("anchorreg");
    }
    if let Some(home) = from_env("HOME") {
        return PathBuf::from(home).join(".cache").join("anchorreg");
    }
    std::env::temp_dir().join("anchorreg")
}

/// 64-bit FNV-1a: a stable content hash for the cache folder's name.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Writes the embedded checkpoint under `root` unless it is already there; returns the
/// path of its `network.safetensors`.
fn materialize(root: &Path) -> Result<PathBuf, RegisterError> {
    let key = fnv1a(WEIGHTS) ^ fnv1a(METADATA).rotate_left(1);
    let dir = root.join("models").join(format!("default-{key:016x}"));
    let weights = dir.join("network.safetensors");
    if weights.is_file() && dir.join("network.json").is_file() {
        return Ok(weights);
    }
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| RegisterError::Io { path, source }
    };
    let parent = root.join("models");
    std::fs::create_dir_all(&parent).map_err(io(&parent))?;
    let partial = parent.join(format!("default-{key:016x}.{}.partial", std::process::id()));
    let _ = std::fs::remove_dir_all(&partial);
    std::fs::create_dir_all(&partial).map_err(io(&partial))?;
    let written = (|| {
        std::fs::write(partial.join("network.safetensors"), WEIGHTS).map_err(io(&partial))?;
        std::fs::write(partial.join("network.json"), METADATA).map_err(io(&partial))?;
        std::fs::write(partial.join("train-config.toml"), TRAIN_CONFIG).map_err(io(&partial))?;
        std::fs::rename(&partial, &dir).map_err(io(&dir))
    })();
    if written.is_err() {
        let _ = std::fs::remove_dir_all(&partial);
        // Another process may have renamed its own copy into place first.
        if weights.is_file() {
            return Ok(weights);
        }
    }
    written.map(|()| weights)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "anchorreg-default-model-{name}-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn the_embedded_checkpoint_is_written_once_and_loads() {
        let root = scratch("load");
        let first = materialize(&root).unwrap();
        let modified = std::fs::metadata(&first).unwrap().modified().unwrap();
        let second = materialize(&root).unwrap();
        assert_eq!(first, second);
        assert_eq!(
            std::fs::metadata(&second).unwrap().modified().unwrap(),
            modified
        );
        assert_eq!(std::fs::read(&first).unwrap(), WEIGHTS);
        let leftovers: Vec<_> = std::fs::read_dir(root.join("models"))
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().ends_with(".partial"))
            .collect();
        assert!(leftovers.is_empty());
        FeatureNetwork::load(&first, tch::Device::Cpu).unwrap();
        std::fs::remove_dir_all(&root).unwrap();
    }
}
