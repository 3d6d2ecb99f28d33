//! `stpi-convert`: import a published checkpoint into our modules, report every key, optionally
//! write it back under our module paths and run a forward pass as a smoke check.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Device, Distribution, Int, Tensor};
use stpi_model::ModelError;
use stpi_model::attention::causal_visibility;
use stpi_model::dinov2::{Dinov2, Dinov2Config};
use stpi_model::gemma::{Gemma, GemmaConfig};
use stpi_model::import::publish::{PublishReport, save_published};
use stpi_model::import::{Checkpoint, ImportReport, Layout, import_into};
use stpi_model::paligemma::{PaliGemma, PaliGemmaConfig};
use stpi_model::pi05::{Pi05, Pi05Config, Pi05Observation};
use stpi_model::siglip::{Siglip, SiglipConfig};

#[derive(Debug, thiserror::Error)]
pub enum ConvertError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("{}: {message}", path.display())]
    Config { path: PathBuf, message: String },
}

fn config_error(path: &Path, message: impl Into<String>) -> ConvertError {
    ConvertError::Config {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// A model built for one layout and filled from its checkpoint.
/// Boxed: the modules are large structs of parameter handles.
pub enum Imported {
    PaliGemma(Box<PaliGemma>),
    Pi05(Box<Pi05>),
    Dinov2(Box<Dinov2>),
    Gemma(Box<Gemma>),
    Siglip(Box<Siglip>),
}

/// Where each layout's module sits among ST-π's parameter groups (SPEC §3.1).
fn scope(layout: Layout) -> &'static str {
    match layout {
        Layout::Dinov2 | Layout::Vggt => "geometry.encoder.",
        Layout::Gemma => "llm.",
        Layout::Siglip => "vision.",
        Layout::PaliGemma | Layout::Pi05 | Layout::Native => "",
    }
}

/// The checkpoint's `config.json`: beside the file, or inside the directory.
fn find_config_json(checkpoint: &Path) -> PathBuf {
    if checkpoint.is_dir() {
        checkpoint.join("config.json")
    } else {
        checkpoint.with_file_name("config.json")
    }
}

fn read_json(path: &Path) -> Result<serde_json::Value, ConvertError> {
    let text = std::fs::read_to_string(path).map_err(|e| config_error(path, e.to_string()))?;
    serde_json::from_str(&text).map_err(|e| config_error(path, format!("invalid JSON: {e}")))
}

/// Reads our own serde config (`--model-config`), rejecting unknown fields.
fn read_model_config<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ConvertError> {
    serde_json::from_value(read_json(path)?).map_err(|e| config_error(path, e.to_string()))
}

/// Sizes of a LeRobot π0.5 `config.json`: named variants, padded action width, image size.
fn pi05_from_lerobot(json: &serde_json::Value, path: &Path) -> Result<Pi05Config, ConvertError> {
    let text = |field: &str| {
        json.get(field).and_then(|v| v.as_str()).ok_or_else(|| {
            config_error(
                path,
                format!("field `{field}`: missing; expected a variant name"),
            )
        })
    };
    let mut config = Pi05Config::pi05_base();
    if text("paligemma_variant")? != "gemma_2b" {
        return Err(config_error(
            path,
            "field `paligemma_variant`: only `gemma_2b` is published",
        ));
    }
    if text("action_expert_variant")? != "gemma_300m" {
        return Err(config_error(
            path,
            "field `action_expert_variant`: only `gemma_300m` is published",
        ));
    }
    if let Some(dim) = json.get("max_action_dim").and_then(|v| v.as_u64()) {
        config.action_dim = dim as usize;
    }
    if let Some(size) = json
        .get("image_resolution")
        .and_then(|v| v.get(0))
        .and_then(|v| v.as_u64())
    {
        config.paligemma.vision.image_size = size as usize;
    }
    Ok(config)
}

/// Builds the layout's model from `model_config` (our JSON schema) or else from the checkpoint's
/// published `config.json`, then imports the weights.
pub fn import(
    layout: Layout,
    checkpoint_path: &Path,
    model_config: Option<&Path>,
    device: &Device,
) -> Result<(Imported, ImportReport), ConvertError> {
    let checkpoint = Checkpoint::open(checkpoint_path)?;
    let sizes = Sizes {
        model_config,
        checkpoint: checkpoint_path,
    };
    let scope = scope(layout);
    Ok(match layout {
        Layout::PaliGemma => {
            let config: PaliGemmaConfig = sizes.read(PaliGemmaConfig::from_hf)?;
            config.validate()?;
            let (model, report) = import_into(config.init(device), &checkpoint, layout, scope)?;
            (Imported::PaliGemma(Box::new(model)), report)
        }
        Layout::Pi05 => {
            let config: Pi05Config = sizes.read_with(pi05_from_lerobot)?;
            config.validate()?;
            let (model, report) = import_into(config.init(device), &checkpoint, layout, scope)?;
            (Imported::Pi05(Box::new(model)), report)
        }
        Layout::Dinov2 | Layout::Vggt => {
            let config: Dinov2Config = match layout {
                Layout::Dinov2 => sizes.read(Dinov2Config::from_hf)?,
                _ => sizes.read_with(vggt_encoder)?,
            };
            config.validate()?;
            let (model, report) = import_into(config.init(device), &checkpoint, layout, scope)?;
            (Imported::Dinov2(Box::new(model)), report)
        }
        Layout::Gemma => {
            let config: GemmaConfig = sizes.read(GemmaConfig::from_hf)?;
            config.validate()?;
            let (model, report) = import_into(config.init(device), &checkpoint, layout, scope)?;
            (Imported::Gemma(Box::new(model)), report)
        }
        Layout::Siglip => {
            let config: SiglipConfig = sizes.read(SiglipConfig::from_hf)?;
            config.validate()?;
            let (model, report) = import_into(config.init(device), &checkpoint, layout, scope)?;
            (Imported::Siglip(Box::new(model)), report)
        }
        Layout::Native => {
            return Err(config_error(
                checkpoint_path,
                "`native` checkpoints are already in our layout; nothing to convert",
            ));
        }
    })
}

/// Where a model's sizes come from: `model_config` (our JSON schema) when given, else the
/// checkpoint's published `config.json`.
struct Sizes<'a> {
    model_config: Option<&'a Path>,
    checkpoint: &'a Path,
}

