//! ST-AE's dual generator (SPEC §3.7): one expert, two masks. The spatial generator sees
//! f_4D, s_1 and x_1 with bidirectional attention among the action tokens; the temporal one sees
//! f_4D, s_1 and τ_1 with causal attention among them. Their velocities are fused as
//! v = α v_t + (1 − α) v_s with α = τ. The framework ablation's `full` pass replaces both with
//! one standard full-attention pass over what either generator reads (README, "The model at a
//! glance").

use burn::tensor::{Bool, Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::prompts::{SequenceLayout, Slot};

/// One pass of the shared expert.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Generator {
    Spatial,
    Temporal,
    /// The framework ablation's standard policy: f_4D, s_1, x_1 and τ_1, bidirectional.
    Full,
}

/// Which passes run (the paper's generator ablation): both fused, or one alone (α ignored);
/// `full` is the framework ablation's "no ST-AE" (one full-attention pass, α ignored).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Generators {
    #[default]
    Both,
    Spatial,
    Temporal,
    Full,
}

impl Generators {
    pub fn passes(self) -> &'static [Generator] {
        match self {
            Generators::Both => &[Generator::Spatial, Generator::Temporal],
            Generators::Spatial => &[Generator::Spatial],
            Generators::Temporal => &[Generator::Temporal],
            Generators::Full => &[Generator::Full],
        }
    }
}

impl Generator {
    /// Whether the pass's action tokens may read a VLM token in `slot` (k = 1 is the sub-task
    /// being executed).
    pub fn reads(self, slot: Slot) -> bool {
        match slot {
            Slot::Observation(_) => true,
            Slot::Semantic { prompt: 0, .. } => true,
            Slot::Spatial(0) => self != Generator::Temporal,
            Slot::Temporal(0) => self != Generator::Spatial,
            _ => false,
        }
    }

    /// [`Self::reads`] for slot `index` of `layout`. Without prompt blocks (`decomposition =
    /// false`) nothing carries the instruction to the expert, so it reads it directly, as
    /// π0.5's suffix does.
    fn reads_in(self, layout: &SequenceLayout, index: usize) -> bool {
        let slot = layout.slot(index);
        self.reads(slot) || (layout.prompts == 0 && matches!(slot, Slot::Instruction(_)))
    }

    /// Whether action step `q` may attend action step `k`.
    pub fn action_sees(self, q: usize, k: usize) -> bool {
        match self {
            Generator::Spatial | Generator::Full => true,
            Generator::Temporal => k <= q,
        }
    }

    /// The suffix mask over `[VLM sequence][H action tokens]`.
    ///
    /// Steps padded past the sub-task end (SPEC §5.2) are never attended, like any padding: they
    /// hold the normalised value of a raw 0, which inference never feeds, so the spatial pass
    /// must not let valid steps read them. The temporal pass already cannot, since the valid
    /// steps of a chunk come first.
    ///
    /// prefix_valid: [batch · layout.prefix_len()]; step_valid: [batch · horizon].
    /// Returns [batch, horizon, layout.len() + horizon].
    pub fn visibility(
        self,
        layout: &SequenceLayout,
        prefix_valid: &[bool],
        step_valid: &[bool],
        batch: usize,
        device: &Device,
    ) -> Tensor<3, Bool> {
        let len = layout.len();
        let horizon = step_valid.len() / batch;
        let reads: Vec<bool> = (0..len).map(|i| self.reads_in(layout, i)).collect();
        let mut visible = Vec::with_capacity(batch * horizon * (len + horizon));
        for b in 0..batch {
            let valid =
                |i: usize| i >= layout.prefix_len() || prefix_valid[b * layout.prefix_len() + i];
            let steps = &step_valid[b * horizon..(b + 1) * horizon];
            for q in 0..horizon {
                visible.extend((0..len).map(|i| reads[i] && valid(i)));
                visible.extend((0..horizon).map(|k| steps[k] && self.action_sees(q, k)));
            }
        }
        Tensor::from_data(
            TensorData::new(visible, [batch, horizon, len + horizon]),
            device,
        )
    }
}

