//! Checkpoints: the `VarStore` as a safetensors file plus a JSON side file (same stem,
//! `.json`) holding the configuration, the crate version, how the parameters were
//! initialised and the shape of every tensor; and the import of torchvision ResNet-18
//! weights.
//!
//! Loading is strict: every variable must be present with its exact shape, no extra tensor
//! may be present, and [`FeatureNetwork::load_weights`] refuses a checkpoint written for a
//! different configuration, naming the first differing field. Both files are written to a
//! temporary file in the target directory and renamed into place.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tch::{Device, Tensor};

use crate::backbone::torchvision_tensor_names;
use crate::config::NetworkConfig;
use crate::model::FeatureNetwork;
use crate::{NetworkError, Result};

/// The `format` field of every metadata file.
pub const CHECKPOINT_FORMAT: &str = "anchorreg-network-checkpoint";
/// Layout version of the metadata file.
pub const CHECKPOINT_FORMAT_VERSION: u32 = 1;

/// Where the backbone's parameters came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum BackboneInit {
    /// Random: Kaiming normal convolutions, unit batch norms (torchvision's scheme).
    Kaiming,
    /// Imported from a torchvision ResNet-18 state dict.
    TorchvisionResnet18 {
        /// File name of the imported safetensors file.
        source: String,
    },
}

/// How the network's parameters were initialised; recorded in every checkpoint.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Initialization {
    /// The backbone's origin.
    pub backbone: BackboneInit,
    /// The `tch::manual_seed` used before the random initialisation, when one was set.
    pub seed: Option<u64>,
}

impl Initialization {
    /// Random initialisation of every part.
    pub fn kaiming(seed: Option<u64>) -> Self {
        Self {
            backbone: BackboneInit::Kaiming,
            seed,
        }
    }
}

/// The JSON side file of a checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointMetadata {
    /// Always [`CHECKPOINT_FORMAT`].
    pub format: String,
    /// [`CHECKPOINT_FORMAT_VERSION`] at writing time.
    pub format_version: u32,
    /// Version of this crate that wrote the checkpoint.
    pub crate_version: String,
    /// The network configuration.
    pub config: NetworkConfig,
    /// How the parameters were initialised before any training.
    pub initialization: Initialization,
    /// Every tensor's shape by name.
    pub tensors: BTreeMap<String, Vec<i64>>,
}

/// The metadata file of a checkpoint: the same path with extension `.json`.
pub fn metadata_path(checkpoint: &Path) -> PathBuf {
    checkpoint.with_extension("json")
}

fn check_extension(path: &Path) -> Result<()> {
    if path.extension().and_then(|e| e.to_str()) == Some("safetensors") {
        Ok(())
    } else {
        Err(NetworkError::CheckpointExtension {
            path: path.to_path_buf(),
        })
    }
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> NetworkError + '_ {
    move |source| NetworkError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// A temporary sibling of `path` keeping its extension (libtorch picks the format by it).
fn temporary_sibling(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp{ext}", std::process::id()))
}


/// Reads and checks a checkpoint's metadata file (`checkpoint` is the `.safetensors` path).
pub fn read_metadata(checkpoint: &Path) -> Result<CheckpointMetadata> {
    let path = metadata_path(checkpoint);
    let text = std::fs::read_to_string(&path).map_err(io_error(&path))?;
    let meta: CheckpointMetadata =
        serde_json::from_str(&text).map_err(|source| NetworkError::Metadata {
            path: path.clone(),
            source,
        })?;
    if meta.format != CHECKPOINT_FORMAT || meta.format_version != CHECKPOINT_FORMAT_VERSION {
        return Err(NetworkError::ConfigMismatch {
            field: "format".to_string(),
            expected: format!("{CHECKPOINT_FORMAT} v{CHECKPOINT_FORMAT_VERSION}"),
            found: format!("{} v{}", meta.format, meta.format_version),
            file: path,
        });
    }
    Ok(meta)
}

/// Reads every tensor of a safetensors file by name.
fn read_tensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    std::fs::metadata(path).map_err(io_error(path))?;
    let tensors = Tensor::read_safetensors(path)
        .map_err(NetworkError::torch(format!("reading {}", path.display())))?;
    Ok(tensors.into_iter().collect())
}