impl Sizes<'_> {
    /// With a published config read by the model's own `from_hf(json, file name)`.
    fn read<T: serde::de::DeserializeOwned>(
        &self,
        from_hf: fn(&serde_json::Value, &str) -> Result<T, ModelError>,
    ) -> Result<T, ConvertError> {
        self.read_with(|json, path| Ok(from_hf(json, &path.display().to_string())?))
    }

    /// With a published config read by `from_published(json, its path)`.
    fn read_with<T: serde::de::DeserializeOwned>(
        &self,
        from_published: impl FnOnce(&serde_json::Value, &Path) -> Result<T, ConvertError>,
    ) -> Result<T, ConvertError> {
        match self.model_config {
            Some(path) => read_model_config(path),
            None => {
                let path = find_config_json(self.checkpoint);
                from_published(&read_json(&path)?, &path)
            }
        }
    }
}

/// VGGT's config names only the input size; its encoder is DINOv2-L/14 + 4 registers.
fn vggt_encoder(json: &serde_json::Value, path: &Path) -> Result<Dinov2Config, ConvertError> {
    let size = json
        .get("img_size")
        .and_then(|v| v.as_u64())
        .ok_or_else(|| config_error(path, "field `img_size`: missing; expected an integer"))?;
    Ok(Dinov2Config {
        image_size: size as usize,
        ..Dinov2Config::vitl14_reg4_224()
    })
}

impl Imported {
    pub fn num_params(&self) -> usize {
        match self {
            Imported::PaliGemma(m) => m.num_params(),
            Imported::Pi05(m) => m.num_params(),
            Imported::Dinov2(m) => m.num_params(),
            Imported::Gemma(m) => m.num_params(),
            Imported::Siglip(m) => m.num_params(),
        }
    }

    /// Writes the parameters under their ST-π paths (`scope` + module path).
    pub fn save(&self, layout: Layout, path: &Path) -> Result<(), ModelError> {
        let metadata = Some(
            [
                ("format".to_string(), "stpi".to_string()),
                ("imported_from".to_string(), layout.name().to_string()),
                ("prefix".to_string(), scope(layout).to_string()),
            ]
            .into(),
        );
        self.write(Layout::Native, scope(layout), path, metadata)
            .map(|_| ())
    }