/// v = α v_t + (1 − α) v_s with α = τ per sample: near noise (τ → 0) the spatial generator
/// leads, near data (τ → 1) the temporal one.
///
/// v_s, v_t: [batch, horizon, action_dim]; tau: [batch].
pub fn fuse(v_s: Tensor<3>, v_t: Tensor<3>, tau: Tensor<1>) -> Tensor<3> {
    let alpha = tau.unsqueeze_dims::<3>(&[1, 2]);
    v_t * alpha.clone() + v_s * (alpha.neg() + 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAYOUT: SequenceLayout = SequenceLayout {
        observation: 2,
        instruction: 1,
        prompts: 2,
        semantic: 2,
        caption: 1,
    };

    fn rows(generator: Generator, steps: [bool; 3]) -> Vec<String> {
        let device = Device::default();
        let mask = generator.visibility(&LAYOUT, &[true, false, true], &steps, 1, &device);
        // Read as integers: a backend may store a bool as u32 (wgpu does).
        let values: Vec<bool> = mask
            .int()
            .into_data()
            .iter::<i64>()
            .map(|v| v != 0)
            .collect();
        values
            .chunks(LAYOUT.len() + 3)
            .map(|r| r.iter().map(|&v| if v { '1' } else { '0' }).collect())
            .collect()
    }

    #[test]
    fn generator_masks_match_the_spec_table() {
        // Columns: o o i | s s x τ (k=1) | s s x τ (k=2) | c c | a a a. The second
        // observation token is padding; the instruction is never read by the expert.
        assert_eq!(
            rows(Generator::Spatial, [true; 3]),
            ["1001110000000111", "1001110000000111", "1001110000000111"]
        );
        assert_eq!(
            rows(Generator::Temporal, [true; 3]),
            ["1001101000000100", "1001101000000110", "1001101000000111"]
        );
        assert_eq!(
            rows(Generator::Full, [true; 3]),
            ["1001111000000111", "1001111000000111", "1001111000000111"]
        );
    }

    #[test]
    fn without_prompt_blocks_the_expert_reads_the_instruction() {
        let layout = SequenceLayout {
            prompts: 0,
            ..LAYOUT
        };
        let device = Device::default();
        for generator in [Generator::Spatial, Generator::Temporal, Generator::Full] {
            let mask = generator.visibility(&layout, &[true, false, true], &[true; 2], 1, &device);
            let values: Vec<i64> = mask.int().into_data().iter::<i64>().collect();
            // o o i | a a: the padded observation token stays hidden.
            let causal = generator == Generator::Temporal;
            let second = if causal { 0 } else { 1 };
            assert_eq!(values, [1, 0, 1, 1, second, 1, 0, 1, 1, 1], "{generator:?}");
        }
    }

    #[test]
    fn a_padded_action_step_is_attended_by_no_pass() {
        // The last step is padded past the sub-task end.
        let steps = [true, true, false];
        assert_eq!(
            rows(Generator::Spatial, steps),
            ["1001110000000110", "1001110000000110", "1001110000000110"]
        );
        assert_eq!(
            rows(Generator::Temporal, steps),
            ["1001101000000100", "1001101000000110", "1001101000000110"]
        );
    }

    #[test]
    fn fusion_weights_follow_tau() {
        let device = Device::default();
        let v_s = Tensor::<3>::ones([2, 1, 1], &device);
        let v_t = Tensor::<3>::zeros([2, 1, 1], &device);
        let v = fuse(v_s, v_t, Tensor::from_floats([0.0, 0.75], &device));
        let v: Vec<f32> = v.into_data().try_to_vec().expect("f32");
        assert_eq!(v, [1.0, 0.25]);
    }
}
