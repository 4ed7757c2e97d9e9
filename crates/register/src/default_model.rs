//! The default model: the network trained with the CPU preset on rendered clips, embedded
//! in the library so that registering two frames needs no download and no path.
//!
//! The files live in the repository's `models/default/` (`network.safetensors`, its
//! `network.json` metadata and the `train-config.toml` it was trained with) and are
//! compiled into the crate. The network is read straight from those bytes in memory
//! ([`FeatureNetwork::from_bytes`]): nothing is written to disk and no cache directory is
//! needed, so a read-only home or file system does not matter.
//!
//! ```no_run
//! use anchorreg::default_model;
//! use anchorreg::RegistrarConfig;
//!
//! let registrar = default_model::registrar(RegistrarConfig::default())?;
//! // Or on a chosen device:
//! let on_cpu = default_model::registrar_on(RegistrarConfig::default(), tch::Device::Cpu)?;
//! # Ok::<(), anchorreg::RegisterError>(())
//! ```

use anchorreg_network::FeatureNetwork;

use crate::RegisterError;
use crate::registrar::{Registrar, RegistrarConfig};

/// The default model's weights (safetensors).
pub const WEIGHTS: &[u8] = include_bytes!("../../../models/default/network.safetensors");
/// The default model's checkpoint metadata (the network configuration, JSON).
pub const METADATA: &[u8] = include_bytes!("../../../models/default/network.json");
/// The training configuration (TOML) the default model was trained with.
pub const TRAIN_CONFIG: &str = include_str!("../../../models/default/train-config.toml");

/// The default network on libtorch's default device
/// ([`anchorreg_network::default_device`]), read from the embedded bytes.
pub fn network() -> Result<FeatureNetwork, RegisterError> {
    network_on(anchorreg_network::default_device())
}

/// The default network on `device`, read from the embedded bytes; writes no file.
pub fn network_on(device: tch::Device) -> Result<FeatureNetwork, RegisterError> {
    Ok(FeatureNetwork::from_bytes(METADATA, WEIGHTS, device)?)
}

/// A [`Registrar`] with the default network (on libtorch's default device) and `config`.
pub fn registrar(config: RegistrarConfig) -> Result<Registrar, RegisterError> {
    Ok(Registrar::new(network()?, config))
}

/// A [`Registrar`] with the default network on `device` and `config`.
pub fn registrar_on(
    config: RegistrarConfig,
    device: tch::Device,
) -> Result<Registrar, RegisterError> {
    Ok(Registrar::new(network_on(device)?, config))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The repository's copy of the embedded checkpoint (read, never written).
    const CHECKPOINT: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../models/default/network.safetensors"
    );

    #[test]
    fn the_embedded_model_loads_from_memory_with_the_files_values() {
        let net = network_on(tch::Device::Cpu).unwrap();
        assert_eq!(net.device(), tch::Device::Cpu);
        let from_file = FeatureNetwork::load(CHECKPOINT, tch::Device::Cpu).unwrap();
        assert_eq!(net.config(), from_file.config());
        assert_eq!(net.initialization(), from_file.initialization());
        let a = net.var_store().variables();
        let b = from_file.var_store().variables();
        assert_eq!(a.len(), b.len());
        for (name, t) in &a {
            let u = &b[name];
            assert_eq!((t.size(), t.kind()), (u.size(), u.kind()), "{name}");
            assert!(t.equal(u), "{name} differs from the file's");
        }
    }

    #[test]
    fn the_default_device_entry_points_load() {
        // `network` and `registrar` go through `FeatureNetwork::from_bytes` on the embedded
        // bytes only: no path is built and no file is written, whatever HOME is.
        network().unwrap();
        registrar(RegistrarConfig::default()).unwrap();
        registrar_on(RegistrarConfig::default(), tch::Device::Cpu).unwrap();
    }
}
