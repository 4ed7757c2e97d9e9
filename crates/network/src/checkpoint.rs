//! Checkpoints: the `VarStore` as a safetensors file plus a JSON side file (same stem,
//! `.json`) holding the configuration, the crate version, how the parameters were
//! initialised and the shape of every tensor; and the import of torchvision ResNet-18
//! weights.
//!
//! Loading is strict: every variable must be present with its exact shape, no extra tensor
//! may be present, every floating-point value must be finite (a NaN or infinite weight is
//! [`NetworkError::InputValue`] naming the tensor and the file), and
//! [`FeatureNetwork::load_weights`] refuses a checkpoint written for a different
//! configuration, naming the first differing field. Both files are written to a
//! temporary file in the target directory and renamed into place.
//!
//! [`FeatureNetwork::from_bytes`] loads a checkpoint from the two files' bytes in memory
//! (e.g. embedded with `include_bytes!`) with the same checks, writing no file.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use tch::{Device, Tensor};

use crate::backbone::torchvision_tensor_names;
use crate::config::NetworkConfig;
use crate::model::FeatureNetwork;
use crate::{NetworkError, Result};

/// The label that stands for the file in errors about a checkpoint loaded from memory.
pub const IN_MEMORY_LABEL: &str = "<in-memory checkpoint>";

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
    let bytes = std::fs::read(&path).map_err(io_error(&path))?;
    parse_metadata(&bytes, &path)
}

