//! Which of our module paths each published checkpoint key fills.
//!
//! Our paths are the parameter groups of SPEC §3.1 (`vision.`, `vision_proj.`, `llm.`,
//! `expert.`, `action_io.`, `geometry.encoder.`) followed by the HF names below them, so most of
//! a layout is a prefix table. Keys that a checkpoint carries but the model deliberately does
//! not use (a tied LM head, SigLIP's pooling head, DINOv2's mask token) are listed with the
//! reason, so that an import has no silent leftovers: anything else unmatched is "unexpected".
//!
//! Each layout accepts every naming generation a user's file may carry: the hub's files, and
//! what transformers 5.0.0 and the newest release (5.27.1, the `transformers-5.27.1` parity
//! fixtures) write from `state_dict()` and `save_pretrained`:
//!
//! | layout | hub / transformers < 4.52 | transformers ≥ 4.52 `state_dict()` | transformers ≥ 5.1 (after 5.0.0) |
//! | --- | --- | --- | --- |
//! | paligemma | `vision_tower.vision_model.`, `multi_modal_projector.`, `language_model.model.`, `language_model.lm_head.` | `model.vision_tower.vision_model.`, `model.multi_modal_projector.`, `model.language_model.`, `lm_head.` | `vision_model.` level gone: `(model.)vision_tower.embeddings.`, `….encoder.`, `….post_layernorm.` |
//! | siglip | `vision_model.` (the hub's `SiglipModel` files add `text_model.`, `logit_scale`, `logit_bias`: ignored) | same | `embeddings.`, `encoder.`, `post_layernorm.`, `head.` |
//! | dinov2 | `encoder.layer.N.attention.attention.{query,key,value}.`, `….attention.output.dense.` | same | `state_dict()`: `encoder.layer.N.attention.{q,k,v,o}_proj.`; `save_pretrained` still writes the legacy names |
//! | gemma | `model.`, `lm_head.` | same | same |
//! | pi05 | LeRobot's keys, with or without `model.`; the PaliGemma part as in the paligemma row | | |
//!
//! Every alias meets the same module path, so a file imports whichever generation wrote it.

use std::fmt;
use std::str::FromStr;

/// The published layouts `stpi-convert` reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// `google/paligemma-3b-pt-224` (and HF `PaliGemmaForConditionalGeneration.state_dict()`).
    PaliGemma,
    /// `lerobot/pi05_base`: PaliGemma, the Gemma expert with adaRMS, action/time projections.
    Pi05,
    /// `facebook/dinov2-with-registers-*` (HF `Dinov2WithRegistersModel`).
    Dinov2,
    /// VGGT's checkpoint; only `aggregator.patch_embed.*` (its DINOv2 ViT-L/14) is imported.
    Vggt,
    /// HF `GemmaForCausalLM`.
    Gemma,
    /// HF `SiglipVisionModel`.
    Siglip,
    /// Our own `model.safetensors`: every key is already a module path.
    Native,
}

pub const ALL_LAYOUTS: [Layout; 7] = [
    Layout::PaliGemma,
    Layout::Pi05,
    Layout::Dinov2,
    Layout::Vggt,
    Layout::Gemma,
    Layout::Siglip,
    Layout::Native,
];

impl Layout {
    pub fn name(self) -> &'static str {
        match self {
            Layout::PaliGemma => "paligemma",
            Layout::Pi05 => "pi05",
            Layout::Dinov2 => "dinov2",
            Layout::Vggt => "vggt",
            Layout::Gemma => "gemma",
            Layout::Siglip => "siglip",
            Layout::Native => "native",
        }
    }

    /// Where `key` goes.
    pub fn route(self, key: &str) -> Route {
        match self {
            Layout::PaliGemma => route_paligemma(key),
            Layout::Pi05 => route_pi05(key),
            Layout::Dinov2 => route_dinov2(key),
            Layout::Vggt => route_vggt(key),
            Layout::Gemma => route_prefixes(
                key,
                &[(LM_HEAD, Fallback(EMBEDDING)), ("model.", To("llm."))],
            ),
            Layout::Native => route_prefixes(key, &[("", To(""))]),
            Layout::Siglip => route_prefixes(
                key,
                &[
                    ("vision_model.head.", Ignore(SIGLIP_HEAD)),
                    ("vision_model.", To("vision.")),
                    // The hub's `google/siglip-*` files hold the whole `SiglipModel`.
                    ("text_model.", Ignore(SIGLIP_TEXT)),
                    ("logit_scale", Ignore(SIGLIP_TEXT)),
                    ("logit_bias", Ignore(SIGLIP_TEXT)),
                    // transformers after 5.0: `SiglipVisionModel` without the level.
                    ("head.", Ignore(SIGLIP_HEAD)),
                    ("embeddings.", To("vision.embeddings.")),
                    ("encoder.", To("vision.encoder.")),
                    ("post_layernorm.", To("vision.post_layernorm.")),
                ],
            ),
        }
    }
}

