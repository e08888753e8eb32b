//! Where a computation runs: [`ComputeDevice`], shared by the crates with burn paths (the DINOv3
//! encoder, the TD3+BC agent). Each crate maps it to a burn device itself, because which GPUs a
//! build has depends on that crate's features.

use std::fmt;
use std::str::FromStr;

use crate::error::{Error, Result};

/// Where a computation runs. `Cpu` is minav's own CPU path (faer products and SIMD kernels,
/// the fastest on a CPU); the others are burn devices: `BurnCpu` on burn's pure-Rust `flex`
/// backend (always built), the GPUs with a crate's `wgpu` or `cuda` feature.
///
/// Written and parsed as `cpu`, `burn-cpu`, `wgpu`, `cuda` (index 0) or `cuda:N`, in config
/// files too.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum ComputeDevice {
    /// minav's native CPU path, multi-threaded with rayon.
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
    /// The cargo feature a crate needs for this device (`None` for the two CPU devices).
    pub fn feature(self) -> Option<&'static str> {
        match self {
            Self::Cpu | Self::BurnCpu => None,
            Self::Wgpu => Some("wgpu"),
            Self::Cuda(_) => Some("cuda"),
        }
    }

    /// The error for a device `crate_name` was built without.
    pub fn not_built(self, crate_name: &str) -> Error {
        Error::config(
            "device",
            self.to_string(),
            format!("this build of {crate_name} lacks the `{}` feature", self.feature().unwrap_or("default")),
        )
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

impl serde::Serialize for ComputeDevice {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> serde::Deserialize<'de> for ComputeDevice {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_parse_print_and_serialise() {
        for s in ["cpu", "burn-cpu", "wgpu", "cuda:1"] {
            let d: ComputeDevice = s.parse().unwrap();
            assert_eq!(d.to_string(), s);
            assert_eq!(serde_json::to_string(&d).unwrap(), format!("\"{s}\""));
            assert_eq!(serde_json::from_str::<ComputeDevice>(&format!("\"{s}\"")).unwrap(), d);
        }
        assert_eq!("cuda".parse::<ComputeDevice>().unwrap(), ComputeDevice::Cuda(0));
        assert!("tpu".parse::<ComputeDevice>().unwrap_err().to_string().contains("cpu, burn-cpu, wgpu"));
        assert!(serde_json::from_str::<ComputeDevice>("\"tpu\"").is_err());
        assert!(ComputeDevice::Cuda(2).not_built("minav-rl").to_string().contains("minav-rl lacks the `cuda` feature"));
    }
}