/// The first leaf where two JSON values differ, as `(dotted path, left, right)`.
fn first_difference(
    prefix: &str,
    a: &serde_json::Value,
    b: &serde_json::Value,
) -> Option<(String, String, String)> {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            keys.into_iter().find_map(|key| {
                let path = if prefix.is_empty() {
                    key.clone()
                } else {
                    format!("{prefix}.{key}")
                };
                match (x.get(key), y.get(key)) {
                    (Some(u), Some(v)) => first_difference(&path, u, v),
                    (u, v) => Some((path, show(u), show(v))),
                }
            })
        }
        _ if a == b => None,
        _ => Some((prefix.to_string(), a.to_string(), b.to_string())),
    }
}

fn show(v: Option<&serde_json::Value>) -> String {
    v.map_or("(absent)".to_string(), |v| v.to_string())
}

impl FeatureNetwork {
    /// Writes the parameters to `path` (must end in `.safetensors`) and the metadata to
    /// [`metadata_path`]`(path)`, each atomically.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        check_extension(path)?;
        let tmp = temporary_sibling(path);
        self.vs
            .save(&tmp)
            .map_err(NetworkError::torch(format!("writing {}", tmp.display())))?;
        std::fs::rename(&tmp, path).map_err(|source| {
            let _ = std::fs::remove_file(&tmp);
            NetworkError::Io {
                path: path.to_path_buf(),
                source,
            }
        })?;
        let meta = CheckpointMetadata {
            format: CHECKPOINT_FORMAT.to_string(),
            format_version: CHECKPOINT_FORMAT_VERSION,
            crate_version: env!("CARGO_PKG_VERSION").to_string(),
            config: self.config.clone(),
            initialization: self.initialization.clone(),
            tensors: self.variable_shapes().into_iter().collect(),
        };
        let meta_path = metadata_path(path);
        let text =
            serde_json::to_string_pretty(&meta).map_err(|source| NetworkError::Metadata {
                path: meta_path.clone(),
                source,
            })?;
        anchorreg_rgbd::writer::write_atomic(&meta_path, text.as_bytes()).map_err(|e| match e {
            anchorreg_rgbd::RgbdError::Io { path, source } => NetworkError::Io { path, source },
            other => NetworkError::Io {
                path: meta_path.clone(),
                source: std::io::Error::other(other.to_string()),
            },
        })
    }

    /// Rebuilds the network a checkpoint was written by (configuration from its metadata) on
    /// `device` and loads its parameters.
    pub fn load(path: impl AsRef<Path>, device: Device) -> Result<Self> {
        let path = path.as_ref();
        check_extension(path)?;
        let meta = read_metadata(path)?;
        let mut net = Self::build(&meta.config, device, meta.initialization.clone())?;
        net.load_tensors_strict(path)?;
        Ok(net)
    }

    /// Loads a checkpoint's parameters into this network; fails when the checkpoint's
    /// configuration differs from this network's (naming the first differing field) or when
    /// any tensor is missing, extra or of another shape (naming it).
    pub fn load_weights(&mut self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        check_extension(path)?;
        let meta = read_metadata(path)?;
        if meta.config != self.config {
            let to_value = |c: &NetworkConfig| serde_json::to_value(c).unwrap_or_default();
            let (field, expected, found) =
                first_difference("", &to_value(&self.config), &to_value(&meta.config))
                    .unwrap_or_else(|| ("config".to_string(), String::new(), String::new()));
            return Err(NetworkError::ConfigMismatch {
                field,
                expected,
                found,
                file: metadata_path(path),
            });
        }
        self.load_tensors_strict(path)?;
        self.initialization = meta.initialization;
        Ok(())
    }

    fn load_tensors_strict(&mut self, path: &Path) -> Result<()> {
        let stored = read_tensors(path)?;
        let mut variables: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        variables.sort_by(|a, b| a.0.cmp(&b.0));
        for (name, var) in &variables {
            let src = stored
                .get(name)
                .ok_or_else(|| NetworkError::MissingTensor {
                    tensor: name.clone(),
                    file: path.to_path_buf(),
                })?;
            if src.size() != var.size() {
                return Err(NetworkError::TensorShapeMismatch {
                    tensor: name.clone(),
                    file: path.to_path_buf(),
                    expected: var.size(),
                    found: src.size(),
                });
            }
        }
        let mut extra: Vec<&String> = stored
            .keys()
            .filter(|k| !variables.iter().any(|(n, _)| n == *k))
            .collect();
        extra.sort();
        if let Some(name) = extra.first() {
            return Err(NetworkError::UnexpectedTensor {
                tensor: (*name).clone(),
                file: path.to_path_buf(),
            });
        }
        copy_into(&mut variables, &stored, path, |name| name.to_string())
    }

    /// Imports torchvision ResNet-18 weights into the backbone from a safetensors file whose
    /// tensors carry torchvision's names (`conv1.weight`, `bn1.running_mean`,
    /// `layer1.0.conv1.weight`, ...), e.g. written by `data-scripts/convert_resnet18_weights.py`.
    /// Tensors the stem does not use (`layer2`.., `fc`, `num_batches_tracked`) are ignored;
    /// a missing or misshapen tensor is an error naming it. The initialisation record notes
    /// the source file.
    pub fn import_torchvision_resnet18(&mut self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let stored = read_tensors(path)?;
        let all = self.vs.variables();
        let mut variables = Vec::new();
        for name in torchvision_tensor_names() {
            let full = format!("backbone.{name}");
            let var = all.get(&full).ok_or_else(|| NetworkError::MissingTensor {
                tensor: full.clone(),
                file: path.to_path_buf(),
            })?;
            let src = stored
                .get(&name)
                .ok_or_else(|| NetworkError::MissingTensor {
                    tensor: name.clone(),
                    file: path.to_path_buf(),
                })?;
            if src.size() != var.size() {
                return Err(NetworkError::TensorShapeMismatch {
                    tensor: name.clone(),
                    file: path.to_path_buf(),
                    expected: var.size(),
                    found: src.size(),
                });
            }
            variables.push((full, var.shallow_clone()));
        }
        copy_into(&mut variables, &stored, path, |full| {
            full.trim_start_matches("backbone.").to_string()
        })?;
        self.initialization.backbone = BackboneInit::TorchvisionResnet18 {
            source: path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        };
        Ok(())
    }
}

