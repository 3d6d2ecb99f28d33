//! The short seeded run of the safetensors fuzz target (fuzz/seeded.rs).

#[path = "../../../fuzz/src/model.rs"]
mod model;
#[path = "../../../fuzz/src/scratch.rs"]
mod scratch;
#[path = "../../../fuzz/seeded.rs"]
mod seeded;

#[global_allocator]
static ALLOCATOR: seeded::LargestAllocation = seeded::LargestAllocation;

#[test]
fn safetensors() {
    let summary = seeded::run("safetensors", 300, model::safetensors);
    assert!(summary.parsed > 0, "no checkpoint imported ({summary:?})");
}

/// A scalar where the VGGT layout splits a qkv tensor's rows into query, key and value: the
/// import indexed `shape[1..]` of an empty shape and panicked; now it is the shape error any
/// tensor of the wrong size gets.
#[test]
fn a_scalar_qkv_is_a_shape_error() {
    let path = seeded::root().join("fuzz/regressions/safetensors/scalar-qkv.safetensors");
    let bytes = std::fs::read(&path).expect("the regression input");
    let err = model::safetensors(&bytes).unwrap_err().to_string();
    assert!(
        err.contains("tensor `aggregator.patch_embed.blocks.0.attn.qkv.bias`")
            && err.contains("has shape []; the model expects [32]"),
        "{err}"
    );
}
