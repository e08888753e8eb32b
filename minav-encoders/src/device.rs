//! Where the burn-based encoders run: [`ComputeDevice`] (from minav-core) mapped to this
//! crate's burn devices.

use burn::tensor::Device;
pub use minav_core::ComputeDevice;
use minav_core::Result;

/// The burn device for `device` (`None` for minav's native CPU path), or an error naming the
/// feature this build of minav-encoders lacks.
///
/// # Errors
///
/// [`minav_core::Error::InvalidConfig`] for a GPU whose feature is not built.
pub fn burn_device(device: ComputeDevice) -> Result<Option<Device>> {
    match device {
        ComputeDevice::Cpu => Ok(None),
        ComputeDevice::BurnCpu => Ok(Some(Device::flex())),
        #[cfg(feature = "wgpu")]
        ComputeDevice::Wgpu => Ok(Some(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice))),
        #[cfg(feature = "cuda")]
        ComputeDevice::Cuda(i) => Ok(Some(Device::cuda(i))),
        #[allow(unreachable_patterns)]
        other => Err(other.not_built("minav-encoders")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_map_to_burn() {
        assert!(burn_device(ComputeDevice::Cpu).unwrap().is_none());
        assert!(burn_device(ComputeDevice::BurnCpu).unwrap().is_some());
        #[cfg(not(feature = "cuda"))]
        assert!(burn_device(ComputeDevice::Cuda(0)).unwrap_err().to_string().contains("`cuda` feature"));
    }
}