/// Parses and checks metadata JSON (format name and version); `file` names it in errors.
fn parse_metadata(bytes: &[u8], file: &Path) -> Result<CheckpointMetadata> {
    let meta: CheckpointMetadata =
        serde_json::from_slice(bytes).map_err(|source| NetworkError::Metadata {
            path: file.to_path_buf(),
            source,
        })?;
    if meta.format != CHECKPOINT_FORMAT || meta.format_version != CHECKPOINT_FORMAT_VERSION {
        return Err(NetworkError::ConfigMismatch {
            field: "format".to_string(),
            expected: format!("{CHECKPOINT_FORMAT} v{CHECKPOINT_FORMAT_VERSION}"),
            found: format!("{} v{}", meta.format, meta.format_version),
            file: file.to_path_buf(),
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

/// Deserializes every tensor of safetensors data in memory by name (on the CPU); `file`
/// names the data in errors.
fn tensors_from_bytes(bytes: &[u8], file: &Path) -> Result<HashMap<String, Tensor>> {
    let data = SafeTensors::deserialize(bytes).map_err(|source| NetworkError::Safetensors {
        file: file.to_path_buf(),
        source,
    })?;
    data.tensors()
        .into_iter()
        .map(|(name, view)| {
            let tensor = view_to_tensor(&name, &view, file)?;
            Ok((name, tensor))
        })
        .collect()
}

/// One safetensors view as a CPU tensor of its dtype and shape, decoding the little-endian
/// bytes element by element (the data need not be aligned).
fn view_to_tensor(name: &str, view: &TensorView<'_>, file: &Path) -> Result<Tensor> {
    fn decode<const N: usize, T>(data: &[u8], from_le: fn([u8; N]) -> T) -> Vec<T> {
        data.chunks_exact(N)
            .map(|chunk| {
                let mut bytes = [0u8; N];
                bytes.copy_from_slice(chunk);
                from_le(bytes)
            })
            .collect()
    }
    let data = view.data();
    let flat = match view.dtype() {
        Dtype::F32 => Tensor::from_slice(&decode(data, f32::from_le_bytes)),
        Dtype::F64 => Tensor::from_slice(&decode(data, f64::from_le_bytes)),
        Dtype::I64 => Tensor::from_slice(&decode(data, i64::from_le_bytes)),
        Dtype::I32 => Tensor::from_slice(&decode(data, i32::from_le_bytes)),
        Dtype::I16 => Tensor::from_slice(&decode(data, i16::from_le_bytes)),
        Dtype::I8 => Tensor::from_slice(&decode(data, i8::from_le_bytes)),
        Dtype::U8 => Tensor::from_slice(data),
        Dtype::BOOL => Tensor::from_slice(&data.iter().map(|&b| b != 0).collect::<Vec<_>>()),
        other => {
            return Err(NetworkError::UnsupportedDtype {
                tensor: name.to_string(),
                file: file.to_path_buf(),
                dtype: format!("{other:?}"),
            });
        }
    };
    // `deserialize` checked that every shape fits the buffer, so each dimension fits i64.
    let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
    flat.f_view(shape.as_slice())
        .map_err(NetworkError::torch(format!(
            "shaping `{name}` from {} as {shape:?}",
            file.display()
        )))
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
        let stored = read_tensors(path)?;
        net.load_tensors_strict(&stored, path)?;
        Ok(net)
    }

    /// Rebuilds and loads a checkpoint from its two files' bytes in memory, `metadata_json`
    /// (the `.json` side file) and `weights_safetensors` (the `.safetensors` file), on
    /// `device`, with the checks of [`FeatureNetwork::load`] and without touching the file
    /// system. Errors name the data [`IN_MEMORY_LABEL`] where a file would be named: a
    /// malformed metadata ([`NetworkError::Metadata`]) or safetensors
    /// ([`NetworkError::Safetensors`]) buffer, a tensor of an unsupported dtype
    /// ([`NetworkError::UnsupportedDtype`]; float, integer and bool dtypes are read, not
    /// F16/BF16), a missing, extra or misshapen tensor.
    pub fn from_bytes(
        metadata_json: &[u8],
        weights_safetensors: &[u8],
        device: Device,
    ) -> Result<Self> {
        let label = Path::new(IN_MEMORY_LABEL);
        let meta = parse_metadata(metadata_json, label)?;
        let stored = tensors_from_bytes(weights_safetensors, label)?;
        let mut net = Self::build(&meta.config, device, meta.initialization)?;
        net.load_tensors_strict(&stored, label)?;
        Ok(net)
    }

    /// Loads a checkpoint's parameters into this network; fails when the checkpoint's
    /// configuration differs from this network's (naming the first differing field) or when
    /// any tensor is missing, extra or of another shape (naming it).
    pub fn load_weights(&mut self, path: impl AsRef<Path>) -> Result<()> {
        self.load_weights_matching(path.as_ref(), false)
    }

    /// As [`Self::load_weights`], but the checkpoint may have been trained with another
    /// attention kernel (`attention.mode`) or batch-norm mode (`backbone.freeze_batch_norm`):
    /// neither holds parameters, so a network trained one way starts training the other
    /// (a warm start).
    pub fn load_weights_any_kernel(&mut self, path: impl AsRef<Path>) -> Result<()> {
        self.load_weights_matching(path.as_ref(), true)
    }

    fn load_weights_matching(&mut self, path: &Path, any_kernel: bool) -> Result<()> {
        check_extension(path)?;
        let mut meta = read_metadata(path)?;
        if any_kernel {
            meta.config.attention.mode = self.config.attention.mode;
            meta.config.backbone.freeze_batch_norm = self.config.backbone.freeze_batch_norm;
        }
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
        let stored = read_tensors(path)?;
        self.load_tensors_strict(&stored, path)?;
        self.initialization = meta.initialization;
        Ok(())
    }

    /// Copies `stored` into every variable after checking that each is present with its
    /// shape and that nothing else is; `file` names the source in errors.
    fn load_tensors_strict(&mut self, stored: &HashMap<String, Tensor>, file: &Path) -> Result<()> {
        let mut variables: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        variables.sort_by(|a, b| a.0.cmp(&b.0));
        for (name, var) in &variables {
            stored_like(stored, name, var, file)?;
        }
        let mut extra: Vec<&String> = stored
            .keys()
            .filter(|k| !variables.iter().any(|(n, _)| n == *k))
            .collect();
        extra.sort();
        if let Some(name) = extra.first() {
            return Err(NetworkError::UnexpectedTensor {
                tensor: (*name).clone(),
                file: file.to_path_buf(),
            });
        }
        for (name, _) in &variables {
            if let Some(src) = stored.get(name) {
                check_finite(name, src, file)?;
            }
        }
        copy_into(&mut variables, stored, file, |name| name.to_string())
    }

    /// Loads only the backbone (`backbone.*`: the stem's weights and batch-norm statistics)
    /// from a checkpoint or model's `network.safetensors`, leaving the rest of this network
    /// as it is. The file's configuration is not compared (the stem's variables are the same
    /// under every configuration); a missing, misshapen or non-finite backbone tensor is an
    /// error naming it and the file.
    pub fn load_backbone_weights(&mut self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        check_extension(path)?;
        let stored = read_tensors(path)?;
        let mut variables: Vec<(String, Tensor)> = self
            .vs
            .variables()
            .into_iter()
            .filter(|(name, _)| name.starts_with("backbone."))
            .collect();
        variables.sort_by(|a, b| a.0.cmp(&b.0));
        for (name, var) in &variables {
            check_finite(name, stored_like(&stored, name, var, path)?, path)?;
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
            stored_like(&stored, &name, var, path)?;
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

/// Fails with [`NetworkError::InputValue`] (input `checkpoint`) naming the tensor, the
/// file and how many of its values are NaN or infinite when any is: a network with such a
/// weight gives no usable feature, so the checkpoint is refused when it is loaded rather
/// than at the first registration.
fn check_finite(name: &str, tensor: &Tensor, file: &Path) -> Result<()> {
    if !tensor.is_floating_point() {
        return Ok(());
    }
    let bad = tch::no_grad(|| {
        tensor
            .isfinite()
            .logical_not()
            .sum(tch::Kind::Int64)
            .int64_value(&[])
    });
    if bad == 0 {
        return Ok(());
    }
    Err(NetworkError::InputValue {
        name: "checkpoint",
        reason: format!(
            "tensor `{name}` in {} holds {bad} non-finite value(s) (NaN or infinite) of {}",
            file.display(),
            tensor.numel()
        ),
    })
}

/// `stored[key]` when it is there with `var`'s shape; else the error naming `key` and `file`.
fn stored_like<'a>(
    stored: &'a HashMap<String, Tensor>,
    key: &str,
    var: &Tensor,
    file: &Path,
) -> Result<&'a Tensor> {
    let src = stored.get(key).ok_or_else(|| NetworkError::MissingTensor {
        tensor: key.to_string(),
        file: file.to_path_buf(),
    })?;
    if src.size() != var.size() {
        return Err(NetworkError::TensorShapeMismatch {
            tensor: key.to_string(),
            file: file.to_path_buf(),
            expected: var.size(),
            found: src.size(),
        });
    }
    Ok(src)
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

    /// A fresh directory under the system's temporary directory.
    fn scratch_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "anchorreg-network-checkpoint-{name}-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// A small seeded network saved to `name/model.safetensors`: the directory, the
    /// network, and the bytes of its metadata and weights files.
    fn saved(name: &str) -> (PathBuf, FeatureNetwork, Vec<u8>, Vec<u8>) {
        let dir = scratch_dir(name);
        let path = dir.join("model.safetensors");
        let net = FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, 5).unwrap();
        net.save(&path).unwrap();
        let meta = std::fs::read(metadata_path(&path)).unwrap();
        let weights = std::fs::read(&path).unwrap();
        (dir, net, meta, weights)
    }

    /// The tensor's raw bytes, for a bit-for-bit comparison.
    fn raw(t: &Tensor) -> Vec<u8> {
        let t = t.contiguous();
        let numel = t.numel();
        let mut bytes = vec![0u8; numel * t.kind().elt_size_in_bytes()];
        t.copy_data_u8(&mut bytes, numel);
        bytes
    }

    fn assert_same_variables(a: &FeatureNetwork, b: &FeatureNetwork) {
        let a = a.var_store().variables();
        let b = b.var_store().variables();
        assert_eq!(a.len(), b.len());
        for (name, t) in &a {
            let u = &b[name];
            assert_eq!((t.size(), t.kind()), (u.size(), u.kind()), "{name}");
            assert!(raw(t) == raw(u), "{name} differs");
        }
    }

    /// Safetensors bytes holding `tensors` (name, dtype, shape, little-endian data).
    fn safetensors_bytes(tensors: &[(&str, Dtype, Vec<usize>, Vec<u8>)]) -> Vec<u8> {
        let views: Vec<(&str, TensorView<'_>)> = tensors
            .iter()
            .map(|(name, dtype, shape, data)| {
                (*name, TensorView::new(*dtype, shape.clone(), data).unwrap())
            })
            .collect();
        safetensors::serialize(views, &None).unwrap()
    }

    /// The weights without `skip`, plus `extra` tensors.
    fn rewritten(
        weights: &[u8],
        skip: Option<&str>,
        extra: &[(&str, Dtype, Vec<usize>, Vec<u8>)],
    ) -> Vec<u8> {
        let data = SafeTensors::deserialize(weights).unwrap();
        let mut tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = data
            .tensors()
            .into_iter()
            .filter(|(name, _)| Some(name.as_str()) != skip)
            .map(|(name, view)| {
                let (dtype, data) = (view.dtype(), view.data().to_vec());
                (name, dtype, view.shape().to_vec(), data)
            })
            .collect();
        tensors.extend(
            extra
                .iter()
                .map(|(n, d, s, b)| (n.to_string(), *d, s.clone(), b.clone())),
        );
        let borrowed: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = tensors
            .iter()
            .map(|(n, d, s, b)| (n.as_str(), *d, s.clone(), b.clone()))
            .collect();
        safetensors_bytes(&borrowed)
    }

    fn is_in_memory(file: &Path) -> bool {
        file == Path::new(IN_MEMORY_LABEL)
    }

    #[test]
    fn a_non_finite_weight_is_refused_naming_the_tensor_and_the_file() {
        let (dir, _, meta, weights) = saved("non-finite");
        let name = "backbone.conv1.weight";
        let data = SafeTensors::deserialize(&weights).unwrap();
        let view = data.tensor(name).unwrap();
        let mut bytes = view.data().to_vec();
        bytes[..4].copy_from_slice(&f32::NAN.to_le_bytes());
        bytes[4..8].copy_from_slice(&f32::INFINITY.to_le_bytes());
        let spoiled = rewritten(
            &weights,
            Some(name),
            &[(name, Dtype::F32, view.shape().to_vec(), bytes)],
        );
        let path = dir.join("model.safetensors");
        std::fs::write(&path, &spoiled).unwrap();
        for (result, file) in [
            (
                FeatureNetwork::load(&path, Device::Cpu),
                path.display().to_string(),
            ),
            (
                FeatureNetwork::from_bytes(&meta, &spoiled, Device::Cpu),
                IN_MEMORY_LABEL.to_string(),
            ),
        ] {
            match result {
                Err(NetworkError::InputValue {
                    name: "checkpoint",
                    reason,
                }) => {
                    assert!(reason.contains(name) && reason.contains(&file), "{reason}");
                    assert!(reason.contains("2 non-finite"), "{reason}");
                }
                Err(other) => panic!("{other}"),
                Ok(_) => panic!("a NaN weight was loaded"),
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn from_bytes_equals_the_path_loaded_network_bit_for_bit() {
        let (dir, net, meta, weights) = saved("from-bytes");
        let from_path = FeatureNetwork::load(dir.join("model.safetensors"), Device::Cpu).unwrap();
        let from_bytes = FeatureNetwork::from_bytes(&meta, &weights, Device::Cpu).unwrap();
        assert_eq!(from_bytes.config(), from_path.config());
        assert_eq!(from_bytes.initialization(), from_path.initialization());
        assert_same_variables(&from_bytes, &from_path);
        assert_same_variables(&from_bytes, &net);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn corrupt_bytes_give_typed_errors() {
        let (dir, _net, meta, weights) = saved("corrupt");
        std::fs::remove_dir_all(&dir).unwrap();
        let load = |m: &[u8], w: &[u8]| FeatureNetwork::from_bytes(m, w, Device::Cpu);

        match load(&meta, &weights[..weights.len() - 7]) {
            Err(NetworkError::Safetensors { file, .. }) => assert!(is_in_memory(&file)),
            other => panic!("truncated weights: {:?}", other.err()),
        }
        match load(&meta, &weights[..4]) {
            Err(NetworkError::Safetensors { .. }) => {}
            other => panic!("a 4-byte buffer: {:?}", other.err()),
        }
        match load(b"{\"format\": 3", &weights) {
            Err(NetworkError::Metadata { path, .. }) => assert!(is_in_memory(&path)),
            other => panic!("broken JSON: {:?}", other.err()),
        }
        let text = String::from_utf8(meta.clone()).unwrap();
        let wrong_format = text.replace(CHECKPOINT_FORMAT, "something-else");
        match load(wrong_format.as_bytes(), &weights) {
            Err(NetworkError::ConfigMismatch { field, .. }) => assert_eq!(field, "format"),
            other => panic!("wrong format: {:?}", other.err()),
        }

        let names = SafeTensors::deserialize(&weights)
            .unwrap()
            .names()
            .into_iter()
            .cloned()
            .collect::<Vec<_>>();
        let missing = "scalars.log_temperature";
        assert!(names.iter().any(|n| n == missing));
        match load(&meta, &rewritten(&weights, Some(missing), &[])) {
            Err(NetworkError::MissingTensor { tensor, file }) => {
                assert_eq!(tensor, missing);
                assert!(is_in_memory(&file));
            }
            other => panic!("missing tensor: {:?}", other.err()),
        }
        let extra = ("not.a.variable", Dtype::F32, vec![2], vec![0u8; 8]);
        match load(&meta, &rewritten(&weights, None, &[extra])) {
            Err(NetworkError::UnexpectedTensor { tensor, .. }) => {
                assert_eq!(tensor, "not.a.variable")
            }
            other => panic!("extra tensor: {:?}", other.err()),
        }
        let first = names.iter().min().unwrap().clone();
        let misshapen = (first.as_str(), Dtype::F32, vec![1], vec![0u8; 4]);
        match load(&meta, &rewritten(&weights, Some(&first), &[misshapen])) {
            Err(NetworkError::TensorShapeMismatch { tensor, found, .. }) => {
                assert_eq!(tensor, first);
                assert_eq!(found, [1]);
            }
            other => panic!("misshapen tensor: {:?}", other.err()),
        }
        let half = (first.as_str(), Dtype::F16, vec![1], vec![0u8; 2]);
        match load(&meta, &rewritten(&weights, Some(&first), &[half])) {
            Err(NetworkError::UnsupportedDtype { tensor, dtype, .. }) => {
                assert_eq!((tensor.as_str(), dtype.as_str()), (first.as_str(), "F16"));
            }
            other => panic!("F16 tensor: {:?}", other.err()),
        }
    }

    #[test]
    fn views_decode_to_their_dtype_and_shape() {
        let le = |values: &[f64]| values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let bytes = safetensors_bytes(&[
            ("f32", Dtype::F32, vec![2, 2], {
                [1.5f32, -2.0, 0.25, 8.0]
                    .iter()
                    .flat_map(|v| v.to_le_bytes())
                    .collect()
            }),
            ("f64", Dtype::F64, vec![3], le(&[1.0, -0.5, 1e300])),
            ("i64", Dtype::I64, vec![1, 2], {
                [i64::MIN, 7].iter().flat_map(|v| v.to_le_bytes()).collect()
            }),
            ("i32", Dtype::I32, vec![], (-3i32).to_le_bytes().to_vec()),
            ("u8", Dtype::U8, vec![2], vec![0, 255]),
            ("bool", Dtype::BOOL, vec![2], vec![1, 0]),
            ("empty", Dtype::F32, vec![0, 3], vec![]),
        ]);
        let t = tensors_from_bytes(&bytes, Path::new(IN_MEMORY_LABEL)).unwrap();
        let check = |name: &str, kind: tch::Kind, shape: &[i64]| {
            assert_eq!(
                (t[name].kind(), t[name].size()),
                (kind, shape.to_vec()),
                "{name}"
            );
        };
        check("f32", tch::Kind::Float, &[2, 2]);
        check("f64", tch::Kind::Double, &[3]);
        check("i64", tch::Kind::Int64, &[1, 2]);
        check("i32", tch::Kind::Int, &[]);
        check("u8", tch::Kind::Uint8, &[2]);
        check("bool", tch::Kind::Bool, &[2]);
        check("empty", tch::Kind::Float, &[0, 3]);
        let f32s = Vec::<f32>::try_from(t["f32"].flatten(0, -1)).unwrap();
        assert_eq!(f32s, [1.5, -2.0, 0.25, 8.0]);
        assert_eq!(Vec::<f64>::try_from(&t["f64"]).unwrap(), [1.0, -0.5, 1e300]);
        let i64s = Vec::<i64>::try_from(t["i64"].flatten(0, -1)).unwrap();
        assert_eq!(i64s, [i64::MIN, 7]);
        assert_eq!(t["i32"].int64_value(&[]), -3);
        assert_eq!(Vec::<u8>::try_from(&t["u8"]).unwrap(), [0, 255]);
        assert_eq!(Vec::<bool>::try_from(&t["bool"]).unwrap(), [true, false]);
    }

    #[test]
    fn wrong_extension_is_rejected() {
        assert!(matches!(
            check_extension(Path::new("model.pt")),
            Err(NetworkError::CheckpointExtension { .. })
        ));
    }
}
