//! Joint two-expert attention, π0's "mixture of weights": one layer stack whose tokens are split
//! between experts (the VLM's Gemma for the prefix, the action expert for the suffix). Each token
//! goes through its own expert's norms, projections and MLP, but attention runs once over all
//! tokens under one mask. A forward returns every layer's keys/values so that a prefix computed
//! once can serve any number of later suffix-only forwards (the inference cache, SPEC §3.7).

use burn::tensor::{Bool, Int, Tensor};

use crate::attention::grouped_attention;
use crate::error::ModelError;
use crate::gemma::{Gemma, GemmaConfig, GemmaLayer};
use crate::recompute::{self, Value};
use crate::rope::{RopeTables, rope_tables};

/// One expert's share of a joint forward.
pub struct ExpertTokens<'a> {
    pub decoder: &'a Gemma,
    /// [batch, seq, width of this expert]
    pub x: Tensor<3>,
    /// RoPE positions, [batch, seq]
    pub positions: Tensor<2, Int>,
    /// adaRMS conditioning, [batch, cond_width]; required when the decoder's norms are adaptive.
    pub cond: Option<Tensor<2>>,
}

/// Rotated keys and values of one layer, [batch, kv_heads, seq, head_dim] each.
#[derive(Clone, Debug)]
pub struct LayerKv {
    pub k: Tensor<4>,
    pub v: Tensor<4>,
}

/// Keys/values of every layer for the tokens of one forward.
#[derive(Clone, Debug)]
pub struct KvCache {
    pub layers: Vec<LayerKv>,
}

