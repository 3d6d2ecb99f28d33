//! stpi-model's safetensors import: a checkpoint opened, every tensor read, every key routed,
//! then imported into a small module.

use burn::tensor::Device;
use stpi_model::ModelError;
use stpi_model::dinov2::Dinov2Config;
use stpi_model::import::layout::ALL_LAYOUTS;
use stpi_model::import::{Checkpoint, Layout, import_into};

use crate::scratch;

/// The sizes of the VGGT fixture (`tests/fixtures/checkpoints/vggt/stpi_model.json`), so the
/// import of its mutations gets as far as the row-split qkv weights.
fn vggt_fixture() -> Dinov2Config {
    Dinov2Config {
        mlp_width: 128,
        image_size: 42,
        ..Dinov2Config::tiny()
    }
}

pub fn safetensors(bytes: &[u8]) -> Result<(), ModelError> {
    let path = scratch::write("model.safetensors", bytes);
    let checkpoint = Checkpoint::open(&path)?;
    for key in checkpoint.keys() {
        for layout in ALL_LAYOUTS {
            let _ = layout.route(key);
        }
        // One of the two fails on the dtype; both are what an import may call.
        let _ = (checkpoint.read_f32(key), checkpoint.read_i64(key));
    }
    let module = vggt_fixture().init(&Device::default());
    import_into(module, &checkpoint, Layout::Vggt, "geometry.encoder.").map(drop)
}
