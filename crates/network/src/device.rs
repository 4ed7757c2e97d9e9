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

impl std::str::FromStr for DevicePreference {
    type Err = NetworkError;

    /// `auto`, `cpu`, `cuda` (device 0) or `cuda:N`.
    fn from_str(text: &str) -> Result<Self> {
        let invalid = || NetworkError::InvalidDevice {
            text: text.to_string(),
        };
        match text.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda(0)),
            other => other
                .strip_prefix("cuda:")
                .and_then(|index| index.parse().ok())
                .map(Self::Cuda)
                .ok_or_else(invalid),
        }
    }
}

impl std::fmt::Display for DevicePreference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Auto => write!(f, "auto"),
            Self::Cpu => write!(f, "cpu"),
            Self::Cuda(index) => write!(f, "cuda:{index}"),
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
    fn preferences_parse_and_print_back() {
        for (text, preference) in [
            ("auto", DevicePreference::Auto),
            ("cpu", DevicePreference::Cpu),
            ("CUDA", DevicePreference::Cuda(0)),
            ("cuda:3", DevicePreference::Cuda(3)),
        ] {
            assert_eq!(text.parse::<DevicePreference>().unwrap(), preference);
        }
        assert_eq!(DevicePreference::Cuda(2).to_string(), "cuda:2");
        for bad in ["gpu", "cuda:", "cuda:-1", "cuda:x", ""] {
            match bad.parse::<DevicePreference>() {
                Err(NetworkError::InvalidDevice { text }) => assert_eq!(text, bad),
                other => panic!("{bad:?} gave {other:?}"),
            }
        }
    }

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
