//! Where the burn-based encoders run.

use std::fmt;
use std::str::FromStr;

use burn::tensor::Device;
use minav_core::{Error, Result};
use serde::{Deserialize, Serialize};

/// Where the DINOv3 encoder runs. `Cpu` is minav's own CPU forward pass (faer products and
/// SIMD kernels, the fastest on a CPU); the others run the burn implementation: `BurnCpu` on
/// burn's pure-Rust `flex` backend (always built), the GPUs with this crate's `wgpu` or `cuda`
/// feature. Asking for a GPU without its feature is an error that names the feature.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ComputeDevice {
    /// minav's native CPU forward pass, multi-threaded with rayon.
    #[default]
    Cpu,
    /// burn's pure-Rust CPU backend (`flex`).
    BurnCpu,
    /// The best GPU wgpu finds (Vulkan, Metal or DX12); feature `wgpu`.
    Wgpu,
    /// The CUDA GPU with this index; feature `cuda`.
    Cuda(usize),
}

impl ComputeDevice {
    /// The burn device (`None` for the native CPU path), or an error naming the feature this
    /// build lacks.
    pub fn to_burn(self) -> Result<Option<Device>> {
        match self {
            Self::Cpu => Ok(None),
            Self::BurnCpu => Ok(Some(Device::flex())),
            #[cfg(feature = "wgpu")]
            Self::Wgpu => Ok(Some(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice))),
            #[cfg(feature = "cuda")]
            Self::Cuda(i) => Ok(Some(Device::cuda(i))),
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
            Self::Cpu | Self::BurnCpu => "default",
            Self::Wgpu => "wgpu",
            Self::Cuda(_) => "cuda",
        }
    }
}

impl fmt::Display for ComputeDevice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Cpu => f.write_str("cpu"),
            Self::BurnCpu => f.write_str("burn-cpu"),
            Self::Wgpu => f.write_str("wgpu"),
            Self::Cuda(i) => write!(f, "cuda:{i}"),
        }
    }
}

impl FromStr for ComputeDevice {
    type Err = Error;

    /// `cpu`, `burn-cpu`, `wgpu`, `cuda` (index 0) or `cuda:N`.
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "cpu" => Ok(Self::Cpu),
            "burn-cpu" => Ok(Self::BurnCpu),
            "wgpu" => Ok(Self::Wgpu),
            "cuda" => Ok(Self::Cuda(0)),
            _ => s
                .strip_prefix("cuda:")
                .and_then(|i| i.parse().ok())
                .map(Self::Cuda)
                .ok_or_else(|| Error::config("device", s, "expected cpu, burn-cpu, wgpu, cuda or cuda:N")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_parse_and_print() {
        for s in ["cpu", "burn-cpu", "wgpu", "cuda:1"] {
            assert_eq!(s.parse::<ComputeDevice>().unwrap().to_string(), s);
        }
        assert_eq!("cuda".parse::<ComputeDevice>().unwrap(), ComputeDevice::Cuda(0));
        assert!("tpu".parse::<ComputeDevice>().is_err());
        assert!(ComputeDevice::Cpu.to_burn().unwrap().is_none());
        assert!(ComputeDevice::BurnCpu.to_burn().unwrap().is_some());
        #[cfg(not(feature = "cuda"))]
        assert!(ComputeDevice::Cuda(0).to_burn().unwrap_err().to_string().contains("`cuda` feature"));
    }
}
