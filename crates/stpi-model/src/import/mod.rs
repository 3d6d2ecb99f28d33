//! Import of published safetensors checkpoints into our modules.
//!
//! Three steps, one file each: [`checkpoint`] opens single-file or sharded safetensors and widens
//! any float dtype to f32; [`layout`] says, for each published key, which of our module paths it
//! fills (or why it is ignored); [`loader`] walks a module and fills every parameter, checking
//! shapes and reporting what is missing or left over; [`export`] writes a module back out under
//! its own paths, and [`publish`] under a published layout's names.

use burn::module::{LoraAdapter, Reparameterization};

use crate::paths::ModulePath;

pub mod checkpoint;
pub mod export;
pub mod layout;
pub mod loader;
pub mod publish;

pub use checkpoint::Checkpoint;
pub use export::save_safetensors;
pub use layout::Layout;
pub use loader::{ImportReport, import_into};

/// PyTorch stores a linear map's weight as [out, in], Burn's `Linear` as [in, out]; import and
/// export transpose exactly these parameters, and the LoRA factors on them
/// ([`crate::lora`]). Burn's factors are `a`: [in, rank] and `b`: [rank, out] (W + s·A·B), so
/// transposed they are written as PEFT stores `lora_A.weight` ([rank, in]) and `lora_B.weight`
/// ([out, rank]) for W + s·B·A in PyTorch's orientation.
///
/// `containers[i]` is the type entered to reach `path[i]`: a factor is reached from the
/// `Linear` through its weight, the weight's reparameterization and the adapter.
fn is_linear_weight(path: &ModulePath) -> bool {
    match (path.containers.as_slice(), path.names.as_slice()) {
        ([.., linear, reparam, adapter], [.., weight, lora, factor])
            if reparam == "Reparameterization" =>
        {
            linear == "Struct:Linear"
                && adapter == "Struct:LoraAdapter"
                && weight == "weight"
                && lora == LoraAdapter::NAME
                && (factor == "a" || factor == "b")
        }
        ([.., linear], [.., weight]) => linear == "Struct:Linear" && weight == "weight",
        _ => false,
    }
}
