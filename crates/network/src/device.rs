//! Device selection: the CPU by default, CUDA when libtorch sees a GPU. Every module runs the
//! same code on either; inputs are moved to the network's device.

use tch::Device;

use crate::{NetworkError, Result};

/// Which device the network should live on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DevicePreference {
    /// CUDA device 0 when libtorch sees one, the CPU otherwise.
    #[default]
    Auto,
    /// The CPU.
    Cpu,
    /// A given CUDA device; an error when libtorch does not see it.
    Cuda(usize),
}

impl DevicePreference {
    /// The libtorch device for this preference.
    pub fn resolve(self) -> Result<Device> {
        match self {
            Self::Auto => Ok(default_device()),
            Self::Cpu => Ok(Device::Cpu),
            Self::Cuda(index) => {
                let available = if tch::Cuda::is_available() {
                    usize::try_from(tch::Cuda::device_count()).unwrap_or(0)
                } else {
                    0
                };
                if index < available {
                    Ok(Device::Cuda(index))
                } else {
                    Err(NetworkError::DeviceUnavailable { index, available })
                }
            }
        }
    }
}

/// CUDA device 0 when libtorch sees a GPU, the CPU otherwise.
pub fn default_device() -> Device {
    if tch::Cuda::is_available() {
        Device::Cuda(0)
    } else {
        Device::Cpu
    }
}

/// A short name of a device for logs and metadata (`cpu`, `cuda:0`).
pub fn device_name(device: Device) -> String {
    match device {
        Device::Cpu => "cpu".to_string(),
        Device::Cuda(i) => format!("cuda:{i}"),
        Device::Mps => "mps".to_string(),
        Device::Vulkan => "vulkan".to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_always_resolves() {
        assert_eq!(DevicePreference::Cpu.resolve().unwrap(), Device::Cpu);
    }

    #[test]
    fn auto_agrees_with_libtorch() {
        let device = DevicePreference::Auto.resolve().unwrap();
        assert_eq!(device.is_cuda(), tch::Cuda::is_available());
    }

    #[test]
    fn missing_cuda_device_is_a_typed_error() {
        let count = if tch::Cuda::is_available() {
            usize::try_from(tch::Cuda::device_count()).unwrap_or(0)
        } else {
            0
        };
        match DevicePreference::Cuda(count).resolve() {
            Err(NetworkError::DeviceUnavailable { index, available }) => {
                assert_eq!((index, available), (count, count));
            }
            other => panic!("unexpected {other:?}"),
        }
    }
}
