//! Import of published safetensors checkpoints into our modules.
//!
//! Three steps, one file each: [`checkpoint`] opens single-file or sharded safetensors and widens
//! any float dtype to f32; [`layout`] says, for each published key, which of our module paths it
//! fills (or why it is ignored); [`loader`] walks a module and fills every parameter, checking
//! shapes and reporting what is missing or left over; [`export`] writes a module back out under
//! its own paths.

pub mod checkpoint;
pub mod export;
pub mod layout;
pub mod loader;

pub use checkpoint::Checkpoint;
pub use export::save_safetensors;
pub use layout::Layout;
pub use loader::{ImportReport, import_into};

/// PyTorch stores a linear map's weight as [out, in], Burn's `Linear` as [in, out]; import and
/// export transpose exactly these parameters.
fn is_linear_weight(containers: &[String], path: &[String]) -> bool {
    containers.last().is_some_and(|c| c == "Struct:Linear")
        && path.last().is_some_and(|p| p == "weight")
}
