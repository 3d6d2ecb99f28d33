//! Writing a module's parameters under a published layout's names, so that weights trained or
//! converted here load where the published checkpoint loads: HF `from_pretrained`, LeRobot's
//! `PI05Policy`, and back through [`super::import_into`] bit for bit.
//!
//! The names are the ones the hub's own files use (the first column of the alias table in
//! [`super::layout`]), which every transformers generation reads. What a layout has no place for
//! (ST-π's geometry encoder, fusion, prompts and heads in a π0.5 file) is left out and counted in
//! the report; a tied LM head is written as the hub's file writes it.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use burn::module::Module;

use super::export::{collect_parameters, write_tensors};
use super::layout::Layout;
use crate::error::ModelError;

/// Our path prefix → the published one, longest first where they nest.
fn prefixes(layout: Layout) -> Option<&'static [(&'static str, &'static str)]> {
    const PALIGEMMA: &[(&str, &str)] = &[
        ("vision.", "vision_tower.vision_model."),
        ("vision_proj.", "multi_modal_projector.linear."),
        ("llm.", "language_model.model."),
    ];
    const PI05: &[(&str, &str)] = &[
        (
            "vision.",
            "paligemma_with_expert.paligemma.model.vision_tower.vision_model.",
        ),
        (
            "vision_proj.",
            "paligemma_with_expert.paligemma.model.multi_modal_projector.linear.",
        ),
        (
            "llm.",
            "paligemma_with_expert.paligemma.model.language_model.",
        ),
        ("expert.", "paligemma_with_expert.gemma_expert.model."),
        ("action_io.", ""),
    ];
    Some(match layout {
        Layout::PaliGemma => PALIGEMMA,
        Layout::Pi05 => PI05,
        Layout::Dinov2 => &[("geometry.encoder.", "")],
        Layout::Gemma => &[("llm.", "model.")],
        Layout::Siglip => &[("vision.", "vision_model.")],
        Layout::Native => &[("", "")],
        // VGGT's file is a whole 3D model; stpi holds only its DINOv2.
        Layout::Vggt => return None,
    })
}

/// `path`'s name in `layout`, if the layout has a place for it.
pub fn published_key(layout: Layout, path: &str) -> Option<String> {
    prefixes(layout)?.iter().find_map(|(ours, theirs)| {
        path.strip_prefix(ours)
            .map(|rest| format!("{theirs}{rest}"))
    })
}

/// What [`save_published`] wrote and left out.
#[derive(Debug, Default)]
pub struct PublishReport {
    pub written: usize,
    /// Parameters the layout has no place for, counted by their top-level group.
    pub left_out: BTreeMap<String, usize>,
}

impl std::fmt::Display for PublishReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} tensors written", self.written)?;
        if !self.left_out.is_empty() {
            let groups: Vec<_> = self
                .left_out
                .iter()
                .map(|(group, n)| format!("{group} ({n})"))
                .collect();
            write!(f, "; the layout has no place for {}", groups.join(", "))?;
        }
        Ok(())
    }
}

/// Writes `module`'s parameters (paths under `scope`, as [`super::import_into`] fills them) to
/// `path` under `layout`'s names.
///
/// A LoRA factor has no published name: merge the adapters first (a trained run's weights are
/// merged when loaded).
pub fn save_published<M: Module>(
    module: &M,
    layout: Layout,
    scope: &str,
    path: &Path,
    metadata: Option<HashMap<String, String>>,
) -> Result<PublishReport, ModelError> {
    let unsupported = || ModelError::Config {
        field: "layout".into(),
        message: format!(
            "`{layout}` cannot be written; export to the layout of its DINOv2 (`dinov2`)"
        ),
    };
    prefixes(layout).ok_or_else(unsupported)?;
    let mut report = PublishReport::default();
    let mut tensors = BTreeMap::new();
    for (ours, tensor) in collect_parameters(module, scope) {
        if ours.contains(".lora.") {
            return Err(ModelError::Config {
                field: ours,
                message: "an unmerged LoRA factor has no published name; merge the adapters first"
                    .into(),
            });
        }
        match published_key(layout, &ours) {
            Some(theirs) => {
                tensors.insert(theirs, tensor);
            }
            None => {
                let group = ours.split('.').next().unwrap_or_default().to_string();
                *report.left_out.entry(group).or_default() += 1;
            }
        }
    }
    tie_lm_head(layout, &mut tensors);
    add_mask_token(layout, &mut tensors);
    report.written = tensors.len();
    write_tensors(tensors, path, metadata)?;
    Ok(report)
}

/// `lerobot/pi05_base` stores the tied embedding once, as the PaliGemma LM head (the name
/// `save_model` keeps); write it the same way so the file has the hub file's keys.
fn tie_lm_head(layout: Layout, tensors: &mut BTreeMap<String, (Vec<usize>, Vec<u8>)>) {
    if layout == Layout::Pi05 {
        let embedding = "paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight";
        if let Some(table) = tensors.remove(embedding) {
            tensors.insert(
                "paligemma_with_expert.paligemma.lm_head.weight".into(),
                table,
            );
        }
    }
}

/// HF's DINOv2 has a masked-image-modelling token that feature extraction never reads (the
/// import ignores it); write it as HF initialises it, zero, so `from_pretrained` finds every key.
fn add_mask_token(layout: Layout, tensors: &mut BTreeMap<String, (Vec<usize>, Vec<u8>)>) {
    let Some((shape, _)) = tensors.get("embeddings.cls_token") else {
        return;
    };
    if layout == Layout::Dinov2 {
        let width = shape[2];
        tensors.insert(
            "embeddings.mask_token".into(),
            (vec![1, width], vec![0; width * 4]),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::layout::Route;

    /// Every published name goes back, through the import routes, to the path it came from.
    #[test]
    fn published_names_route_back_to_their_paths() {
        for (layout, path) in [
            (
                Layout::PaliGemma,
                "vision.encoder.layers.0.self_attn.q_proj.weight",
            ),
            (Layout::PaliGemma, "vision_proj.bias"),
            (Layout::PaliGemma, "llm.layers.1.mlp.down_proj.weight"),
            (Layout::Pi05, "expert.layers.0.input_layernorm.dense.weight"),
            (Layout::Pi05, "action_io.time_mlp_out.bias"),
            (Layout::Pi05, "llm.norm.weight"),
            (
                Layout::Dinov2,
                "geometry.encoder.encoder.layer.3.layer_scale1.lambda1",
            ),
            (Layout::Gemma, "llm.embed_tokens.weight"),
            (Layout::Siglip, "vision.post_layernorm.weight"),
        ] {
            let key = published_key(layout, path).unwrap();
            let Route::Import(targets) = layout.route(&key) else {
                panic!("{layout}: {key} does not import");
            };
            assert_eq!(targets[0].path, path, "{layout}: {key}");
        }
        assert_eq!(
            published_key(Layout::Pi05, "geometry.encoder.layernorm.bias"),
            None
        );
        assert_eq!(
            published_key(Layout::Vggt, "geometry.encoder.layernorm.bias"),
            None
        );
    }
}