impl fmt::Display for Layout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Layout {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ALL_LAYOUTS
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = ALL_LAYOUTS.iter().map(|l| l.name()).collect();
                format!("unknown layout `{s}`; expected one of {}", names.join(", "))
            })
    }
}

/// One of our parameters filled from (part of) a checkpoint tensor.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Target {
    pub path: String,
    /// `Some((i, n))`: the i-th of n equal row blocks (a fused qkv projection).
    pub rows: Option<(usize, usize)>,
    /// Used only when no other key fills the same path: a tied LM head stands in for the
    /// embedding table that some checkpoints (`lerobot/pi05_base`) leave out.
    pub fallback: bool,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Route {
    Import(Vec<Target>),
    Ignore(&'static str),
    Unknown,
}

/// A prefix rule: rename the prefix, or ignore everything under it.
#[derive(Clone, Copy)]
enum Rule {
    To(&'static str),
    /// Like `To`, but yields to any other key that fills the same path.
    Fallback(&'static str),
    Ignore(&'static str),
}
use Rule::{Fallback, Ignore, To};

const SIGLIP_HEAD: &str = "SigLIP's attention-pooling head; PaliGemma uses the patch tokens";
const SIGLIP_TEXT: &str = "SigLIP's text tower and contrastive scale; ST-π uses the image tower";

fn route_prefixes(key: &str, rules: &[(&str, Rule)]) -> Route {
    for (from, rule) in rules {
        if let Some(rest) = key.strip_prefix(from) {
            return match rule {
                To(to) | Fallback(to) => Route::Import(vec![Target {
                    path: format!("{to}{rest}"),
                    rows: None,
                    fallback: matches!(rule, Fallback(_)),
                }]),
                Ignore(reason) => Route::Ignore(reason),
            };
        }
    }
    Route::Unknown
}

/// The hub checkpoint's names, transformers ≥ 4.52's `state_dict()` names, and both without
/// SigLIP's `vision_model.` level (transformers after 5.0). The longer prefixes come first.
const PALIGEMMA_RULES: &[(&str, Rule)] = &[
    ("vision_tower.vision_model.head.", Ignore(SIGLIP_HEAD)),
    ("model.vision_tower.vision_model.head.", Ignore(SIGLIP_HEAD)),
    ("vision_tower.vision_model.", To("vision.")),
    ("model.vision_tower.vision_model.", To("vision.")),
    ("vision_tower.head.", Ignore(SIGLIP_HEAD)),
    ("model.vision_tower.head.", Ignore(SIGLIP_HEAD)),
    ("vision_tower.", To("vision.")),
    ("model.vision_tower.", To("vision.")),
    ("multi_modal_projector.linear.", To("vision_proj.")),
    ("model.multi_modal_projector.linear.", To("vision_proj.")),
    ("language_model.model.", To("llm.")),
    ("model.language_model.", To("llm.")),
    ("language_model.lm_head.weight", Fallback(EMBEDDING)),
    (LM_HEAD, Fallback(EMBEDDING)),
];

/// The LM head is tied to the embedding table (SPEC §3.6).
const LM_HEAD: &str = "lm_head.weight";
const EMBEDDING: &str = "llm.embed_tokens.weight";

fn route_paligemma(key: &str) -> Route {
    route_prefixes(key, PALIGEMMA_RULES)
}

fn route_pi05(key: &str) -> Route {
    // The hub file has no leading `model.`; checkpoints saved by LeRobot training do.
    let key = key.strip_prefix("model.").unwrap_or(key);
    if let Some(rest) = key.strip_prefix("paligemma_with_expert.paligemma.") {
        return route_paligemma(rest);
    }
    route_prefixes(
        key,
        &[
            (
                "paligemma_with_expert.gemma_expert.lm_head.",
                Ignore(
                    "the action expert's LM head is never used (its output goes to action_out_proj)",
                ),
            ),
            (
                "paligemma_with_expert.gemma_expert.model.embed_tokens.",
                Ignore("the action expert reads embeddings, never token ids"),
            ),
            ("paligemma_with_expert.gemma_expert.model.", To("expert.")),
            ("action_in_proj.", To("action_io.action_in_proj.")),
            ("action_out_proj.", To("action_io.action_out_proj.")),
            ("time_mlp_in.", To("action_io.time_mlp_in.")),
            ("time_mlp_out.", To("action_io.time_mlp_out.")),
        ],
    )
}

const MASK_TOKEN: &str = "DINOv2's masked-image-modelling token, unused for feature extraction";

fn route_dinov2(key: &str) -> Route {
    if let Some(path) = dinov2_fused_names(key) {
        return Route::Import(vec![Target {
            path,
            rows: None,
            fallback: false,
        }]);
    }
    route_prefixes(
        key,
        &[
            ("embeddings.mask_token", Ignore(MASK_TOKEN)),
            ("embeddings.", To("geometry.encoder.embeddings.")),
            ("encoder.", To("geometry.encoder.encoder.")),
            ("layernorm.", To("geometry.encoder.layernorm.")),
        ],
    )
}

/// transformers after 5.0 names DINOv2's attention projections as its other ViTs do:
/// `encoder.layer.N.attention.{q,k,v,o}_proj.*` for the legacy `attention.attention.{query,key,
/// value}.*` and `attention.output.dense.*`.
fn dinov2_fused_names(key: &str) -> Option<String> {
    let rest = key.strip_prefix("encoder.layer.")?;
    let (index, inner) = rest.split_once(".attention.")?;
    index.parse::<usize>().ok()?;
    let (projection, param) = inner.split_once('.')?;
    let ours = match projection {
        "q_proj" => "attention.query",
        "k_proj" => "attention.key",
        "v_proj" => "attention.value",
        "o_proj" => "output.dense",
        _ => return None,
    };
    Some(format!(
        "geometry.encoder.encoder.layer.{index}.attention.{ours}.{param}"
    ))
}

/// VGGT embeds the torch-hub DINOv2 (`dinov2_vitl14_reg`), whose names differ from HF's and
/// whose attention stores q, k and v as one fused `qkv` projection.
fn route_vggt(key: &str) -> Route {
    let Some(rest) = key.strip_prefix("aggregator.patch_embed.") else {
        return Route::Ignore("outside VGGT's DINOv2 patch embedder (aggregator.patch_embed)");
    };
    let to = |path: String| {
        Route::Import(vec![Target {
            path: format!("geometry.encoder.{path}"),
            rows: None,
            fallback: false,
        }])
    };
    match rest {
        "cls_token" => return to("embeddings.cls_token".into()),
        "register_tokens" => return to("embeddings.register_tokens".into()),
        "pos_embed" => return to("embeddings.position_embeddings".into()),
        "mask_token" => return Route::Ignore(MASK_TOKEN),
        _ => {}
    }
    if let Some(param) = rest.strip_prefix("patch_embed.proj.") {
        return to(format!("embeddings.patch_embeddings.projection.{param}"));
    }
    if let Some(param) = rest.strip_prefix("norm.") {
        return to(format!("layernorm.{param}"));
    }
    let Some(block) = rest.strip_prefix("blocks.") else {
        return Route::Unknown;
    };
    let Some((index, inner)) = block.split_once('.') else {
        return Route::Unknown;
    };
    if index.parse::<usize>().is_err() {
        return Route::Unknown;
    }
    let layer = format!("encoder.layer.{index}");
    if let Some(param) = inner.strip_prefix("attn.qkv.") {
        let parts = ["query", "key", "value"];
        return Route::Import(
            parts
                .iter()
                .enumerate()
                .map(|(i, name)| Target {
                    path: format!("geometry.encoder.{layer}.attention.attention.{name}.{param}"),
                    rows: Some((i, parts.len())),
                    fallback: false,
                })
                .collect(),
        );
    }
    let renamed = if let Some(param) = inner.strip_prefix("attn.proj.") {
        format!("attention.output.dense.{param}")
    } else if inner == "ls1.gamma" {
        "layer_scale1.lambda1".to_string()
    } else if inner == "ls2.gamma" {
        "layer_scale2.lambda1".to_string()
    } else if ["norm1.", "norm2.", "mlp.fc1.", "mlp.fc2."]
        .iter()
        .any(|p| inner.starts_with(p))
    {
        inner.to_string()
    } else {
        return Route::Unknown;
    };
    to(format!("{layer}.{renamed}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn single(route: Route) -> String {
        match route {
            Route::Import(targets) if targets.len() == 1 => targets[0].path.clone(),
            other => panic!("expected one target, got {other:?}"),
        }
    }

    #[test]
    fn paligemma_hub_and_state_dict_names_meet() {
        let hub = "language_model.model.layers.3.self_attn.q_proj.weight";
        let sd = "model.language_model.layers.3.self_attn.q_proj.weight";
        assert_eq!(
            single(Layout::PaliGemma.route(hub)),
            "llm.layers.3.self_attn.q_proj.weight"
        );
        assert_eq!(
            single(Layout::PaliGemma.route(sd)),
            "llm.layers.3.self_attn.q_proj.weight"
        );
        let Route::Import(head) = Layout::PaliGemma.route("lm_head.weight") else {
            panic!("a tied LM head can stand in for the embedding");
        };
        assert!(head[0].fallback && head[0].path == "llm.embed_tokens.weight");
        assert_eq!(Layout::PaliGemma.route("something.else"), Route::Unknown);
    }

    #[test]
    fn every_naming_generation_meets_the_same_path() {
        for (layout, legacy, newest) in [
            (
                Layout::Dinov2,
                "encoder.layer.2.attention.attention.key.bias",
                "encoder.layer.2.attention.k_proj.bias",
            ),
            (
                Layout::Dinov2,
                "encoder.layer.0.attention.output.dense.weight",
                "encoder.layer.0.attention.o_proj.weight",
            ),
            (
                Layout::Siglip,
                "vision_model.encoder.layers.1.mlp.fc1.weight",
                "encoder.layers.1.mlp.fc1.weight",
            ),
            (
                Layout::PaliGemma,
                "vision_tower.vision_model.post_layernorm.bias",
                "vision_tower.post_layernorm.bias",
            ),
            (
                Layout::PaliGemma,
                "model.vision_tower.vision_model.embeddings.patch_embedding.weight",
                "model.vision_tower.embeddings.patch_embedding.weight",
            ),
            (
                Layout::Pi05,
                "paligemma_with_expert.paligemma.model.vision_tower.vision_model.embeddings.position_embedding.weight",
                "paligemma_with_expert.paligemma.model.vision_tower.embeddings.position_embedding.weight",
            ),
        ] {
            assert_eq!(
                single(layout.route(legacy)),
                single(layout.route(newest)),
                "{layout}: {newest}"
            );
        }
        assert!(matches!(
            Layout::Siglip.route("head.probe"),
            Route::Ignore(_)
        ));
        for whole_siglip_model in ["text_model.head.weight", "logit_scale", "logit_bias"] {
            assert!(matches!(
                Layout::Siglip.route(whole_siglip_model),
                Route::Ignore(_)
            ));
        }
        assert!(matches!(
            Layout::PaliGemma.route("vision_tower.head.mlp.fc1.weight"),
            Route::Ignore(_)
        ));
    }

    #[test]
    fn vggt_fused_qkv_splits_into_three_row_blocks() {
        let Route::Import(targets) =
            Layout::Vggt.route("aggregator.patch_embed.blocks.7.attn.qkv.bias")
        else {
            panic!("qkv must import");
        };
        let paths: Vec<_> = targets.iter().map(|t| (t.path.as_str(), t.rows)).collect();
        assert_eq!(
            paths,
            [
                (
                    "geometry.encoder.encoder.layer.7.attention.attention.query.bias",
                    Some((0, 3))
                ),
                (
                    "geometry.encoder.encoder.layer.7.attention.attention.key.bias",
                    Some((1, 3))
                ),
                (
                    "geometry.encoder.encoder.layer.7.attention.attention.value.bias",
                    Some((2, 3))
                ),
            ]
        );
        assert!(matches!(
            Layout::Vggt.route("camera_head.trunk.0.weight"),
            Route::Ignore(_)
        ));
        assert_eq!(
            Layout::Vggt.route("aggregator.patch_embed.blocks.x.norm1.weight"),
            Route::Unknown
        );
    }

    #[test]
    fn layout_names_round_trip() {
        for layout in ALL_LAYOUTS {
            assert_eq!(layout.name().parse::<Layout>(), Ok(layout));
        }
        assert!("pi0".parse::<Layout>().unwrap_err().contains("pi05"));
    }
}
