//! Backend selection at run time. Only backends compiled in (cargo features) can be chosen;
//! CPU-only builds compile no GPU code.

use burn::tensor::Device;

use crate::error::ModelError;

/// A compute backend by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// Burn's pure-Rust CPU backend (default).
    Flex,
    /// The deprecated ndarray CPU backend (feature `ndarray`).
    NdArray,
    /// Vulkan/Metal/WebGPU through wgpu (feature `wgpu`).
    Wgpu,
    /// CUDA (feature `cuda`).
    Cuda,
}

impl std::str::FromStr for Backend {
    type Err = ModelError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "flex" | "cpu" => Ok(Self::Flex),
            "ndarray" => Ok(Self::NdArray),
            "wgpu" => Ok(Self::Wgpu),
            "cuda" => Ok(Self::Cuda),
            other => Err(ModelError::Config(format!(
                "unknown backend `{other}` (known: flex, ndarray, wgpu, cuda)"
            ))),
        }
    }
}

impl Backend {
    /// The device `index` of this backend, or an error naming the cargo feature to enable.
    pub fn device(self, index: usize) -> Result<Device, ModelError> {
        let missing = |feature: &str| {
            Err(ModelError::Config(format!(
                "backend `{feature}` is not compiled in: rebuild with `--features {feature}`"
            )))
        };
        match self {
            Self::Flex => Ok(Device::flex()),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            Self::NdArray => Ok(Device::ndarray()),
            #[cfg(not(feature = "ndarray"))]
            Self::NdArray => missing("ndarray"),
            #[cfg(feature = "wgpu")]
            Self::Wgpu => Ok(Device::wgpu(if index == 0 {
                burn::tensor::DeviceKind::DefaultDevice
            } else {
                burn::tensor::DeviceKind::DiscreteGpu(index)
            })),
            #[cfg(not(feature = "wgpu"))]
            Self::Wgpu => {
                let _ = index;
                missing("wgpu")
            }
            #[cfg(feature = "cuda")]
            Self::Cuda => Ok(Device::cuda(index)),
            #[cfg(not(feature = "cuda"))]
            Self::Cuda => missing("cuda"),
        }
    }
}
