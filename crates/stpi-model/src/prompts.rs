//! The ST-VLM's token layout, attention mask and RoPE positions (SPEC §3.5), and the learnable
//! action-prompt queries.
//!
//! Order: `[f_4D tokens][instruction tokens][prompt block 1 … K][caption 1 … K]`, prompt block
//! k = `[s_k,1 … s_k,M, x_k, τ_k]`. Every sample of a batch has the same slots (padding makes them
//! equal), so where a token sits is the same for the whole batch; only which slots are valid and
//! therefore the masks and positions differ per sample.

use burn::module::{Module, Param};
use burn::tensor::{Bool, Device, Distribution, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

/// Which earlier/later prompt blocks a prompt block may attend (the paper's mask ablation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PromptMask {
    /// Block k sees blocks j < k: a plan is built sub-task by sub-task.
    #[default]
    Causal,
    /// Block k sees every other block.
    Bidirectional,
    /// Blocks see no other block.
    None,
}

impl PromptMask {
    /// Whether block `k` may attend block `j` (j ≠ k): the SPEC's Inter(k).
    pub fn inter(self, k: usize, j: usize) -> bool {
        match self {
            PromptMask::Causal => j < k,
            PromptMask::Bidirectional => j != k,
            PromptMask::None => false,
        }
    }
}

/// The slots of one ST-VLM sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SequenceLayout {
    /// f_4D tokens (all frames and views).
    pub observation: usize,
    /// Instruction token slots (`max_text_tokens`).
    pub instruction: usize,
    /// Prompts K.
    pub prompts: usize,
    /// Semantic queries per prompt M.
    pub semantic: usize,
    /// Caption token slots per prompt, EOS included.
    pub caption: usize,
}

/// What a slot holds, for the mask rules.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Slot {
    Observation(usize),
    Instruction(usize),
    Semantic { prompt: usize, query: usize },
    Spatial(usize),
    Temporal(usize),
    Caption { prompt: usize, token: usize },
}

impl SequenceLayout {
    pub fn prefix_len(&self) -> usize {
        self.observation + self.instruction
    }

    fn block_len(&self) -> usize {
        self.semantic + 2
    }

