//! Joint two-expert attention, π0's "mixture of weights": one layer stack whose tokens are split
//! between experts (the VLM's Gemma for the prefix, the action expert for the suffix). Each token
//! goes through its own expert's norms, projections and MLP, but attention runs once over all
//! tokens under one mask. A forward returns every layer's keys/values so that a prefix computed
//! once can serve any number of later suffix-only forwards (the inference cache, SPEC §3.7).

use burn::tensor::{Bool, Int, Tensor};

use crate::attention::grouped_attention;
use crate::error::ModelError;
use crate::gemma::{Gemma, GemmaConfig};
use crate::rope::rope_tables;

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
        .map(|e| rope_tables(e.positions.clone(), lead.head_dim, e.decoder.config.rope_theta))
        .collect();
    let lens: Vec<usize> = experts.iter().map(|e| e.x.dims()[1]).collect();
    let mut xs: Vec<Tensor<3>> = experts.iter().map(|e| e.x.clone()).collect();
    let mut cache = Vec::with_capacity(lead.depth);

    for layer in 0..lead.depth {
        let projected: Vec<_> = experts
            .iter()
            .zip(&xs)
            .zip(&ropes)
            .map(|((e, x), rope)| {
                e.decoder.layers[layer].project(x.clone(), e.cond.as_ref(), rope, &e.decoder.config)
            })
            .collect();
        let cat = |parts: Vec<Tensor<4>>| Tensor::cat(parts, 2);
        let q = cat(projected.iter().map(|p| p.q.clone()).collect());
        let k = cat(projected.iter().map(|p| p.k.clone()).collect());
        let v = cat(projected.iter().map(|p| p.v.clone()).collect());
        let (k_all, v_all) = match past {
            Some(past) => {
                let LayerKv { k: pk, v: pv } = past.layers[layer].clone();
                (Tensor::cat(vec![pk, k.clone()], 2), Tensor::cat(vec![pv, v.clone()], 2))
            }
            None => (k.clone(), v.clone()),
        };
        cache.push(LayerKv { k, v });
        let attended = grouped_attention(q, k_all, v_all, visible.clone());

        let mut start = 0;
        for (i, (e, p)) in experts.iter().zip(projected).enumerate() {
            let own = attended.clone().narrow(2, start, lens[i]);
            start += lens[i];
            xs[i] = e.decoder.layers[layer].finish(xs[i].clone(), own, p.gate, e.cond.as_ref());
        }
    }

    let hidden = experts
        .iter()
        .zip(xs)
        .map(|(e, x)| e.decoder.norm.forward(x, e.cond.as_ref()).0)
        .collect();
    JointOutput {
        hidden,
        cache: KvCache { layers: cache },
    }
}