impl KvCache {
    /// Number of cached tokens.
    pub fn len(&self) -> usize {
        self.layers.first().map_or(0, |l| l.k.dims()[2])
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

pub struct JointOutput {
    /// Final-normed hidden states per expert, in the order given, [batch, seq, width] each.
    pub hidden: Vec<Tensor<3>>,
    /// This forward's own keys/values (not including `past`).
    pub cache: KvCache,
}

/// Experts can share attention only if their attention geometry agrees.
pub fn check_compatible(a: &GemmaConfig, b: &GemmaConfig) -> Result<(), ModelError> {
    let pairs = [
        ("depth", a.depth, b.depth),
        ("heads", a.heads, b.heads),
        ("kv_heads", a.kv_heads, b.kv_heads),
        ("head_dim", a.head_dim, b.head_dim),
    ];
    for (field, x, y) in pairs {
        if x != y {
            return Err(ModelError::Config {
                field: format!("expert.{field}"),
                message: format!("must equal the VLM's {field} ({x}) for joint attention, got {y}"),
            });
        }
    }
    Ok(())
}

/// Runs the experts' tokens jointly through every layer.
///
/// The joint sequence is the experts' tokens concatenated in the order given; keys are `past`
/// (if any) followed by that sequence. visible: [batch, q_total, past_len + q_total], `true`
/// where a query may attend a key.
pub fn joint_forward(
    experts: Vec<ExpertTokens<'_>>,
    visible: Tensor<3, Bool>,
    past: Option<&KvCache>,
) -> JointOutput {
    let lead = &experts[0].decoder.config;
    for e in &experts {
        assert!(
            check_compatible(lead, &e.decoder.config).is_ok(),
            "joint_forward: experts disagree on attention geometry (check_compatible at build time)"
        );
        assert!(
            e.cond.is_some() || e.decoder.config.adarms_cond_width.is_none(),
            "joint_forward: an adaptive expert needs its conditioning vector"
        );
    }
    let ropes: Vec<_> = experts
        .iter()
        .map(|e| {
            rope_tables(
                e.positions.clone(),
                lead.head_dim,
                e.decoder.config.rope_theta,
            )
        })
        .collect();
    let configs: Vec<GemmaConfig> = experts.iter().map(|e| e.decoder.config.clone()).collect();
    let mut xs: Vec<Tensor<3>> = experts
        .iter()
        .map(|e| recompute::cut(Value::Rank3(e.x.clone())).rank3())
        .collect();
    // Every layer and the final norm read the same conditioning: cut once.
    let conds: Vec<Option<Tensor<2>>> = experts
        .iter()
        .map(|e| {
            e.cond
                .clone()
                .map(|c| recompute::cut(Value::Rank2(c)).rank2())
        })
        .collect();
    let mut cache = Vec::with_capacity(lead.depth);

    for layer in 0..lead.depth {
        let layers: Vec<GemmaLayer> = experts
            .iter()
            .map(|e| e.decoder.layers[layer].clone())
            .collect();
        let mut inputs: Vec<Value> = xs.drain(..).map(Value::Rank3).collect();
        inputs.extend(conds.iter().flatten().cloned().map(Value::Rank2));
        if let Some(past) = past {
            let LayerKv { k, v } = past.layers[layer].clone();
            inputs.extend([Value::Rank4(k), Value::Rank4(v)]);
        }
        let step = JointLayer {
            configs: configs.clone(),
            ropes: ropes.clone(),
            visible: visible.clone(),
            adaptive: conds.iter().map(Option::is_some).collect(),
            past: past.is_some(),
        };
        let mut outputs = recompute::segment(&layers, inputs, move |layers, inputs| {
            step.forward(layers, inputs)
        });
        let v = outputs.pop().expect("v").rank4();
        let k = outputs.pop().expect("k").rank4();
        cache.push(LayerKv { k, v });
        xs = outputs.into_iter().map(Value::rank3).collect();
    }

    let hidden = experts
        .iter()
        .zip(xs)
        .zip(&conds)
        .map(|((e, x), cond)| e.decoder.norm.forward(x, cond.as_ref()).0)
        .collect();
    JointOutput {
        hidden,
        cache: KvCache { layers: cache },
    }
}

/// One layer of [`joint_forward`], as a [`recompute::segment`]: what it reads besides its
/// inputs, all constant.
struct JointLayer {
    configs: Vec<GemmaConfig>,
    ropes: Vec<RopeTables>,
    visible: Tensor<3, Bool>,
    /// Which experts have a conditioning vector among the inputs.
    adaptive: Vec<bool>,
    past: bool,
}

impl JointLayer {
    /// inputs: each expert's hidden states, then the conditioning vectors of the adaptive
    /// ones, then the past keys and values when there are some. Returns each expert's new
    /// hidden states, then this layer's own keys and values.
    fn forward(&self, layers: &[GemmaLayer], inputs: Vec<Value>) -> Vec<Value> {
        let n = layers.len();
        let mut inputs = inputs.into_iter();
        let xs: Vec<Tensor<3>> = inputs.by_ref().take(n).map(Value::rank3).collect();
        let conds: Vec<Option<Tensor<2>>> = self
            .adaptive
            .iter()
            .map(|&a| a.then(|| inputs.next().expect("cond").rank2()))
            .collect();
        let past = self.past.then(|| {
            let k = inputs.next().expect("past k").rank4();
            let v = inputs.next().expect("past v").rank4();
            LayerKv { k, v }
        });
        let projected: Vec<_> = layers
            .iter()
            .zip(&xs)
            .zip(&self.ropes)
            .enumerate()
            .map(|(i, ((layer, x), rope))| {
                layer.project(x.clone(), conds[i].as_ref(), rope, &self.configs[i])
            })
            .collect();
        let cat = |parts: Vec<Tensor<4>>| Tensor::cat(parts, 2);
        let q = cat(projected.iter().map(|p| p.q.clone()).collect());
        let k = cat(projected.iter().map(|p| p.k.clone()).collect());
        let v = cat(projected.iter().map(|p| p.v.clone()).collect());
        let (k_all, v_all) = match past {
            Some(LayerKv { k: pk, v: pv }) => (
                Tensor::cat(vec![pk, k.clone()], 2),
                Tensor::cat(vec![pv, v.clone()], 2),
            ),
            None => (k.clone(), v.clone()),
        };
        let attended = grouped_attention(q, k_all, v_all, self.visible.clone());

        let mut start = 0;
        let mut outputs = Vec::with_capacity(n + 2);
        for (i, ((layer, x), p)) in layers.iter().zip(xs).zip(projected).enumerate() {
            let len = x.dims()[1];
            let own = attended.clone().narrow(2, start, len);
            start += len;
            outputs.push(Value::Rank3(layer.finish(
                x,
                own,
                p.gate,
                conds[i].as_ref(),
            )));
        }
        outputs.extend([Value::Rank4(k), Value::Rank4(v)]);
        outputs
    }
}

#[cfg(test)]
mod tests {
    use burn::module::Module;
    use burn::tensor::{Device, Distribution, Tensor};

    use super::*;
    use crate::attention::prefix_lm_visibility;
    use crate::synthetic::Noise;

    /// Random weights everywhere, so that zero-initialised adaRMS layers do not hide the expert.
    fn random() -> Noise {
        Noise {
            std: 0.2,
            replace: true,
        }
    }

    struct Setup {
        vlm: Gemma,
        expert: Gemma,
        prefix: Tensor<3>,
        suffix: Tensor<3>,
        cond: Tensor<2>,
    }

    const BATCH: usize = 2;
    const PREFIX: usize = 5;
    const SUFFIX: usize = 3;

    fn setup(device: &Device) -> Setup {
        let vlm = GemmaConfig::tiny().init(device).map(&mut random());
        let expert = GemmaConfig::tiny_expert().init(device).map(&mut random());
        let normal = Distribution::Normal(0.0, 1.0);
        Setup {
            prefix: Tensor::random([BATCH, PREFIX, vlm.config.width], normal, device),
            suffix: Tensor::random([BATCH, SUFFIX, expert.config.width], normal, device),
            cond: Tensor::random(
                [BATCH, expert.config.adarms_cond_width.unwrap()],
                normal,
                device,
            ),
            vlm,
            expert,
        }
    }

    fn positions(from: usize, len: usize, device: &Device) -> Tensor<2, Int> {
        Tensor::<1, Int>::arange(from as i64..(from + len) as i64, device)
            .unsqueeze::<2>()
            .expand([BATCH, len])
    }

    fn joint(s: &Setup, suffix: Tensor<3>, device: &Device) -> JointOutput {
        let is_prefix: Vec<bool> = (0..BATCH)
            .flat_map(|_| (0..PREFIX + SUFFIX).map(|i| i < PREFIX))
            .collect();
        let visible = prefix_lm_visibility(&is_prefix, BATCH, PREFIX + SUFFIX, device);
        joint_forward(
            vec![
                ExpertTokens {
                    decoder: &s.vlm,
                    x: s.prefix.clone(),
                    positions: positions(0, PREFIX, device),
                    cond: None,
                },
                ExpertTokens {
                    decoder: &s.expert,
                    x: suffix,
                    positions: positions(PREFIX, SUFFIX, device),
                    cond: Some(s.cond.clone()),
                },
            ],
            visible,
            None,
        )
    }

    /// Suffix query q (joint index PREFIX + q) sees the cached prefix and suffix keys ≤ q,
    /// exactly its row of the joint prefix-LM mask. Returns [batch, SUFFIX, PREFIX + SUFFIX].
    fn suffix_after_cache(device: &Device) -> Tensor<3, Bool> {
        let rows: Vec<bool> = (0..BATCH)
            .flat_map(|_| {
                (0..SUFFIX).flat_map(|q| (0..PREFIX + SUFFIX).map(move |k| k <= PREFIX + q))
            })
            .collect();
        Tensor::from_data(
            burn::tensor::TensorData::new(rows, [BATCH, SUFFIX, PREFIX + SUFFIX]),
            device,
        )
    }

    fn max_abs_diff(a: Tensor<3>, b: Tensor<3>) -> f32 {
        (a - b).abs().max().into_scalar()
    }

    #[test]
    fn cached_prefix_then_suffix_equals_the_joint_forward() {
        let device = Device::default();
        let s = setup(&device);
        let together = joint(&s, s.suffix.clone(), &device);

        let prefix_only = joint_forward(
            vec![ExpertTokens {
                decoder: &s.vlm,
                x: s.prefix.clone(),
                positions: positions(0, PREFIX, &device),
                cond: None,
            }],
            prefix_lm_visibility(&[true; BATCH * PREFIX], BATCH, PREFIX, &device),
            None,
        );
        assert_eq!(prefix_only.cache.len(), PREFIX);
        let suffix_only = joint_forward(
            vec![ExpertTokens {
                decoder: &s.expert,
                x: s.suffix.clone(),
                positions: positions(PREFIX, SUFFIX, &device),
                cond: Some(s.cond.clone()),
            }],
            suffix_after_cache(&device),
            Some(&prefix_only.cache),
        );
        let prefix_err = max_abs_diff(prefix_only.hidden[0].clone(), together.hidden[0].clone());
        let suffix_err = max_abs_diff(suffix_only.hidden[0].clone(), together.hidden[1].clone());
        assert!(
            prefix_err < 1e-5 && suffix_err < 1e-5,
            "prefix {prefix_err}, suffix {suffix_err}"
        );
    }

    #[test]
    fn the_prefix_never_sees_the_suffix() {
        let device = Device::default();
        let s = setup(&device);
        let a = joint(&s, s.suffix.clone(), &device);
        let b = joint(&s, s.suffix.clone() * 3.0 + 1.0, &device);
        assert_eq!(
            a.hidden[0].to_data(),
            b.hidden[0].to_data(),
            "prefix must be bit-identical"
        );
        assert!(max_abs_diff(a.hidden[1].clone(), b.hidden[1].clone()) > 1e-3);
    }

    #[test]
    fn an_untrained_adaptive_expert_is_the_identity_before_its_final_norm() {
        // Zero-initialised adaRMS gates close every residual branch: each layer returns its
        // input, and the final norm (scale 0, shift 0) is a plain RMS normalisation.
        let device = Device::default();
        let s = setup(&device);
        let expert = GemmaConfig::tiny_expert().init(&device);
        let out = expert.forward_embeddings(
            s.suffix.clone(),
            prefix_lm_visibility(&[true; BATCH * SUFFIX], BATCH, SUFFIX, &device),
            positions(0, SUFFIX, &device),
            Some(s.cond.clone()),
        );
        let rms = (s.suffix.clone().square().mean_dim(2) + 1e-6).sqrt();
        assert!(max_abs_diff(out, s.suffix / rms) < 1e-5);
    }
}