    pub fn len(&self) -> usize {
        self.prefix_len() + self.prompts * (self.block_len() + self.caption)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Index of s_k,m.
    pub fn semantic_index(&self, prompt: usize, query: usize) -> usize {
        self.prefix_len() + prompt * self.block_len() + query
    }

    /// Index of x_k.
    pub fn spatial_index(&self, prompt: usize) -> usize {
        self.semantic_index(prompt, self.semantic)
    }

    /// Index of τ_k.
    pub fn temporal_index(&self, prompt: usize) -> usize {
        self.spatial_index(prompt) + 1
    }

    /// Index of caption k's token i.
    pub fn caption_index(&self, prompt: usize, token: usize) -> usize {
        self.prefix_len() + self.prompts * self.block_len() + prompt * self.caption + token
    }

    pub fn slot(&self, index: usize) -> Slot {
        let prefix = self.prefix_len();
        let blocks = self.prompts * self.block_len();
        if index < self.observation {
            Slot::Observation(index)
        } else if index < prefix {
            Slot::Instruction(index - self.observation)
        } else if index < prefix + blocks {
            let (prompt, offset) = (
                (index - prefix) / self.block_len(),
                (index - prefix) % self.block_len(),
            );
            match offset {
                o if o < self.semantic => Slot::Semantic { prompt, query: o },
                o if o == self.semantic => Slot::Spatial(prompt),
                _ => Slot::Temporal(prompt),
            }
        } else {
            let rest = index - prefix - blocks;
            Slot::Caption {
                prompt: rest / self.caption,
                token: rest % self.caption,
            }
        }
    }

    /// Whether a query in slot `q` may attend a key in slot `k` under SPEC §3.5's table,
    /// ignoring padding.
    pub fn allows(&self, mode: PromptMask, q: Slot, k: Slot) -> bool {
        let in_prefix = |s: Slot| matches!(s, Slot::Observation(_) | Slot::Instruction(_));
        let block_of = |s: Slot| match s {
            Slot::Semantic { prompt, .. } | Slot::Spatial(prompt) | Slot::Temporal(prompt) => {
                Some(prompt)
            }
            _ => None,
        };
        let semantic_of =
            |s: Slot, p: usize| matches!(s, Slot::Semantic { prompt, .. } if prompt == p);
        if in_prefix(q) {
            return in_prefix(k);
        }
        if in_prefix(k) {
            return true;
        }
        let prompt = match q {
            Slot::Semantic { prompt, .. } | Slot::Spatial(prompt) | Slot::Temporal(prompt) => {
                prompt
            }
            Slot::Caption { prompt, .. } => prompt,
            _ => unreachable!("prefix queries handled above"),
        };
        if semantic_of(k, prompt) {
            return true;
        }
        if let Some(j) = block_of(k)
            && j != prompt
        {
            return mode.inter(prompt, j);
        }
        match (q, k) {
            (Slot::Spatial(a), Slot::Spatial(b)) | (Slot::Temporal(a), Slot::Temporal(b)) => a == b,
            (
                Slot::Caption {
                    prompt: a,
                    token: i,
                },
                Slot::Caption {
                    prompt: b,
                    token: j,
                },
            ) => a == b && j <= i,
            _ => false,
        }
    }
}

/// The per-sample validity of a batch's slots.
///
/// prefix_valid: [batch · prefix_len] (observation + instruction padding);
/// caption_valid: [batch · prompts · caption] (a caption's tokens up to and including EOS).
pub struct Validity<'a> {
    pub prefix_valid: &'a [bool],
    pub caption_valid: &'a [bool],
}

/// The attention mask and positions of one batch.
pub struct Attention {
    /// [batch, len, len], `true` where the query may attend the key.
    pub visible: Tensor<3, Bool>,
    /// [batch, len]
    pub positions: Tensor<2, Int>,
    /// Host copy of the positions, [batch · len], for placing the action suffix after them.
    pub host_positions: Vec<i64>,
}

impl SequenceLayout {
    /// Per-slot validity of sample `b`: prompt slots always exist (the model always plans K
    /// prompts; absent sub-tasks are masked in the losses, not in attention).
    fn valid(&self, validity: &Validity<'_>, b: usize, index: usize) -> bool {
        match self.slot(index) {
            Slot::Observation(_) | Slot::Instruction(_) => {
                validity.prefix_valid[b * self.prefix_len() + index]
            }
            Slot::Caption { prompt, token } => {
                validity.caption_valid[(b * self.prompts + prompt) * self.caption + token]
            }
            _ => true,
        }
    }

    /// SPEC §3.5's positions: valid prefix tokens count from 0; block k continues after block
    /// k − 1; x_k and τ_k share the position after s_k,M; caption k token i sits at
    /// pos(s_k,M) + 1 + i. Padding takes its predecessor's position (it is never attended).
    fn positions(&self, validity: &Validity<'_>, b: usize) -> Vec<i64> {
        let mut positions = vec![0i64; self.len()];
        let mut next = 0i64;
        for (i, slot) in positions.iter_mut().enumerate().take(self.prefix_len()) {
            *slot = (next - 1).max(0);
            if self.valid(validity, b, i) {
                *slot = next;
                next += 1;
            }
        }
        for k in 0..self.prompts {
            let start = next + (k * (self.semantic + 1)) as i64;
            for m in 0..self.semantic {
                positions[self.semantic_index(k, m)] = start + m as i64;
            }
            let after_semantic = start + self.semantic as i64;
            positions[self.spatial_index(k)] = after_semantic;
            positions[self.temporal_index(k)] = after_semantic;
            for i in 0..self.caption {
                positions[self.caption_index(k, i)] = after_semantic + i as i64;
            }
        }
        positions
    }

