//! Checkpoint round trips, strict loading with typed errors, and the import of a torchvision
//! ResNet-18 state dict.

use std::path::{Path, PathBuf};

use anchorreg_network::checkpoint::{metadata_path, read_metadata};
use anchorreg_network::{BackboneInit, FeatureNetwork, NetworkConfig, NetworkError};
use tch::{Device, Kind, Tensor, nn};

use crate::common;

/// A fresh directory under the target's temporary directory.
fn scratch_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("network-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Named tensors, as a safetensors file holds them.
type Named = Vec<(String, Tensor)>;

fn network(seed: u64) -> FeatureNetwork {
    FeatureNetwork::with_seed(&NetworkConfig::default(), Device::Cpu, seed).unwrap()
}

#[test]
fn save_then_load_is_bit_exact() {
    let _generator = common::lock_generator();
    let dir = scratch_dir("round-trip");
    let path = dir.join("model.safetensors");
    let net = network(31);
    // Change the running statistics too, so that they are not just their initial values.
    let images = common::images(2, 64);
    let geometry = common::geometry(2, 64, 4);
    tch::no_grad(|| net.forward_t(&images, Some(&geometry.view()), true)).unwrap();
    net.save(&path).unwrap();

    let loaded = FeatureNetwork::load(&path, Device::Cpu).unwrap();
    assert_eq!(loaded.config(), net.config());
    assert_eq!(loaded.initialization(), net.initialization());
    let a = net.var_store().variables();
    let b = loaded.var_store().variables();
    assert_eq!(a.len(), b.len());
    for (name, t) in &a {
        assert!(
            common::bit_equal(t, &b[name]),
            "{name} changed in the round trip"
        );
    }
    let za = tch::no_grad(|| net.forward_t(&images, Some(&geometry.view()), false)).unwrap();
    let zb = tch::no_grad(|| loaded.forward_t(&images, Some(&geometry.view()), false)).unwrap();
    assert!(common::bit_equal(&za.fine, &zb.fine));

    // Into an existing network with another initialisation.
    let mut other = network(32);
    other.load_weights(&path).unwrap();
    for (name, t) in other.var_store().variables() {
        assert!(
            common::bit_equal(&t, &a[&name]),
            "{name} differs after load_weights"
        );
    }
    assert_eq!(other.initialization().seed, Some(31));

    // Metadata records the crate version, the config and every tensor's shape; no temporary
    // file is left behind.
    let meta = read_metadata(&path).unwrap();
    assert_eq!(meta.crate_version, env!("CARGO_PKG_VERSION"));
    assert_eq!(meta.tensors.len(), a.len());
    assert_eq!(meta.tensors["backbone.conv1.weight"], vec![64, 3, 7, 7]);
    let mut files: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    assert_eq!(files, ["model.json", "model.safetensors"]);
}

#[test]
fn other_configuration_is_refused_naming_the_field() {
    let _generator = common::lock_generator();
    let dir = scratch_dir("config");
    let path = dir.join("model.safetensors");
    network(33).save(&path).unwrap();
    let mut config = NetworkConfig::default();
    config.pose_gru.hidden_dim = 64;
    let mut other = FeatureNetwork::with_seed(&config, Device::Cpu, 1).unwrap();
    match other.load_weights(&path) {
        Err(NetworkError::ConfigMismatch {
            field,
            expected,
            found,
            ..
        }) => {
            assert_eq!(field, "pose_gru.hidden_dim");
            assert_eq!((expected.as_str(), found.as_str()), ("64", "128"));
        }
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn misshapen_missing_and_extra_tensors_are_named() {
    let _generator = common::lock_generator();
    let dir = scratch_dir("tensors");
    let path = dir.join("model.safetensors");
    let net = network(34);
    net.save(&path).unwrap();
    let original: Vec<(String, Tensor)> = net.var_store().variables().into_iter().collect();
    let rewrite = |edit: &dyn Fn(&mut Named)| {
        let mut tensors: Vec<(String, Tensor)> = original
            .iter()
            .map(|(n, t)| (n.clone(), t.copy()))
            .collect();
        edit(&mut tensors);
        Tensor::write_safetensors(&tensors, &path).unwrap();
    };

    let target = "attention.query.weight";
    rewrite(&|ts| {
        for (n, t) in ts.iter_mut() {
            if n == target {
                *t = Tensor::zeros([128, 64], (Kind::Float, Device::Cpu));
            }
        }
    });
    match FeatureNetwork::load(&path, Device::Cpu) {
        Err(NetworkError::TensorShapeMismatch {
            tensor,
            expected,
            found,
            ..
        }) => {
            assert_eq!(tensor, target);
            assert_eq!((expected, found), (vec![128, 128], vec![128, 64]));
        }
        other => panic!("unexpected {other:?}"),
    }

    let target = "backbone.layer1.1.bn2.running_var";
    rewrite(&|ts| ts.retain(|(n, _)| n != target));
    match FeatureNetwork::load(&path, Device::Cpu) {
        Err(NetworkError::MissingTensor { tensor, .. }) => assert_eq!(tensor, target),
        other => panic!("unexpected {other:?}"),
    }

    rewrite(&|ts| {
        ts.push((
            "extra.weight".to_string(),
            Tensor::zeros([2], (Kind::Float, Device::Cpu)),
        ))
    });
    match FeatureNetwork::load(&path, Device::Cpu) {
        Err(NetworkError::UnexpectedTensor { tensor, .. }) => assert_eq!(tensor, "extra.weight"),
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn missing_files_and_bad_paths_are_typed_errors() {
    let _generator = common::lock_generator();
    let dir = scratch_dir("missing");
    let path = dir.join("absent.safetensors");
    match FeatureNetwork::load(&path, Device::Cpu) {
        Err(NetworkError::Io { path: p, .. }) => assert_eq!(p, metadata_path(&path)),
        other => panic!("unexpected {other:?}"),
    }
    assert!(matches!(
        network(35).save(dir.join("model.pt")),
        Err(NetworkError::CheckpointExtension { .. })
    ));
    // Metadata present, tensors gone.
    let path = dir.join("model.safetensors");
    network(35).save(&path).unwrap();
    std::fs::remove_file(&path).unwrap();
    assert!(matches!(
        FeatureNetwork::load(&path, Device::Cpu),
        Err(NetworkError::Io { .. })
    ));
    // Corrupt metadata.
    std::fs::write(metadata_path(&path), "{ not json").unwrap();
    assert!(matches!(
        FeatureNetwork::load(&path, Device::Cpu),
        Err(NetworkError::Metadata { .. })
    ));
}

/// Writes a torchvision-named ResNet-18 state dict (the full network with `fc` and a
/// `num_batches_tracked` entry, as `torch.save(model.state_dict())` would hold) to `path`.
fn write_torchvision_state_dict(path: &Path) -> Vec<(String, Tensor)> {
    tch::manual_seed(77);
    let vs = nn::VarStore::new(Device::Cpu);
    let _model = tch::vision::resnet::resnet18(&vs.root(), 1000);
    let mut tensors: Vec<(String, Tensor)> = vs
        .variables()
        .into_iter()
        .map(|(n, t)| (n, t.detach().rand_like()))
        .collect();
    tensors.push(("bn1.num_batches_tracked".to_string(), Tensor::from(10i64)));
    Tensor::write_safetensors(&tensors, path).unwrap();
    tensors
}

#[test]
fn torchvision_state_dict_imports_into_the_backbone() {
    let _generator = common::lock_generator();
    let dir = scratch_dir("torchvision");
    let weights = dir.join("resnet18.safetensors");
    let state = write_torchvision_state_dict(&weights);
    let mut net = network(36);
    let before = net.var_store().variables();
    net.import_torchvision_resnet18(&weights).unwrap();
    let after = net.var_store().variables();
    let mut imported = 0;
    for (name, tensor) in &state {
        if let Some(var) = after.get(&format!("backbone.{name}")) {
            assert!(common::bit_equal(var, tensor), "{name} not imported");
            imported += 1;
        }
    }
    assert_eq!(imported, 25);
    // Everything outside the backbone is untouched.
    for (name, t) in &after {
        if !name.starts_with("backbone.") {
            assert!(common::bit_equal(t, &before[name]), "{name} changed");
        }
    }
    assert_eq!(
        net.initialization().backbone,
        BackboneInit::TorchvisionResnet18 {
            source: "resnet18.safetensors".to_string()
        }
    );
    // The record survives a checkpoint.
    let path = dir.join("model.safetensors");
    net.save(&path).unwrap();
    let loaded = FeatureNetwork::load(&path, Device::Cpu).unwrap();
    assert_eq!(loaded.initialization(), net.initialization());
}

#[test]
fn torchvision_import_names_a_missing_tensor() {
    let _generator = common::lock_generator();
    let dir = scratch_dir("torchvision-missing");
    let weights = dir.join("partial.safetensors");
    let state = write_torchvision_state_dict(&weights);
    let partial: Vec<(String, Tensor)> = state
        .into_iter()
        .filter(|(n, _)| n != "layer1.0.bn1.running_var")
        .collect();
    Tensor::write_safetensors(&partial, &weights).unwrap();
    let mut net = network(37);
    match net.import_torchvision_resnet18(&weights) {
        Err(NetworkError::MissingTensor { tensor, .. }) => {
            assert_eq!(tensor, "layer1.0.bn1.running_var")
        }
        other => panic!("unexpected {other:?}"),
    }
    assert_eq!(net.initialization().backbone, BackboneInit::Kaiming);
}

/// Deep copies of a network's variables, by name.
fn snapshot(net: &FeatureNetwork) -> std::collections::HashMap<String, Tensor> {
    net.var_store()
        .variables()
        .into_iter()
        .map(|(name, t)| (name, t.copy()))
        .collect()
}

#[test]
fn only_the_backbone_is_taken_from_another_checkpoint() {
    let _generator = common::lock_generator();
    let dir = scratch_dir("backbone-only");
    let path = dir.join("donor.safetensors");
    // The donor's configuration differs outside the backbone: it is not compared.
    let mut config = NetworkConfig::default();
    config.pose_gru.hidden_dim = 64;
    let donor = FeatureNetwork::with_seed(&config, Device::Cpu, 41).unwrap();
    donor.save(&path).unwrap();
    let mut net = network(42);
    let before = snapshot(&net);
    net.load_backbone_weights(&path).unwrap();
    let theirs = donor.var_store().variables();
    for (name, t) in net.var_store().variables() {
        if name.starts_with("backbone.") {
            assert!(common::bit_equal(&t, &theirs[&name]), "{name} not taken");
        } else {
            assert!(common::bit_equal(&t, &before[&name]), "{name} changed");
        }
    }

    // A non-finite backbone weight is refused, naming it and the file; nothing is copied.
    let spoiled = dir.join("spoiled.safetensors");
    let mut named: Named = donor.var_store().variables().into_iter().collect();
    for (name, t) in &mut named {
        if name == "backbone.layer1.0.conv1.weight" {
            *t = t.fill(f64::NAN);
        }
    }
    Tensor::write_safetensors(&named, &spoiled).unwrap();
    let mut fresh = network(43);
    let kept = snapshot(&fresh);
    let err = fresh
        .load_backbone_weights(&spoiled)
        .unwrap_err()
        .to_string();
    assert!(err.contains("backbone.layer1.0.conv1.weight"), "{err}");
    assert!(err.contains("spoiled.safetensors"), "{err}");
    for (name, t) in fresh.var_store().variables() {
        assert!(common::bit_equal(&t, &kept[&name]), "{name} changed");
    }
}
