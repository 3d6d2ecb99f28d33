//! The attention rules of SPEC §3.5 and §3.7 that the mask tables state, checked on the real
//! network's outputs: a batch of two samples, sample 0 with a padded f_4D token, a padded
//! instruction slot, a padded caption slot and (where actions are involved) padded action steps,
//! sample 1 without padding.
//! Every claim "X does not reach Y" is paired with one that the same change reaches something
//! that may see it, so that an equality cannot hold only because the change did nothing.

use burn::module::Param;
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use stpi_model::dual_generator::Generators;
use stpi_model::prompts::PromptMask;
use stpi_model::stpi::{Observations, Plan, StPi, StPiConfig, TextInputs};
use stpi_model::synthetic::{random_model, synthetic_inputs};

const BATCH: usize = 2;
/// Distinct per sample, and ≠ ½, so that the fusion weights cannot be swapped unnoticed.
const TAU: [f32; BATCH] = [0.3, 0.8];

/// Synthetic inputs whose sample 0 has its first f_4D token (as for a missing view), its last
/// instruction slot and the last slot of its first caption padded.
fn inputs(config: &StPiConfig, device: &Device) -> (Observations, TextInputs) {
    let (obs, mut text) = synthetic_inputs(config, BATCH, device);
    text.prefix_valid[0] = false;
    text.prefix_valid[config.layout().prefix_len() - 1] = false;
    text.caption_valid[config.shape.caption_tokens - 1] = false;
    (obs, text)
}

fn noisy_actions(config: &StPiConfig, device: &Device) -> Tensor<3> {
    Tensor::random(
        [BATCH, config.shape.horizon, config.action_dim],
        Distribution::Normal(0.0, 1.0),
        device,
    )
}

/// Row `index` of a prompt parameter ([K, …]) replaced with fresh noise.
fn redraw_row<const D: usize>(param: &Param<Tensor<D>>, index: usize) -> Param<Tensor<D>> {
    let t = param.val();
    let mut ranges: Vec<std::ops::Range<usize>> = t.dims().iter().map(|&n| 0..n).collect();
    ranges[0] = index..index + 1;
    let mut shape = t.dims();
    shape[0] = 1;
    let row = Tensor::<D>::random(shape, Distribution::Normal(0.0, 1.0), &t.device());
    Param::from_tensor(t.slice_assign(ranges.as_slice(), row))
}

/// The model with prompt k's queries, x_k and τ_k all redrawn.
fn with_block_redrawn(m: &StPi, k: usize) -> StPi {
    let mut m = m.clone();
    let prompts = m.prompts.as_mut().expect("a model with prompt blocks");
    prompts.semantic = redraw_row(&prompts.semantic, k);
    prompts.spatial = redraw_row(&prompts.spatial, k);
    prompts.temporal = redraw_row(&prompts.temporal, k);
    m
}

/// Token ids with `f` applied to the flat index → id pairs.
fn remap_ids<const D: usize>(
    ids: &Tensor<D, Int>,
    f: impl Fn(usize, i64) -> i64,
) -> Tensor<D, Int> {
    let shape = ids.dims();
    let values: Vec<i64> = ids
        .to_data()
        .convert::<i64>()
        .iter::<i64>()
        .enumerate()
        .map(|(i, id)| f(i, id))
        .collect();
    Tensor::from_data(TensorData::new(values, shape), &ids.device())
}

/// The plan with every layer's cached keys and values at tokens `start..start + len` redrawn,
/// for both samples: what a pass that attends none of them cannot notice.
fn with_cache_redrawn(mut plan: Plan, start: usize, len: usize) -> Plan {
    for layer in &mut plan.cache.layers {
        let redraw = |t: Tensor<4>| {
            let [b, heads, _, d] = t.dims();
            let noise = Tensor::<4>::random(
                [b, heads, len, d],
                Distribution::Normal(0.0, 1.0),
                &t.device(),
            );
            t.slice_assign([0..b, 0..heads, start..start + len, 0..d], noise)
        };
        layer.k = redraw(layer.k.clone());
        layer.v = redraw(layer.v.clone());
    }
    plan
}

/// Host values of sample `b`.
fn sample<const D: usize>(t: &Tensor<D>, b: usize) -> TensorData {
    t.clone().narrow(0, b, 1).into_data()
}

