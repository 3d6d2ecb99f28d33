//! How data-parallel replicas sum their gradients, chosen by backend when the replicas are
//! built.
//!
//! Where the devices' runtime moves data between its devices itself, Burn's own collective does
//! it, as burn-train's `DistributedDataParallel` strategy does: every trainable parameter of
//! every replica is marked distributed (`Tensor::set_distributed`) and each replica's backward
//! pass all-reduces each parameter's gradient as soon as it is complete
//! (`burn::tensor::distributed`), so every replica ends its backward holding the sum. In cubecl
//! 0.11 only CUDA has that transport, and only where NCCL loads (`Client::has_device_transport`).
//! Everywhere else — Flex, wgpu (whose cubecl runtime refuses collectives), a CUDA machine
//! without NCCL, a mix of backends — each replica's gradients are copied to the first device,
//! where the step's accumulator adds them in replica order.
//!
//! Burn 0.22.1's collective reaches the devices of one process only: there is no cross-node
//! all-reduce to choose.

use burn::module::{Module, ModuleMapper, Param};
use burn::optim::GradientsParams;
use burn::tensor::distributed::{DistributedConfig, DistributedContext, ReduceOperation};
use burn::tensor::{Device, Tensor};
use stpi_model::stpi::StPi;

pub enum GradientSum {
    /// Each replica's gradients are copied to this device (the first, without autodiff).
    Gather(Device),
    /// Burn's all-reduce between the replicas during backward; replica 0 (on `lead`, with
    /// autodiff) keeps the sum. `_context` keeps Burn's sync server alive while the replicas
    /// train.
    AllReduce {
        lead: Device,
        _context: DistributedContext,
    },
}

impl GradientSum {
    /// The sum for replicas on `devices` (without autodiff, the first being the main one).
    pub fn for_devices(devices: &[Device]) -> Self {
        if devices.len() < 2 || !devices.iter().all(has_device_transport) {
            return GradientSum::Gather(devices[0].clone());
        }
        let autodiff: Vec<Device> = devices.iter().map(|d| d.clone().autodiff()).collect();
        GradientSum::AllReduce {
            lead: autodiff[0].clone(),
            // Each replica's loss is already scaled by 1/(replicas · accumulation).
            _context: DistributedContext::init(
                autodiff,
                DistributedConfig {
                    all_reduce_op: ReduceOperation::Sum,
                },
            ),
        }
    }

    /// Whether every replica must join every backward pass: a collective waits for all.
    pub fn is_collective(&self) -> bool {
        matches!(self, GradientSum::AllReduce { .. })
    }

    /// How the sum is made, as the trainer reports it.
    pub fn describe(&self) -> &'static str {
        match self {
            GradientSum::Gather(_) => "gathered on the first device",
            GradientSum::AllReduce { .. } => "all-reduced by Burn's collective",
        }
    }

    /// What the backward passes need of a replica: under the collective, its trainable
    /// parameters marked distributed.
    pub fn prepare(&self, replica: StPi) -> StPi {
        match self {
            GradientSum::Gather(_) => replica,
            GradientSum::AllReduce { .. } => replica.map(&mut MarkDistributed),
        }
    }

    /// `replica`'s share of the step's gradient sum: its gradients on the first device, or
    /// under the collective the already summed gradients of replica 0 and nothing from the
    /// others (theirs are the same sum, on their own devices).
    pub fn share(&self, grads: GradientsParams, replica: &StPi) -> Option<GradientsParams> {
        let first = replica.devices().first().cloned();
        match self {
            GradientSum::Gather(gather) if first.as_ref() == Some(gather) => Some(grads),
            GradientSum::Gather(gather) => Some(grads.to_device(gather, replica)),
            GradientSum::AllReduce { lead, .. } => (first.as_ref() == Some(lead)).then_some(grads),
        }
    }
}

/// Whether `device`'s runtime moves data between its devices itself, which Burn's collectives
/// need: cubecl's CUDA runtime where NCCL loads, no other runtime in cubecl 0.11 (on wgpu an
/// all-reduce panics with "no transport between its devices").
fn has_device_transport(device: &Device) -> bool {
    #[cfg(any(feature = "cuda", feature = "wgpu"))]
    if let burn::backend::DispatchDevice::Cube(cube) = device.as_dispatch() {
        return cube.client().has_device_transport();
    }
    let _ = device;
    false
}

/// Marks every trainable parameter distributed under its own id, as burn-train's DDP strategy
/// does (`ModuleSharder`); frozen ones take no part in backward.
struct MarkDistributed;

impl ModuleMapper for MarkDistributed {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let tensor = if tensor.is_require_grad() {
            tensor.set_distributed(id)
        } else {
            tensor
        };
        Param::from_mapped_value(id, tensor, mapper)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_replicas_gather() {
        for devices in [vec![Device::flex()], vec![Device::flex(), Device::flex()]] {
            assert!(!GradientSum::for_devices(&devices).is_collective());
        }
    }

    /// lavapipe, or any Vulkan driver: cubecl's wgpu runtime has no device transport, so two wgpu
    /// replicas would gather. Opens the device, so it runs where `STPI_WGPU` says one exists.
    #[cfg(feature = "wgpu")]
    #[test]
    fn wgpu_has_no_collective() {
        if std::env::var_os("STPI_WGPU").is_none() {
            eprintln!("skipped: set STPI_WGPU where a Vulkan driver is installed");
            return;
        }
        let wgpu = Device::wgpu(burn::tensor::DeviceKind::DefaultDevice);
        assert!(!has_device_transport(&wgpu));
        assert!(!GradientSum::for_devices(&[wgpu.clone(), wgpu]).is_collective());
    }
}
