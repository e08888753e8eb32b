//! Where the burn-based encoders run.

use std::fmt;
use std::str::FromStr;

use burn::tensor::Device;
use minav_core::{Error, Result};
use serde::{Deserialize, Serialize};

/// A compute device for the burn encoders. The CPU backend (burn `flex`) is always built; the
/// GPU ones need this crate's `wgpu` or `cuda` feature, and asking for one without it is an
/// error that names the feature.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ComputeDevice {
    /// burn's pure-Rust CPU backend (`flex`), multi-threaded with rayon.
    #[default]
    Cpu,
    /// The best GPU wgpu finds (Vulkan, Metal or DX12); feature `wgpu`.
    Wgpu,
    /// The CUDA GPU with this index; feature `cuda`.
    Cuda(usize),
}

impl ComputeDevice {
    /// The burn device, or an error naming the feature this build lacks.
    pub fn to_burn(self) -> Result<Device> {
        match self {
            Self::Cpu => Ok(Device::flex()),
            #[cfg(feature = "wgpu")]
            Self::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
            #[cfg(feature = "cuda")]
            Self::Cuda(i) => Ok(Device::cuda(i)),
            #[allow(unreachable_patterns)]
            other => Err(Error::config(
                "device",
                other.to_string(),
                format!("this build of minav-encoders lacks the `{}` feature", other.feature()),
            )),
        }
    }

    fn feature(self) -> &'static str {
        match self {
            Self::Cpu => "default",
            Self::Wgpu => "wgpu",
            Self::Cuda(_) => "cuda",
        }
    }
}

impl fmt::Display for ComputeDevice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Cpu => f.write_str("cpu"),
            Self::Wgpu => f.write_str("wgpu"),
            Self::Cuda(i) => write!(f, "cuda:{i}"),
        }
    }
}

impl FromStr for ComputeDevice {
    type Err = Error;

    /// `cpu`, `wgpu`, `cuda` (index 0) or `cuda:N`.
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "cpu" => Ok(Self::Cpu),
            "wgpu" => Ok(Self::Wgpu),
            "cuda" => Ok(Self::Cuda(0)),
            _ => s
                .strip_prefix("cuda:")
                .and_then(|i| i.parse().ok())
                .map(Self::Cuda)
                .ok_or_else(|| Error::config("device", s, "expected cpu, wgpu, cuda or cuda:N")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_parse_and_print() {
        for s in ["cpu", "wgpu", "cuda:1"] {
            assert_eq!(s.parse::<ComputeDevice>().unwrap().to_string(), s);
        }
        assert_eq!("cuda".parse::<ComputeDevice>().unwrap(), ComputeDevice::Cuda(0));
        assert!("tpu".parse::<ComputeDevice>().is_err());
        assert!(ComputeDevice::Cpu.to_burn().is_ok());
        #[cfg(not(feature = "cuda"))]
        assert!(ComputeDevice::Cuda(0).to_burn().unwrap_err().to_string().contains("`cuda` feature"));
    }
}
