//! The `--device` flag: the one place a backend is named (STYLE: the device is chosen at the
//! binary's edge).

use std::str::FromStr;

use burn::tensor::Device;
use stpi_train::precision::Precision;

/// A device as the user names it: `flex` (CPU, default), `cuda:N`, `wgpu`, and LibTorch's
/// CPU (`tch`) or CUDA device N (`tch:cuda:N`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DeviceChoice {
    Flex,
    Cuda(usize),
    Wgpu,
    TchCpu,
    TchCuda(usize),
}

impl FromStr for DeviceChoice {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "flex" | "cpu" => Ok(Self::Flex),
            "wgpu" => Ok(Self::Wgpu),
            "cuda" => Ok(Self::Cuda(0)),
            "tch" | "tch:cpu" => Ok(Self::TchCpu),
            "tch:cuda" => Ok(Self::TchCuda(0)),
            _ => {
                let index = |prefix| s.strip_prefix(prefix).and_then(|n: &str| n.parse().ok());
                if let Some(index) = index("tch:cuda:") {
                    Ok(Self::TchCuda(index))
                } else if let Some(index) = index("cuda:") {
                    Ok(Self::Cuda(index))
                } else {
                    Err(format!(
                        "unknown device `{s}`; expected flex, cuda:N, wgpu, tch or tch:cuda:N"
                    ))
                }
            }
        }
    }
}

impl DeviceChoice {
    /// The precision a run on this device takes where `[precision]` leaves a field unset:
    /// f32 on the CPU, where Flex's bf16 matmul widens to f32 and back (measured slower, in
    /// docs/performance.md) and stpi's fused kernels are f32 only; f32 on wgpu, whose WGSL
    /// shaders have no bf16 arithmetic; bf16 on CUDA, whose tensor cores run bf16 matmuls at
    /// several times the f32 rate and where weights and activations are what fills the card.
    /// LibTorch follows its device: f32 on the CPU, bf16 on CUDA.
    pub fn default_precision(&self) -> Precision {
        match self {
            Self::Flex | Self::Wgpu | Self::TchCpu => Precision::F32,
            Self::Cuda(_) | Self::TchCuda(_) => Precision::BF16,
        }
    }

    /// The Burn device, or an error naming the cargo feature this build lacks.
    pub fn device(&self) -> Result<Device, String> {
        match self {
            Self::Flex => Ok(Device::flex()),
            #[cfg(feature = "cuda")]
            Self::Cuda(index) => Ok(Device::cuda(*index)),
            #[cfg(not(feature = "cuda"))]
            Self::Cuda(_) => {
                Err("this binary was built without CUDA; rebuild with `--features cuda`".into())
            }
            #[cfg(feature = "wgpu")]
            Self::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
            #[cfg(not(feature = "wgpu"))]
            Self::Wgpu => {
                Err("this binary was built without wgpu; rebuild with `--features wgpu`".into())
            }
            #[cfg(feature = "tch")]
            #[expect(deprecated, reason = "burn-tch is deprecated upstream; opt-in here")]
            Self::TchCpu => Ok(Device::libtorch()),
            #[cfg(feature = "tch")]
            #[expect(deprecated, reason = "burn-tch is deprecated upstream; opt-in here")]
            Self::TchCuda(index) => Ok(Device::libtorch_cuda(*index)),
            #[cfg(not(feature = "tch"))]
            Self::TchCpu | Self::TchCuda(_) => Err(
                "this binary was built without LibTorch; rebuild with `--features tch` (README)"
                    .into(),
            ),
        }
    }
}

/// `--device` with one device or several, comma-separated (`cuda:0,cuda:1`), for data
/// parallelism.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DeviceList(pub Vec<DeviceChoice>);

impl FromStr for DeviceList {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let devices = s
            .split(',')
            .map(|d| d.trim().parse())
            .collect::<Result<Vec<DeviceChoice>, _>>()?;
        let mut seen = Vec::new();
        for d in &devices {
            if *d != DeviceChoice::Flex && seen.contains(&d) {
                return Err(format!("device {d:?} is named twice"));
            }
            seen.push(d);
        }
        Ok(DeviceList(devices))
    }
}

impl DeviceList {
    /// The first device's [`DeviceChoice::default_precision`] (replicas share one backend).
    pub fn default_precision(&self) -> Precision {
        self.0[0].default_precision()
    }

    pub fn devices(&self) -> Result<Vec<Device>, String> {
        self.0.iter().map(DeviceChoice::device).collect()
    }

    /// Whether replicas on these devices all-reduce their gradients rather than gather them
    /// (`stpi_train::gradient_sum`): several CUDA devices, NCCL assumed. Told from the names
    /// alone, for a dry run that opens no device; training asks the devices themselves.
    pub fn all_reduces(&self) -> bool {
        self.0.len() > 1 && self.0.iter().all(|d| matches!(d, DeviceChoice::Cuda(_)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_documented_forms() {
        assert_eq!("flex".parse(), Ok(DeviceChoice::Flex));
        assert_eq!("cuda:3".parse(), Ok(DeviceChoice::Cuda(3)));
        assert_eq!("wgpu".parse(), Ok(DeviceChoice::Wgpu));
        assert_eq!("tch".parse(), Ok(DeviceChoice::TchCpu));
        assert_eq!("tch:cuda:1".parse(), Ok(DeviceChoice::TchCuda(1)));
        assert!("tch:cuda:x".parse::<DeviceChoice>().is_err());
        assert!(
            "cuda:x"
                .parse::<DeviceChoice>()
                .unwrap_err()
                .contains("cuda:N")
        );
    }

    #[test]
    fn device_lists() {
        let list: DeviceList = "cuda:0, cuda:1".parse().unwrap();
        assert_eq!(list.0, [DeviceChoice::Cuda(0), DeviceChoice::Cuda(1)]);
        assert!("cuda:0,cuda:0".parse::<DeviceList>().is_err());
        // Several CPU replicas share the CPU: only useful to test the data-parallel path.
        assert_eq!("flex,flex".parse::<DeviceList>().unwrap().0.len(), 2);
        assert!(list.all_reduces());
        for gathers in ["cuda:0", "flex,flex", "cuda:0,wgpu"] {
            assert!(
                !gathers.parse::<DeviceList>().unwrap().all_reduces(),
                "{gathers}"
            );
        }
    }
}