    /// The mask and positions for a batch under `mode`. A padding query sees only itself, so
    /// its row stays well defined without ever being attended.
    pub fn attention(
        &self,
        mode: PromptMask,
        validity: &Validity<'_>,
        batch: usize,
        device: &Device,
    ) -> Attention {
        let len = self.len();
        let slots: Vec<Slot> = (0..len).map(|i| self.slot(i)).collect();
        let rule: Vec<bool> = slots
            .iter()
            .flat_map(|&q| slots.iter().map(move |&k| (q, k)))
            .map(|(q, k)| self.allows(mode, q, k))
            .collect();
        let mut visible = Vec::with_capacity(batch * len * len);
        let mut positions = Vec::with_capacity(batch * len);
        for b in 0..batch {
            let valid: Vec<bool> = (0..len).map(|i| self.valid(validity, b, i)).collect();
            for q in 0..len {
                visible.extend((0..len).map(|k| {
                    if valid[q] {
                        valid[k] && rule[q * len + k]
                    } else {
                        q == k
                    }
                }));
            }
            positions.extend(self.positions(validity, b));
        }
        Attention {
            visible: Tensor::from_data(TensorData::new(visible, [batch, len, len]), device),
            positions: Tensor::from_data(TensorData::new(positions.clone(), [batch, len]), device),
            host_positions: positions,
        }
    }
}

/// The learnable action-prompt queries (SPEC §3.1 `prompts.*`).
#[derive(Module, Debug)]
pub struct Prompts {
    /// [K, M, D]
    pub semantic: Param<Tensor<3>>,
    /// [K, D]
    pub spatial: Param<Tensor<2>>,
    /// [K, D]
    pub temporal: Param<Tensor<2>>,
}

impl Prompts {
    /// Queries start small and distinct, like fresh token embeddings (std 0.02).
    pub fn new(prompts: usize, semantic: usize, width: usize, device: &Device) -> Self {
        let init = Distribution::Normal(0.0, 0.02);
        Self {
            semantic: Param::from_tensor(Tensor::random([prompts, semantic, width], init, device)),
            spatial: Param::from_tensor(Tensor::random([prompts, width], init, device)),
            temporal: Param::from_tensor(Tensor::random([prompts, width], init, device)),
        }
    }