/// Copies `stored[source_name(var)]` into every variable (shapes already checked).
fn copy_into(
    variables: &mut [(String, Tensor)],
    stored: &HashMap<String, Tensor>,
    path: &Path,
    source_name: impl Fn(&str) -> String,
) -> Result<()> {
    tch::no_grad(|| {
        for (name, var) in variables.iter_mut() {
            let key = source_name(name);
            let src = stored
                .get(&key)
                .ok_or_else(|| NetworkError::MissingTensor {
                    tensor: key.clone(),
                    file: path.to_path_buf(),
                })?;
            let src = src.to_device(var.device()).to_kind(var.kind());
            var.f_copy_(&src).map_err(NetworkError::torch(format!(
                "copying `{key}` from {}",
                path.display()
            )))?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_difference_names_the_nested_field() {
        let mut a = NetworkConfig::default();
        let b = a.clone();
        a.attention.embedding_dim = 32;
        let va = serde_json::to_value(&a).unwrap();
        let vb = serde_json::to_value(&b).unwrap();
        let (field, x, y) = first_difference("", &va, &vb).unwrap();
        assert_eq!(field, "attention.embedding_dim");
        assert_eq!((x.as_str(), y.as_str()), ("32", "64"));
        assert!(first_difference("", &vb, &vb).is_none());
    }

    #[test]
    fn temporary_sibling_keeps_directory_and_extension() {
        let tmp = temporary_sibling(Path::new("/a/b/model.safetensors"));
        assert_eq!(tmp.parent(), Some(Path::new("/a/b")));
        assert_eq!(
            tmp.extension().and_then(|e| e.to_str()),
            Some("safetensors")
        );
    }

    #[test]
    fn wrong_extension_is_rejected() {
        assert!(matches!(
            check_extension(Path::new("model.pt")),
            Err(NetworkError::CheckpointExtension { .. })
        ));
    }
}