    /// Writes the weights under `layout`'s published names (`layout` is the one imported from,
    /// or one whose parameters the model holds).
    pub fn publish(&self, layout: Layout, path: &Path) -> Result<PublishReport, ModelError> {
        let metadata = Some([("format".to_string(), "pt".to_string())].into());
        self.write(layout, scope(layout), path, metadata)
    }

    /// The parameters under `scope`, written with `names`' keys (`native`: the paths themselves).
    fn write(
        &self,
        names: Layout,
        scope: &str,
        path: &Path,
        metadata: Option<HashMap<String, String>>,
    ) -> Result<PublishReport, ModelError> {
        match self {
            Imported::PaliGemma(m) => save_published(m.as_ref(), names, scope, path, metadata),
            Imported::Pi05(m) => save_published(m.as_ref(), names, scope, path, metadata),
            Imported::Dinov2(m) => save_published(m.as_ref(), names, scope, path, metadata),
            Imported::Gemma(m) => save_published(m.as_ref(), names, scope, path, metadata),
            Imported::Siglip(m) => save_published(m.as_ref(), names, scope, path, metadata),
        }
    }

    /// One forward pass on synthetic inputs: (description of outputs, milliseconds).
    pub fn smoke_forward(&self, device: &Device) -> (String, f64) {
        let start = Instant::now();
        let batch = 1;
        let pixels = |size: usize| {
            Tensor::<4>::random(
                [batch, 3, size, size],
                Distribution::Uniform(-1.0, 1.0),
                device,
            )
        };
        let described = match self {
            Imported::Siglip(m) => format!(
                "last_hidden_state {:?}",
                m.forward(pixels(m.config.image_size)).dims()
            ),
            Imported::Dinov2(m) => format!("last_hidden_state {:?}", m.forward(pixels(224)).dims()),
            Imported::Gemma(m) => {
                let ids = Tensor::<2, Int>::zeros([batch, 8], device);
                let positions = Tensor::<1, Int>::arange(0..8, device).unsqueeze::<2>();
                let logits = m.forward_lm(ids, causal_visibility(batch, 8, device), positions);
                format!("logits {:?}", logits.dims())
            }
            Imported::PaliGemma(m) => {
                let image = m.embed_images(pixels(m.vision.config.image_size));
                let text = m.llm.embed(Tensor::<2, Int>::zeros([batch, 4], device));
                let x = Tensor::cat(vec![image, text], 1);
                let seq = x.dims()[1];
                let positions = Tensor::<1, Int>::arange(0..seq as i64, device).unsqueeze::<2>();
                let hidden = m.llm.forward_embeddings(
                    x,
                    causal_visibility(batch, seq, device),
                    positions,
                    None,
                );
                format!("logits {:?}", m.llm.logits(hidden).dims())
            }
            Imported::Pi05(m) => pi05_forward(m, pixels(m.vision.config.image_size), device),
        };
        (described, start.elapsed().as_secs_f64() * 1e3)
    }
}

/// π0.5's forward on one image, a 4-token prompt and a noisy 4-step chunk: the VLM prefix and
/// the action expert attending jointly, as its loss runs them.
fn pi05_forward(m: &Pi05, pixels: Tensor<4>, device: &Device) -> String {
    let (horizon, text_len) = (4, 4);
    let batch = pixels.dims()[0];
    let prefix = m.embed_prefix(&Pi05Observation {
        images: vec![pixels],
        image_masks: vec![vec![true; batch]],
        tokens: Tensor::<2, Int>::zeros([batch, text_len], device),
        token_mask: vec![true; batch * text_len],
    });
    let action_dim = m.action_io.action_in_proj.weight.dims()[0];
    let noisy = Tensor::<3>::random(
        [batch, horizon, action_dim],
        Distribution::Normal(0.0, 1.0),
        device,
    );
    let velocity = m.velocity(&prefix, noisy, &vec![0.5; batch]);
    format!(
        "prefix {:?}, action velocity {:?}",
        prefix.tokens.dims(),
        velocity.dims()
    )
}
