//! Writing a module's parameters as f32 safetensors under their module paths (SPEC §7
//! `model.safetensors`), the format [`super::Layout::Native`] reads back.
//!
//! Linear weights are written as PyTorch stores them, [out, in], so that our files read like any
//! other checkpoint (in Python too) and go back in through the same import path.
//!
//! A LoRA-adapted weight ([`crate::lora`]) is written as its frozen base under its own path, never
//! as base + update, and its factors under `<path>.lora.a` ([rank, in]) and `<path>.lora.b`
//! ([out, rank]), PEFT's `lora_A` / `lora_B` orientation. Burn's visitor hands us exactly that: the
//! weight without its adapter, then the adapter's parameters one module deeper. The update's scale
//! (`alpha / rank`) is not a tensor and is not written.

use std::collections::BTreeMap;
use std::path::Path;

use burn::module::{Module, Param};
use burn::tensor::Tensor;
use safetensors::{Dtype, View};

use crate::error::ModelError;
use crate::paths::{ModulePath, PathVisitor, visit_paths};

/// Every float parameter of `module` by `prefix` + path, as little-endian f32 bytes with its
/// shape.
pub fn collect_parameters<M: Module>(
    module: &M,
    prefix: &str,
) -> BTreeMap<String, (Vec<usize>, Vec<u8>)> {
    collect_parameters_where(module, prefix, &|_| true)
}

/// [`collect_parameters`] for the keys `keep` accepts only; the others are not read back from
/// the device.
pub fn collect_parameters_where<M: Module>(
    module: &M,
    prefix: &str,
    keep: &dyn Fn(&str) -> bool,
) -> BTreeMap<String, (Vec<usize>, Vec<u8>)> {
    let mut collector = Collector {
        prefix: prefix.to_string(),
        tensors: BTreeMap::new(),
        keep,
    };
    visit_paths(module, &mut collector);
    collector.tensors
}

/// Writes `module` to `path` with every key under `prefix` (the caller owns atomicity: write to
/// a temporary name, then rename).
pub fn save_safetensors<M: Module>(
    module: &M,
    path: &Path,
    prefix: &str,
    metadata: Option<std::collections::HashMap<String, String>>,
) -> Result<(), ModelError> {
    write_tensors(collect_parameters(module, prefix), path, metadata)
}

/// Writes f32 `tensors` (name → shape, little-endian bytes) to `path`.
pub fn write_tensors(
    tensors: BTreeMap<String, (Vec<usize>, Vec<u8>)>,
    path: &Path,
    metadata: Option<std::collections::HashMap<String, String>>,
) -> Result<(), ModelError> {
    let views: Vec<(String, Bytes)> = tensors
        .into_iter()
        .map(|(name, (shape, data))| (name, Bytes { shape, data }))
        .collect();
    safetensors::serialize_to_file(views, metadata, path).map_err(|e| ModelError::io(path, e))
}

struct Collector<'a> {
    prefix: String,
    tensors: BTreeMap<String, (Vec<usize>, Vec<u8>)>,
    keep: &'a dyn Fn(&str) -> bool,
}

impl PathVisitor for Collector<'_> {
    fn visit<const D: usize>(&mut self, path: &ModulePath, param: &Param<Tensor<D>>) {
        let key = format!("{}{}", self.prefix, path.dotted());
        if !(self.keep)(&key) {
            return;
        }
        // The stored value: what the import fills back in. (The visitor never passes an adapted
        // weight with its adapter attached, so this is also `val()`; `base()` says so.)
        let tensor = if super::is_linear_weight(path) && D == 2 {
            param.base().swap_dims(0, 1)
        } else {
            param.base()
        };
        let shape = tensor.dims().to_vec();
        let values = tensor
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("converted to f32 above");
        let data = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.tensors.insert(key, (shape, data));
    }
}

struct Bytes {
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl View for Bytes {
    fn dtype(&self) -> Dtype {
        Dtype::F32
    }

    fn shape(&self) -> &[usize] {
        &self.shape
    }

    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(&self.data)
    }

    fn data_len(&self) -> usize {
        self.data.len()
    }
}
