//! The `--device auto|cpu|cuda[:N]` of every subcommand that runs the network: resolved
//! once, and printed, so a run never lands on a GPU (or the CPU) unannounced.

use anchorreg_network::DevicePreference;
use anchorreg_network::device::device_name;
use anyhow::{Context, Result};

/// The libtorch device for `preference`, announced on stderr.
pub fn resolve(preference: DevicePreference) -> Result<tch::Device> {
    let device = preference
        .resolve()
        .with_context(|| format!("--device {preference}"))?;
    eprintln!("device: {} (--device {preference})", device_name(device));
    Ok(device)
}
