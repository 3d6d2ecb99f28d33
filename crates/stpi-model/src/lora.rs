//! LoRA on the VLM (SPEC §3.1 `llm_lora`): low-rank adapters on the attention and MLP
//! projections of every `llm` layer, trained in stages 2 and 3 while the Gemma weights stay
//! frozen.
//!
//! The adapters are Burn's own [`LoraAdapter`]s, so no layer code changes: an adapted `Linear`
//! computes with `W + (alpha / rank) · A·B`, the module visitor and mapper see the frozen base
//! at `llm.layers.N.<proj>.weight` and the factors at `….weight.lora.a` ([in, rank]) and
//! `….weight.lora.b` ([rank, out]), and [`groups::Group::of`](crate::groups::Group::of) puts the
//! factors in `llm_lora` and the base in `llm`. A checkpoint of an adapted model holds the base
//! and both factors (see [`crate::import::export`]) but not `alpha`: the [`LoraConfig`] travels
//! with the run's config, and importing such a checkpoint needs a model adapted with the same
//! one.

use burn::module::{
    Lora, LoraAdapter, Module, ModuleVisitor, Param, Reparameterization, Reparameterizer,
};
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use crate::error::ModelError;
use crate::gemma::GemmaConfig;
use crate::stpi::StPi;

/// The adapted projections of a Gemma layer: attention, then MLP.
pub const PROJECTIONS: [&str; 7] = [
    "q_proj",
    "k_proj",
    "v_proj",
    "o_proj",
    "gate_proj",
    "up_proj",
    "down_proj",
];

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoraConfig {
    /// Rank of the update A·B.
    pub rank: usize,
    /// The update is scaled by `alpha / rank`.
    pub alpha: f64,
}

impl Default for LoraConfig {
    /// SPEC §3.1: rank 16, alpha 16.
    fn default() -> Self {
        Self {
            rank: 16,
            alpha: 16.0,
        }
    }
}

impl LoraConfig {
    /// Adapter parameters on `llm`, from its sizes alone (what [`apply_lora`] adds, without
    /// building it): rank · (in + out) per projection, seven per layer.
    pub fn parameters(&self, llm: &GemmaConfig) -> usize {
        let (d, q, kv, mlp) = (
            llm.width,
            llm.heads * llm.head_dim,
            llm.kv_heads * llm.head_dim,
            llm.mlp_width,
        );
        let per_layer = [d + q, d + kv, d + kv, q + d, d + mlp, d + mlp, mlp + d];
        llm.depth * self.rank * per_layer.iter().sum::<usize>()
    }

    /// Rejects a rank or scale the adapters cannot use, naming the field.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |field: &str, message: &str| {
            Err(ModelError::Config {
                field: field.to_string(),
                message: message.to_string(),
            })
        };
        if self.rank == 0 {
            return bad("lora.rank", "must be at least 1");
        }
        if !(self.alpha.is_finite() && self.alpha > 0.0) {
            return bad("lora.alpha", "must be a finite number above 0");
        }
        Ok(())
    }
}

/// Attaches adapters (A random, B = 0, so the output is unchanged) to the seven projection
/// weights of every `llm` layer and to nothing else: not the embedding table, not the expert,
/// not the encoders. The adapted base weights are frozen and the new factors trainable; every
/// other parameter keeps its trainability. Callers then choose what trains with
/// [`groups::set_trainable`](crate::groups::set_trainable) (`llm_lora` for the factors).
///
/// Fails on an invalid config and on a model whose VLM already carries adapters (Burn does not
/// nest them: [`merge_lora`] first).
pub fn apply_lora(mut model: StPi, config: &LoraConfig) -> Result<StPi, ModelError> {
    config.validate()?;
    if has_lora(&model.llm) {
        return Err(ModelError::Config {
            field: "lora".to_string(),
            message: "the VLM already carries LoRA adapters; merge them before adding new ones"
                .to_string(),
        });
    }
    // `Module::apply_lora` freezes every float parameter it passes, adapted or not, and Burn
    // offers no public way to read back a parameter's configured trainability on a backend
    // without autodiff (nor without allocating a lazy one) to restore it afterwards. So the
    // built-in `Lora` sees the projection weights only, and nothing else is touched.
    let lora = Lora::new(config.rank, config.alpha);
    model.llm = model.llm.apply_reparameterization(ProjectionsOnly { lora });
    Ok(model)
}

/// Folds every adapter into its base weight (`W + (alpha / rank) · A·B`, as one plain
/// parameter again), for export to other tools and for starting a stage that adds fresh
/// adapters. The merged weights keep their base's id and stay frozen like it; the factors are
/// gone.
pub fn merge_lora(model: StPi) -> StPi {
    model.materialize()
}

/// Whether any parameter of `module` carries a LoRA adapter.
pub fn has_lora<M: Module>(module: &M) -> bool {
    let mut finder = Finder { found: false };
    module.visit(&mut finder);
    finder.found
}

/// The `Gemma`-relative path of an adapted weight: `layers.N.self_attn.q_proj.weight`, ….
fn is_projection_weight(path: &str) -> bool {
    let parts: Vec<&str> = path.split('.').collect();
    let (index, block, proj) = match parts.as_slice() {
        ["layers", index, block, proj, "weight"] => (index, *block, proj),
        _ => return false,
    };
    let projections = match block {
        "self_attn" => &PROJECTIONS[..4],
        "mlp" => &PROJECTIONS[4..],
        _ => return false,
    };
    index.parse::<usize>().is_ok() && projections.contains(proj)
}

struct ProjectionsOnly {
    lora: Lora,
}

impl Reparameterizer for ProjectionsOnly {
    type Reparam = LoraAdapter;

    fn reparameterize<const D: usize>(
        &mut self,
        path: &str,
        param: Param<Tensor<D>>,
    ) -> (Param<Tensor<D>>, Option<LoraAdapter>) {
        if is_projection_weight(path) {
            self.lora.reparameterize(path, param)
        } else {
            (param, None)
        }
    }
}

struct Finder {
    found: bool,
}

impl ModuleVisitor for Finder {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.found |= container_type == "Reparameterization" && name == LoraAdapter::NAME;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_seven_projection_weights_of_a_layer_are_adapted() {
        for proj in &PROJECTIONS[..4] {
            assert!(is_projection_weight(&format!(
                "layers.12.self_attn.{proj}.weight"
            )));
        }
        for proj in &PROJECTIONS[4..] {
            assert!(is_projection_weight(&format!("layers.0.mlp.{proj}.weight")));
        }
        for path in [
            "embed_tokens.weight",
            "layers.0.mlp.q_proj.weight",
            "layers.0.self_attn.gate_proj.weight",
            "layers.x.self_attn.q_proj.weight",
            "layers.0.self_attn.q_proj.bias",
            "layers.0.input_layernorm.weight",
            "norm.weight",
        ] {
            assert!(!is_projection_weight(path), "{path}");
        }
    }

    #[test]
    fn invalid_configs_name_their_field() {
        let field = |c: LoraConfig| match c.validate() {
            Err(ModelError::Config { field, .. }) => field,
            other => panic!("expected a config error, got {other:?}"),
        };
        assert_eq!(
            field(LoraConfig {
                rank: 0,
                alpha: 1.0
            }),
            "lora.rank"
        );
        for alpha in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(field(LoraConfig { rank: 4, alpha }), "lora.alpha");
        }
        assert!(LoraConfig::default().validate().is_ok());
    }
}