#[test]
fn the_expert_attends_no_instruction_token_and_nothing_that_sees_prompt_2_or_a_caption() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let layout = config.layout();
    let m = random_model(&config, &device);
    let (obs, text) = inputs(&config, &device);
    let noisy = noisy_actions(&config, &device);
    let v = |m: &StPi, plan: &Plan| m.velocity(plan, noisy.clone(), &TAU).into_data();
    let base = v(&m, &m.plan(&obs, text.clone()));

    // SPEC §3.7: the passes attend f_4D, s_1 and x_1 or τ_1, never an instruction token.
    let plan = with_cache_redrawn(
        m.plan(&obs, text.clone()),
        layout.observation,
        layout.instruction,
    );
    assert_eq!(base, v(&m, &plan), "a pass attends an instruction token");
    let s_1 = layout.semantic_index(0, 0);
    let plan = with_cache_redrawn(m.plan(&obs, text.clone()), s_1, layout.semantic);
    assert_ne!(base, v(&m, &plan), "the passes attend s_1");
    // The instruction still reaches the expert through the f_4D tokens and s_1 that read it
    // (SPEC §3.5): a different instruction is a different velocity.
    let other = TextInputs {
        instruction_ids: remap_ids(&text.instruction_ids, |_, id| 2 + (id + 11) % 50),
        ..text.clone()
    };
    assert_ne!(base, v(&m, &m.plan(&obs, other)));

    // Under the default causal prompt mask nothing the expert reads sees prompt 2; under the
    // bidirectional one s_1 does.
    let redrawn = with_block_redrawn(&m, 1);
    assert_eq!(
        base,
        v(&redrawn, &redrawn.plan(&obs, text.clone())),
        "prompt 2 reached the expert"
    );
    let mut both_ways = m.clone();
    both_ways.config.prompt_mask = PromptMask::Bidirectional;
    let redrawn = with_block_redrawn(&both_ways, 1);
    assert_ne!(
        v(&both_ways, &both_ways.plan(&obs, text.clone())),
        v(&redrawn, &redrawn.plan(&obs, text.clone()))
    );

    // Every caption token replaced, the padded one made valid: nothing the expert reads sees
    // a caption.
    let vocab = config.llm.vocab_size.expect("tiny has a vocabulary") as i64;
    let captions = TextInputs {
        caption_ids: remap_ids(&text.caption_ids, |_, id| (id + 5) % vocab),
        caption_valid: vec![true; text.caption_valid.len()],
        ..text.clone()
    };
    let plan = m.plan(&obs, captions);
    assert_eq!(base, v(&m, &plan), "a caption reached the expert");
}

#[test]
fn under_prompt_mask_none_block_2_cannot_see_block_1() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let layout = config.layout();
    let base = random_model(&config, &device);
    let (obs, text) = inputs(&config, &device);
    // Block 2 (s_2 … τ_2) and caption 2, which reads Inter(2).
    let block_2 = (layout.semantic_index(1, 0), layout.semantic + 2);
    let caption_2 = (layout.caption_index(1, 0), layout.caption);
    for (mode, sees) in [
        (PromptMask::Causal, true),
        (PromptMask::Bidirectional, true),
        (PromptMask::None, false),
    ] {
        let mut m = base.clone();
        m.config.prompt_mask = mode;
        let a = m.plan(&obs, text.clone()).hidden;
        let b = with_block_redrawn(&m, 0).plan(&obs, text.clone()).hidden;
        for (what, (start, len)) in [("block 2", block_2), ("caption 2", caption_2)] {
            let rows = |h: &Tensor<3>| h.clone().narrow(1, start, len).into_data();
            assert_eq!(rows(&a) != rows(&b), sees, "{what} under {mode:?}");
        }
    }
}

#[test]
fn the_fused_velocity_is_the_tau_weighted_sum_of_the_two_passes() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let m = random_model(&config, &device);
    let (obs, text) = inputs(&config, &device);
    let plan = m.plan(&obs, text);
    let noisy = noisy_actions(&config, &device);
    let v = |generators: Generators| {
        let mut m = m.clone();
        m.config.generators = generators;
        m.velocity(&plan, noisy.clone(), &TAU)
    };
    let (v_s, v_t) = (v(Generators::Spatial), v(Generators::Temporal));
    assert_ne!(
        v_s.to_data(),
        v_t.to_data(),
        "the passes must differ for the check to mean anything"
    );
    let tau = Tensor::<1>::from_floats(TAU, &device).reshape([BATCH, 1, 1]);
    let want = v_t * tau.clone() + v_s * (tau.neg() + 1.0);
    let err = (v(Generators::Both) - want)
        .abs()
        .max()
        .into_scalar::<f32>();
    assert!(err < 1e-6, "fused velocity off by {err}");
}

#[test]
fn the_temporal_head_reads_tau_k_and_no_spatial_head_before_block_k_does() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let k_total = config.shape.prompts;
    let m = random_model(&config, &device);
    let (obs, text) = inputs(&config, &device);
    let base = m.readout(&m.plan(&obs, text.clone()));
    let temporal: Vec<f32> = base.temporal.to_data().try_to_vec().unwrap();
    // k and j count prompts from 0 here; SPEC's τ_1 is k = 0.
    for k in 0..k_total {
        let mut changed = m.clone();
        let prompts = changed
            .prompts
            .as_mut()
            .expect("a model with prompt blocks");
        prompts.temporal = redraw_row(&prompts.temporal, k);
        let r = changed.readout(&changed.plan(&obs, text.clone()));
        let after: Vec<f32> = r.temporal.to_data().try_to_vec().unwrap();
        for b in 0..BATCH {
            for j in 0..k_total {
                let (was, now) = (temporal[b * k_total + j], after[b * k_total + j]);
                // τ_k is read by its own head and, under the causal mask, by later blocks.
                assert_eq!(
                    was != now,
                    j >= k,
                    "temporal head {} of sample {b}, τ_{} redrawn",
                    j + 1,
                    k + 1
                );
            }
        }
        // x_j sees τ_k only through Inter(j), i.e. for j > k.
        let spatial = |s: &Tensor<3>| s.clone().narrow(1, 0, k + 1).into_data();
        assert_eq!(
            spatial(&base.spatial),
            spatial(&r.spatial),
            "τ_{} reached a spatial head ≤ {}",
            k + 1,
            k + 1
        );
    }
}

