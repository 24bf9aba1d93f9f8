//! Where a run trains: `--device cpu|wgpu|cuda`.
//!
//! The CPU is burn-flex (always built). wgpu (Vulkan, Metal, DX12; any GPU wgpu finds, or
//! lavapipe's CPU Vulkan for a smoke test) needs this crate's `wgpu` feature, CUDA its `cuda`
//! feature (burn's cubecl CUDA runtime; building it downloads an LLVM bundle, so it needs a
//! network at build time). A device whose
//! feature is not built is an [`Error::Config`] naming `device`, never a panic.
//!
//! The host copies that every run makes (random initial weights, checkpoints, the batches'
//! arrays) use [`host`], burn-flex, whatever `Device::default()` would pick in a build with GPU
//! features (burn's default prefers a GPU backend when one is compiled in).

use std::str::FromStr;

use burn::tensor::Device;

use crate::error::{Error, Result};

/// A training backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TrainDevice {
    /// burn-flex on this machine's cores.
    #[default]
    Cpu,
    /// burn's wgpu backend, on the adapter wgpu picks (`CUBECL_WGPU_DEFAULT_DEVICE`
    /// overrides); GPU index `n` with [`TrainDevice::device_at`].
    Wgpu,
    /// burn's CUDA backend.
    Cuda,
}

impl FromStr for TrainDevice {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "cpu" => Ok(TrainDevice::Cpu),
            "wgpu" => Ok(TrainDevice::Wgpu),
            "cuda" => Ok(TrainDevice::Cuda),
            other => Err(format!("{other:?}: use cpu, wgpu or cuda")),
        }
    }
}

impl std::fmt::Display for TrainDevice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            TrainDevice::Cpu => "cpu",
            TrainDevice::Wgpu => "wgpu",
            TrainDevice::Cuda => "cuda",
        })
    }
}

impl TrainDevice {
    /// Whether this build can train on it.
    pub fn is_built(self) -> bool {
        match self {
            TrainDevice::Cpu => true,
            TrainDevice::Wgpu => cfg!(feature = "wgpu"),
            TrainDevice::Cuda => cfg!(feature = "cuda"),
        }
    }

    /// The burn device (the first GPU for wgpu and CUDA).
    ///
    /// # Errors
    /// [`Error::Config`] if this build lacks the backend's feature.
    pub fn device(self) -> Result<Device> {
        self.device_at(None)
    }

    /// The burn device with GPU index `index` (`None`: the backend's default; ignored for the
    /// CPU).
    ///
    /// # Errors
    /// [`Error::Config`] if this build lacks the backend's feature.
    pub fn device_at(self, index: Option<usize>) -> Result<Device> {
        let _ = index;
        match self {
            TrainDevice::Cpu => return Ok(host()),
            TrainDevice::Wgpu => {
                #[cfg(feature = "wgpu")]
                return Ok(Device::wgpu(match index {
                    Some(i) => burn::tensor::DeviceKind::DiscreteGpu(i),
                    None => burn::tensor::DeviceKind::DefaultDevice,
                }));
            }
            TrainDevice::Cuda => {
                #[cfg(feature = "cuda")]
                return Ok(Device::cuda(index.unwrap_or(0)));
            }
        }
        #[allow(unreachable_code)]
        Err(Error::Config {
            path: "<device>".into(),
            reason: format!(
                "`device` {self}: this build has no {self} backend (build flowhoi-train with \
                 the `{self}` feature)"
            ),
        })
    }
}

/// The host device for the host-side copies of a run (burn-flex).
pub fn host() -> Device {
    #[cfg(feature = "flex")]
    return Device::flex();
    #[allow(unreachable_code)]
    Device::default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_parse_and_unbuilt_ones_are_errors() {
        assert_eq!("cpu".parse(), Ok(TrainDevice::Cpu));
        assert_eq!("wgpu".parse(), Ok(TrainDevice::Wgpu));
        assert!(
            "tpu"
                .parse::<TrainDevice>()
                .unwrap_err()
                .contains("cpu, wgpu or cuda")
        );
        assert!(TrainDevice::Cpu.device().is_ok());
        for d in [TrainDevice::Wgpu, TrainDevice::Cuda] {
            if !d.is_built() {
                let e = d.device().unwrap_err().to_string();
                assert!(e.contains(&format!("`{d}` feature")), "{e}");
            }
        }
    }
}