    /// The K prompt blocks in sequence order, the same for every sample.
    ///
    /// Returns [batch, K · (M + 2), D].
    pub fn blocks(&self, batch: usize) -> Tensor<3> {
        let [prompts, semantic, width] = self.semantic.dims();
        let blocks = Tensor::cat(
            vec![
                self.semantic.val(),
                self.spatial.val().unsqueeze_dim::<3>(1),
                self.temporal.val().unsqueeze_dim::<3>(1),
            ],
            1,
        ); // [K, M + 2, D]
        blocks
            .reshape([1, prompts * (semantic + 2), width])
            .expand([batch, prompts * (semantic + 2), width])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAYOUT: SequenceLayout = SequenceLayout {
        observation: 2,
        instruction: 2,
        prompts: 3,
        semantic: 2,
        caption: 2,
    };

    /// The SPEC §3.5 table written out by hand for K = 3, M = 2, two prefix tokens of each kind
    /// and two caption tokens, one row per query, under `causal`. Columns: o o i i | s s x t (k=1)
    /// | s s x t (k=2) | s s x t (k=3) | c c (k=1) | c c (k=2) | c c (k=3).
    const CAUSAL: [&str; 22] = [
        "1111 0000 0000 0000 00 00 00", // o
        "1111 0000 0000 0000 00 00 00", // o
        "1111 0000 0000 0000 00 00 00", // i
        "1111 0000 0000 0000 00 00 00", // i
        "1111 1100 0000 0000 00 00 00", // s_1
        "1111 1100 0000 0000 00 00 00", // s_1
        "1111 1110 0000 0000 00 00 00", // x_1
        "1111 1101 0000 0000 00 00 00", // τ_1
        "1111 1111 1100 0000 00 00 00", // s_2
        "1111 1111 1100 0000 00 00 00", // s_2
        "1111 1111 1110 0000 00 00 00", // x_2
        "1111 1111 1101 0000 00 00 00", // τ_2
        "1111 1111 1111 1100 00 00 00", // s_3
        "1111 1111 1111 1100 00 00 00", // s_3
        "1111 1111 1111 1110 00 00 00", // x_3
        "1111 1111 1111 1101 00 00 00", // τ_3
        "1111 1100 0000 0000 10 00 00", // caption 1 token 1
        "1111 1100 0000 0000 11 00 00", // caption 1 token 2
        "1111 1111 1100 0000 00 10 00", // caption 2 token 1
        "1111 1111 1100 0000 00 11 00", // caption 2 token 2
        "1111 1111 1111 1100 00 00 10", // caption 3 token 1
        "1111 1111 1111 1100 00 00 11", // caption 3 token 2
    ];

    fn table(rows: &[&str]) -> Vec<Vec<bool>> {
        rows.iter()
            .map(|r| {
                r.chars()
                    .filter(|c| !c.is_whitespace())
                    .map(|c| c == '1')
                    .collect()
            })
            .collect()
    }

    fn rule_matrix(mode: PromptMask) -> Vec<Vec<bool>> {
        (0..LAYOUT.len())
            .map(|q| {
                (0..LAYOUT.len())
                    .map(|k| LAYOUT.allows(mode, LAYOUT.slot(q), LAYOUT.slot(k)))
                    .collect()
            })
            .collect()
    }

    #[test]
    fn causal_mask_matches_the_spec_table_cell_by_cell() {
        assert_eq!(LAYOUT.len(), CAUSAL.len());
        assert_eq!(rule_matrix(PromptMask::Causal), table(&CAUSAL));
    }

    /// The same table under `bidirectional`: every block sees every other block.
    const BIDIRECTIONAL: [&str; 22] = [
        "1111 0000 0000 0000 00 00 00",
        "1111 0000 0000 0000 00 00 00",
        "1111 0000 0000 0000 00 00 00",
        "1111 0000 0000 0000 00 00 00",
        "1111 1100 1111 1111 00 00 00",
        "1111 1100 1111 1111 00 00 00",
        "1111 1110 1111 1111 00 00 00",
        "1111 1101 1111 1111 00 00 00",
        "1111 1111 1100 1111 00 00 00",
        "1111 1111 1100 1111 00 00 00",
        "1111 1111 1110 1111 00 00 00",
        "1111 1111 1101 1111 00 00 00",
        "1111 1111 1111 1100 00 00 00",
        "1111 1111 1111 1100 00 00 00",
        "1111 1111 1111 1110 00 00 00",
        "1111 1111 1111 1101 00 00 00",
        "1111 1100 1111 1111 10 00 00",
        "1111 1100 1111 1111 11 00 00",
        "1111 1111 1100 1111 00 10 00",
        "1111 1111 1100 1111 00 11 00",
        "1111 1111 1111 1100 00 00 10",
        "1111 1111 1111 1100 00 00 11",
    ];

    /// And under `none`: no block sees another.
    const NONE: [&str; 22] = [
        "1111 0000 0000 0000 00 00 00",
        "1111 0000 0000 0000 00 00 00",
        "1111 0000 0000 0000 00 00 00",
        "1111 0000 0000 0000 00 00 00",
        "1111 1100 0000 0000 00 00 00",
        "1111 1100 0000 0000 00 00 00",
        "1111 1110 0000 0000 00 00 00",
        "1111 1101 0000 0000 00 00 00",
        "1111 0000 1100 0000 00 00 00",
        "1111 0000 1100 0000 00 00 00",
        "1111 0000 1110 0000 00 00 00",
        "1111 0000 1101 0000 00 00 00",
        "1111 0000 0000 1100 00 00 00",
        "1111 0000 0000 1100 00 00 00",
        "1111 0000 0000 1110 00 00 00",
        "1111 0000 0000 1101 00 00 00",
        "1111 1100 0000 0000 10 00 00",
        "1111 1100 0000 0000 11 00 00",
        "1111 0000 1100 0000 00 10 00",
        "1111 0000 1100 0000 00 11 00",
        "1111 0000 0000 1100 00 00 10",
        "1111 0000 0000 1100 00 00 11",
    ];

    #[test]
    fn bidirectional_and_none_masks_match_their_tables_cell_by_cell() {
        assert_eq!(
            rule_matrix(PromptMask::Bidirectional),
            table(&BIDIRECTIONAL)
        );
        assert_eq!(rule_matrix(PromptMask::None), table(&NONE));
    }

    #[test]
    fn padding_is_never_attended_and_positions_follow_the_spec() {
        let device = Device::default();
        // Sample 0: one padded instruction token; caption 2 has only its first token.
        let prefix_valid = [true, true, true, false];
        let caption_valid = [true, true, true, false, true, true];
        let validity = Validity {
            prefix_valid: &prefix_valid,
            caption_valid: &caption_valid,
        };
        let att = LAYOUT.attention(PromptMask::Causal, &validity, 1, &device);
        // Read as integers: a backend may store a bool as u32 (wgpu does).
        let visible: Vec<bool> = att
            .visible
            .int()
            .into_data()
            .iter::<i64>()
            .map(|v| v != 0)
            .collect();
        let len = LAYOUT.len();
        let padded = [3, LAYOUT.caption_index(1, 1)];
        for q in 0..len {
            for &k in &padded {
                assert_eq!(visible[q * len + k], q == k, "q={q} k={k}");
            }
        }
        let p = &att.host_positions;
        assert_eq!(&p[..4], &[0, 1, 2, 2], "valid prefix tokens count from 0");
        // Block 1 starts after the 3 valid prefix tokens; x and τ share the slot after s_M.
        assert_eq!(p[LAYOUT.semantic_index(0, 0)], 3);
        assert_eq!(p[LAYOUT.semantic_index(0, 1)], 4);
        assert_eq!(p[LAYOUT.spatial_index(0)], 5);
        assert_eq!(p[LAYOUT.temporal_index(0)], 5);
        assert_eq!(
            p[LAYOUT.semantic_index(1, 0)],
            6,
            "block 2 continues after block 1"
        );
        assert_eq!(p[LAYOUT.caption_index(0, 0)], 5, "pos(s_1,M) + 1 + 0");
        assert_eq!(p[LAYOUT.caption_index(0, 1)], 6);
        assert_eq!(
            p[LAYOUT.caption_index(2, 1)],
            p[LAYOUT.semantic_index(2, 1)] + 2
        );
    }

    #[test]
    fn prompt_blocks_interleave_queries_in_sequence_order() {
        let device = Device::default();
        let prompts = Prompts::new(2, 3, 4, &device);
        let blocks = prompts.blocks(2);
        assert_eq!(blocks.dims(), [2, 2 * 5, 4]);
        let x1 = blocks.clone().narrow(1, 3, 1).reshape([2, 4]);
        let spatial = prompts.spatial.val().narrow(0, 0, 1).expand([2, 4]);
        assert_eq!(x1.into_data(), spatial.into_data());
        let tau2 = blocks.narrow(1, 9, 1).reshape([2, 4]);
        let temporal = prompts.temporal.val().narrow(0, 1, 1).expand([2, 4]);
        assert_eq!(tau2.into_data(), temporal.into_data());
    }
}
