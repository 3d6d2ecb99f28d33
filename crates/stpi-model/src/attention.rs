//! Scaled dot-product attention: grouped key/value heads under an explicit boolean mask for the
//! decoders, and unmasked multi-head self-attention for the vision towers.
//!
//! Burn's `attention` op fills masked scores with −∞, so a query row with no visible key (a
//! padding token) becomes NaN and poisons every gradient through `0 · NaN`. Here masked scores
//! get the most negative finite f32 instead, as openpi and HF do: such a row degrades to a
//! uniform average that the losses then ignore.

use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use stpi_kernels::{attention, masked_softmax, matmul};

/// Attention of `q` over `k`/`v` where several query heads share one key/value head.
///
/// q: [batch, heads, q_len, head_dim]; k, v: [batch, kv_heads, k_len, head_dim];
/// visible: [batch, q_len, k_len], `true` where the query may attend the key.
/// Returns [batch, heads, q_len, head_dim].
pub fn grouped_attention(
    q: Tensor<4>,
    k: Tensor<4>,
    v: Tensor<4>,
    visible: Tensor<3, Bool>,
) -> Tensor<4> {
    let [batch, heads, q_len, head_dim] = q.dims();
    let kv_heads = k.dims()[1];
    let groups = heads / kv_heads;
    let scale = (head_dim as f64).powf(-0.5);
    // Query heads h·groups … h·groups + groups − 1 share kv head h (HF `repeat_kv` order), so the
    // groups fold into the query axis and one matmul serves them without copying keys.
    let q = q.reshape([batch, kv_heads, groups * q_len, head_dim]);
    let scores = matmul(q, k.swap_dims(2, 3)); // [b, kv, groups·q, k]
    let probs = masked_softmax(scores, visible, scale);
    matmul(probs, v) // [b, kv, groups·q, d]
        .reshape([batch, heads, q_len, head_dim])
}

/// Plain causal visibility: query i sees keys 0..=i. Returns [batch, seq, seq].
pub fn causal_visibility(batch: usize, seq: usize, device: &Device) -> Tensor<3, Bool> {
    let rows = Tensor::<1, Int>::arange(0..seq as i64, device).reshape([seq, 1]);
    let cols = Tensor::<1, Int>::arange(0..seq as i64, device).reshape([1, seq]);
    cols.lower_equal(rows)
        .unsqueeze::<3>()
        .expand([batch, seq, seq])
}

/// Prefix-LM visibility (PaliGemma, π0.5): prefix tokens see every prefix token; any other token
/// sees the prefix and the tokens up to itself.
///
/// is_prefix: [batch · seq] flags, row-major. Returns [batch, seq, seq].
pub fn prefix_lm_visibility(
    is_prefix: &[bool],
    batch: usize,
    seq: usize,
    device: &Device,
) -> Tensor<3, Bool> {
    assert_eq!(is_prefix.len(), batch * seq, "one prefix flag per token");
    let mut visible = Vec::with_capacity(batch * seq * seq);
    for flags in is_prefix.chunks(seq) {
        for q in 0..seq {
            visible.extend((0..seq).map(|k| k <= q || (flags[q] && flags[k])));
        }
    }
    Tensor::from_data(TensorData::new(visible, [batch, seq, seq]), device)
}

/// Multi-head self-attention over all tokens (no mask), scores scaled by head_dim^−½, as both
/// HF SigLIP and DINOv2 compute it.
///
/// q, k, v: [batch, seq, heads · head_dim] → [batch, seq, heads · head_dim]
pub(crate) fn self_attention(q: Tensor<3>, k: Tensor<3>, v: Tensor<3>, heads: usize) -> Tensor<3> {
    let [batch, seq, width] = q.dims();
    let head_dim = width / heads;
    let scale = (head_dim as f64).powf(-0.5);
    let split = |t: Tensor<3>| t.reshape([batch, seq, heads, head_dim]).swap_dims(1, 2); // [b, h, s, d]
    attention(split(q), split(k), split(v), scale)
        .swap_dims(1, 2) // [b, s, h, d]
        .reshape([batch, seq, width])
}
