//! Which implementation runs a model's forward passes: burn on the model's device, or the
//! compiled host model ([`HostDit`](crate::dit::HostDit)). Chosen by the caller, explicitly,
//! and reported; nothing falls back from one to the other.

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use flowhoi_kernels::{PackedMatrix, is_host_cpu};

/// The implementation that runs a DiT's forward passes.
///
/// Both compute the released arithmetic (spec §2.3–§2.5) and agree to `f32` rounding; the
/// fixtures hold both to the same tolerance.
///
/// # Example
/// ```
/// use flowhoi_flow::dit::Execution;
/// assert_eq!("host".parse::<Execution>()?, Execution::Host);
/// assert_eq!(Execution::Burn.to_string(), "burn");
/// # Ok::<(), flowhoi_flow::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Execution {
    /// burn tensor operations on the model's device (any backend: the CPU, wgpu). The path
    /// for training, GPUs and CPUs without the kernels' instruction sets.
    Burn,
    /// The compiled host model ([`HoiDit::compile_host`](crate::dit::HoiDit::compile_host)):
    /// packed weights and fused kernels on host buffers, on CPUs with AVX-512F or AVX2 and
    /// FMA. About twice as fast as [`Execution::Burn`] on the CPU at the paper's sizes.
    Host,
}

impl Execution {
    /// The faster path that applies to a model on `device`: [`Execution::Host`] on a host-CPU
    /// device without autodiff where the kernels run
    /// ([`PackedMatrix::available`]; `FLOWHOI_KERNELS=off` turns them off), else
    /// [`Execution::Burn`].
    pub fn auto(device: &Device) -> Self {
        if Self::host_available() && is_host_cpu(device) && !device.is_autodiff() {
            Execution::Host
        } else {
            Execution::Burn
        }
    }

    /// True if this CPU runs the host kernels, so that [`Execution::Host`] can be compiled.
    pub fn host_available() -> bool {
        PackedMatrix::available()
    }

    /// `"burn"` or `"host"`.
    pub fn name(self) -> &'static str {
        match self {
            Execution::Burn => "burn",
            Execution::Host => "host",
        }
    }

    /// The name and, for [`Execution::Host`], the instruction set its kernels run
    /// (`"host (avx512)"`), for logs.
    pub fn describe(self) -> String {
        match (self, flowhoi_kernels::instruction_set()) {
            (Execution::Host, Some(isa)) => format!("host ({isa})"),
            (e, _) => e.name().to_string(),
        }
    }
}

impl std::fmt::Display for Execution {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Execution {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "burn" => Ok(Execution::Burn),
            "host" => Ok(Execution::Host),
            _ => Err(Error::InvalidConfig {
                reason: format!("execution {s:?}: use \"burn\" or \"host\""),
            }),
        }
    }
}