#[test]
fn a_padded_slot_of_one_sample_changes_nothing_in_the_other() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let layout = config.layout();
    let m = random_model(&config, &device);
    let (obs, text) = inputs(&config, &device);
    let noisy = noisy_actions(&config, &device);
    let run = |text: TextInputs| {
        let plan = m.plan(&obs, text);
        let readout = m.readout(&plan);
        let velocity = m.velocity(&plan, noisy.clone(), &TAU);
        [
            plan.hidden,
            readout.spatial,
            readout.temporal.unsqueeze_dim::<3>(2),
            velocity,
        ]
    };
    let base = run(text.clone());

    // Other content in sample 0's padded instruction and caption slots: nothing valid changes.
    let pad_instruction = config.shape.instruction_tokens - 1;
    let pad_caption = config.shape.caption_tokens - 1;
    let vocab = config.llm.vocab_size.expect("tiny has a vocabulary") as i64;
    let bump = |id: i64| (id + 13) % vocab;
    let refilled = TextInputs {
        instruction_ids: remap_ids(&text.instruction_ids, |i, id| {
            if i == pad_instruction { bump(id) } else { id }
        }),
        caption_ids: remap_ids(&text.caption_ids, |i, id| {
            if i == pad_caption { bump(id) } else { id }
        }),
        ..text.clone()
    };
    let refilled = run(refilled);
    let pads = [
        layout.observation + pad_instruction,
        layout.caption_index(0, pad_caption),
    ];
    for (i, (a, b)) in base.iter().zip(&refilled).enumerate() {
        assert_eq!(sample(a, 1), sample(b, 1), "output {i} of sample 1");
        if i == 0 {
            // A padded slot's own hidden state is computed but read by nobody.
            let valid = (0..layout.len()).filter(|t| !pads.contains(t));
            for t in valid {
                let row = |h: &Tensor<3>| h.clone().narrow(0, 0, 1).narrow(1, t, 1).into_data();
                assert_eq!(row(a), row(b), "sample 0 token {t}");
            }
        } else {
            assert_eq!(sample(a, 0), sample(b, 0), "output {i} of sample 0");
        }
    }

    // The same slots and the f_4D token made valid: sample 0 changes, sample 1 does not.
    let mut unpadded = text.clone();
    unpadded.prefix_valid[0] = true;
    unpadded.prefix_valid[layout.prefix_len() - 1] = true;
    unpadded.caption_valid[pad_caption] = true;
    let unpadded = run(unpadded);
    assert_ne!(
        sample(&base[3], 0),
        sample(&unpadded[3], 0),
        "sample 0 reads its new instruction token"
    );
    for (i, (a, b)) in base.iter().zip(&unpadded).enumerate() {
        assert_eq!(sample(a, 1), sample(b, 1), "output {i} of sample 1");
    }
}

/// SPEC §5.2 pads a chunk past the sub-task end; no pass attends those steps, so the valid
/// steps' velocities are the same whatever the padding holds (inference never feeds padding).
#[test]
fn padded_action_steps_change_no_valid_steps_velocity() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let h = config.shape.horizon;
    let valid_steps = h / 2;
    let m = random_model(&config, &device);
    let (obs, text) = inputs(&config, &device);
    let plan = m.plan(&obs, text);
    // Sample 0 ends its sub-task after `valid_steps` steps; sample 1 fills its chunk.
    let step_valid: Vec<bool> = (0..BATCH * h).map(|i| i >= h || i < valid_steps).collect();
    let noisy = noisy_actions(&config, &device);
    let padding = Tensor::<3>::ones([1, h - valid_steps, config.action_dim], &device) * 4.0;
    let refilled = noisy
        .clone()
        .slice_assign([0..1, valid_steps..h, 0..config.action_dim], padding);
    let valid = |v: Tensor<3>| {
        (
            v.clone()
                .narrow(0, 0, 1)
                .narrow(1, 0, valid_steps)
                .into_data(),
            sample(&v, 1),
        )
    };
    for generators in [Generators::Both, Generators::Spatial, Generators::Temporal] {
        let mut m = m.clone();
        m.config.generators = generators;
        let v =
            |noisy: &Tensor<3>| valid(m.padded_velocity(&plan, noisy.clone(), &TAU, &step_valid));
        assert_eq!(v(&noisy), v(&refilled), "{generators:?}");
        // Without the step mask the spatial pass's valid steps read the padding.
        let unmasked = |noisy: &Tensor<3>| valid(m.velocity(&plan, noisy.clone(), &TAU));
        let reads_padding = generators != Generators::Temporal;
        assert_eq!(
            unmasked(&noisy).0 != unmasked(&refilled).0,
            reads_padding,
            "{generators:?}"
        );
    }
}
