//! The structural claims of ST-π (SPEC §3), tested on the real network: information flows only
//! where the masks say, f_4D starts as f_v, every parameter has one group, and a frozen group
//! receives no gradient.

use burn::module::{Module, Param};
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use stpi_model::dual_generator::Generators;
use stpi_model::fusion::Observation;
use stpi_model::groups::{ALL_GROUPS, Group, parameter_table, set_trainable};
use stpi_model::paths::{ModulePath, PathVisitor, visit_paths};
use stpi_model::prompts::PromptMask;
use stpi_model::stpi::{Observations, StPi, StPiConfig, TextInputs};
use stpi_model::synthetic::{random_model, synthetic_inputs};

const BATCH: usize = 2;

/// Synthetic inputs with one padded instruction slot and one padded caption slot in sample 0, so
/// that the masks' handling of padding is on every path the tests take.
fn inputs(config: &StPiConfig, device: &Device) -> (Observations, TextInputs) {
    let (obs, mut text) = synthetic_inputs(config, BATCH, device);
    text.prefix_valid[config.layout().prefix_len() - 1] = false;
    text.caption_valid[config.shape.caption_tokens - 1] = false;
    (obs, text)
}

/// Hidden states of sequence slots `range`, as host values.
fn rows(hidden: &Tensor<3>, start: usize, len: usize) -> TensorData {
    hidden.clone().narrow(1, start, len).into_data()
}

fn differs(a: &TensorData, b: &TensorData) -> bool {
    a != b
}

fn perturb<const D: usize>(param: &Param<Tensor<D>>, index: usize, dim: usize) -> Param<Tensor<D>> {
    let t = param.val();
    let mut shape = t.dims();
    shape[dim] = 1;
    let device = t.device();
    let bump = Tensor::<D>::ones(shape, &device);
    let mut full = t.zeros_like();
    let mut ranges: Vec<std::ops::Range<usize>> = t.dims().iter().map(|&n| 0..n).collect();
    ranges[dim] = index..index + 1;
    full = full.slice_assign(ranges.as_slice(), bump);
    Param::from_tensor(t + full)
}

#[test]
fn fusion_at_initialisation_passes_f_v_through_exactly() {
    let device = Device::default();
    let config = StPiConfig {
        observation: Observation::ThreeD,
        ..StPiConfig::tiny()
    };
    let model = config.init(&device);
    let (obs, _) = inputs(&config, &device);
    let f_4d = model.encode_observation(&obs);
    let [b, n, c, h, w] = obs.siglip_pixels.dims();
    let f_v = model
        .vision_proj
        .forward(
            model
                .vision
                .forward(obs.siglip_pixels.reshape([b * n, c, h, w])),
        );
    assert_eq!(
        f_4d.into_data(),
        f_v.reshape([b, n * config.grid().pow(2), config.llm.width])
            .into_data()
    );
}

#[test]
fn a_prompt_sees_earlier_prompts_only_under_causal() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let layout = config.layout();
    let base = random_model(&config, &device);
    let (obs, text) = inputs(&config, &device);
    let block = |k: usize| (layout.semantic_index(k, 0), config.shape.semantic + 2);

    let a = base.plan(&obs, text.clone()).hidden;
    let mut changed = base.clone();
    changed.prompts.as_mut().unwrap().semantic =
        perturb(&changed.prompts.as_ref().unwrap().semantic, 1, 0); // the last block's queries
    let b = changed.plan(&obs, text.clone()).hidden;
    let (s0, l0) = block(0);
    let (s1, l1) = block(1);
    assert_eq!(
        rows(&a, s0, l0),
        rows(&b, s0, l0),
        "block 1 must not see block 2 under causal"
    );
    assert_eq!(
        rows(&a, 0, layout.prefix_len()),
        rows(&b, 0, layout.prefix_len()),
        "the prefix sees no prompt"
    );
    assert!(differs(&rows(&a, s1, l1), &rows(&b, s1, l1)));

    for (mode, sees) in [(PromptMask::Bidirectional, true), (PromptMask::None, false)] {
        let mut m = base.clone();
        m.config.prompt_mask = mode;
        let a = m.plan(&obs, text.clone()).hidden;
        m.prompts.as_mut().unwrap().semantic = perturb(&m.prompts.as_ref().unwrap().semantic, 1, 0);
        let b = m.plan(&obs, text.clone()).hidden;
        assert_eq!(
            differs(&rows(&a, s0, l0), &rows(&b, s0, l0)),
            sees,
            "{mode:?}"
        );
    }
}

#[test]
fn captions_are_seen_only_by_later_tokens_of_their_own_caption() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let layout = config.layout();
    let m = random_model(&config, &device);
    let (obs, text) = inputs(&config, &device);
    let a = m.plan(&obs, text.clone()).hidden;
    let mut other = text.clone();
    // Change caption 1's second token.
    let c = config.shape.caption_tokens;
    let mut ids: Vec<i64> = other
        .caption_ids
        .to_data()
        .convert::<i64>()
        .try_to_vec()
        .unwrap();
    ids[1] = (ids[1] + 5) % config.llm.vocab_size.unwrap() as i64;
    other.caption_ids = Tensor::<1, Int>::from_data(
        TensorData::new(ids, [BATCH * config.shape.prompts * c]),
        &device,
    )
    .reshape([BATCH, config.shape.prompts, c]);
    let b = m.plan(&obs, other).hidden;
    let before = layout.caption_index(0, 1);
    assert_eq!(
        rows(&a, 0, before),
        rows(&b, 0, before),
        "nothing before the token sees it"
    );
    let next = layout.caption_index(0, 2);
    assert!(
        differs(&rows(&a, next, 1), &rows(&b, next, 1)),
        "a later token of the caption sees it"
    );
    let second = layout.caption_index(1, 0);
    assert_eq!(
        rows(&a, second, c),
        rows(&b, second, c),
        "another caption does not see it"
    );
}

#[test]
fn generators_read_only_their_own_prompt_token() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let (obs, text) = inputs(&config, &device);
    let noisy = Tensor::<3>::random(
        [BATCH, config.shape.horizon, config.action_dim],
        Distribution::Normal(0.0, 1.0),
        &device,
    );
    let tau = [0.3, 0.8];
    for (generators, hidden_from) in [
        (Generators::Spatial, "temporal"),
        (Generators::Temporal, "spatial"),
    ] {
        let mut m = random_model(&config, &device);
        m.config.generators = generators;
        let v = |m: &StPi| {
            m.velocity(&m.plan(&obs, text.clone()), noisy.clone(), &tau)
                .into_data()
        };
        let a = v(&m);
        let mut hidden = m.clone();
        let mut seen = m.clone();
        if hidden_from == "temporal" {
            hidden.prompts.as_mut().unwrap().temporal =
                perturb(&hidden.prompts.as_ref().unwrap().temporal, 0, 0);
            seen.prompts.as_mut().unwrap().spatial =
                perturb(&seen.prompts.as_ref().unwrap().spatial, 0, 0);
        } else {
            hidden.prompts.as_mut().unwrap().spatial =
                perturb(&hidden.prompts.as_ref().unwrap().spatial, 0, 0);
            seen.prompts.as_mut().unwrap().temporal =
                perturb(&seen.prompts.as_ref().unwrap().temporal, 0, 0);
        }
        assert_eq!(
            a,
            v(&hidden),
            "{generators:?} must not read the {hidden_from} prompt token"
        );
        assert!(
            differs(&a, &v(&seen)),
            "{generators:?} reads its own prompt token"
        );
    }
}

#[test]
fn the_temporal_generator_is_causal_over_action_steps() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let (obs, text) = inputs(&config, &device);
    let h = config.shape.horizon;
    let noisy = Tensor::<3>::random(
        [BATCH, h, config.action_dim],
        Distribution::Normal(0.0, 1.0),
        &device,
    );
    let mut later = noisy.clone();
    later = later.clone().slice_assign(
        [0..BATCH, h - 1..h, 0..config.action_dim],
        Tensor::ones([BATCH, 1, config.action_dim], &device) * 4.0,
    );
    for (generators, earlier_unchanged) in
        [(Generators::Temporal, true), (Generators::Spatial, false)]
    {
        let mut m = random_model(&config, &device);
        m.config.generators = generators;
        let plan = m.plan(&obs, text.clone());
        let a = m
            .velocity(&plan, noisy.clone(), &[0.5, 0.5])
            .narrow(1, 0, h - 1)
            .into_data();
        let b = m
            .velocity(&plan, later.clone(), &[0.5, 0.5])
            .narrow(1, 0, h - 1)
            .into_data();
        assert_eq!(a == b, earlier_unchanged, "{generators:?}");
    }
}

#[test]
fn every_parameter_has_exactly_one_group_and_paper_counts_match() {
    let device = Device::default();
    for config in [StPiConfig::tiny(), StPiConfig::paper()] {
        // Lazy parameters: the paper-scale model is counted from shapes, never allocated.
        let model = config.init(&device);
        let (table, orphans) = parameter_table(&model);
        assert!(
            orphans.is_empty(),
            "parameters outside every group: {orphans:?}"
        );
        assert_eq!(
            table.iter().map(|(_, n)| n).sum::<usize>(),
            model.num_params()
        );
    }
    let (table, _) = parameter_table(&StPiConfig::paper().init(&device));
    let count = |g: Group| table.iter().find(|(x, _)| *x == g).unwrap().1;
    assert_eq!(count(Group::Vision), 412_442_352);
    assert_eq!(count(Group::Llm), 2_508_531_712);
    assert_eq!(
        count(Group::GeometryEncoder),
        304_371_712,
        "DINOv2-L/14 + 4 registers with its 518-pixel table"
    );
    assert_eq!(
        count(Group::LlmLora),
        0,
        "no adapters until LoRA is applied"
    );
    assert_eq!(ALL_GROUPS.len(), 15);
}

/// Records which parameters received a gradient and whether it is non-zero.
struct GradientCheck<'a> {
    grads: &'a burn::tensor::Gradients,
    seen: Vec<(String, bool)>,
}

impl PathVisitor for GradientCheck<'_> {
    fn visit<const D: usize>(&mut self, path: &ModulePath, param: &Param<Tensor<D>>) {
        let nonzero = param
            .val()
            .grad(self.grads)
            .is_some_and(|g| g.abs().sum().into_scalar::<f32>() > 0.0);
        self.seen.push((path.dotted(), nonzero));
    }
}

#[test]
fn only_stage_one_groups_receive_gradients_from_the_stage_one_loss() {
    let device = Device::default().autodiff();
    let config = StPiConfig::tiny();
    let stage1 = [
        Group::GeometryAdapter,
        Group::Fusion,
        Group::TimeEncoder,
        Group::PromptsSpatial,
        Group::HeadsSpatial,
    ];
    let m = set_trainable(random_model(&config, &device), &stage1);
    let (obs, text) = inputs(&config, &device);
    let readout = m.readout(&m.plan(&obs, text));
    let target = Tensor::<3>::zeros(readout.spatial.dims(), &device);
    let valid = Tensor::<3, Int>::ones(readout.spatial.dims(), &device).bool();
    let loss =
        stpi_losses::spatial_l1(readout.spatial, target, valid, stpi_losses::Reduction::Mean)
            .unwrap();
    let grads = loss.backward();
    let mut check = GradientCheck {
        grads: &grads,
        seen: Vec::new(),
    };
    visit_paths(&m, &mut check);
    for (path, nonzero) in &check.seen {
        let group = Group::of(path).unwrap();
        if stage1.contains(&group) {
            continue;
        }
        assert!(!nonzero, "frozen `{path}` ({group}) received a gradient");
    }
    for group in stage1 {
        assert!(
            check
                .seen
                .iter()
                .any(|(p, nz)| *nz && Group::of(p) == Some(group)),
            "trainable {group} received no gradient"
        );
    }
}

/// SPEC §3.8: one Euler step of ours from τ equals one openpi step from t = 1 − τ on the same
/// weights, where openpi feeds sincos(t) to the expert and integrates its raw output with
/// dt = −1/T. Written out here from openpi's convention, independently of `StPi::velocity`.
#[test]
fn an_euler_step_from_tau_equals_openpis_step_from_one_minus_tau() {
    use stpi_model::dual_generator::Generator;
    use stpi_model::mixture::{ExpertTokens, joint_forward};

    let device = Device::default();
    let mut config = StPiConfig::tiny();
    config.generators = Generators::Spatial;
    let m = random_model(&config, &device);
    let (obs, text) = inputs(&config, &device);
    let plan = m.plan(&obs, text);
    let h = config.shape.horizon;
    let x = Tensor::<3>::random(
        [BATCH, h, config.action_dim],
        Distribution::Normal(0.0, 1.0),
        &device,
    );
    let (tau, steps) = (0.3f32, 10.0);
    let ours = x.clone() + m.velocity(&plan, x.clone(), &[tau; BATCH]) / steps;

    let layout = config.layout();
    let t = 1.0 - tau;
    let cond = m.action_io.time_conditioning(&[t; BATCH], &device);
    let after =
        |b: usize| plan.attention.host_positions[b * layout.len() + layout.spatial_index(0)] + 1;
    let positions: Vec<i64> = (0..BATCH)
        .flat_map(|b| (0..h as i64).map(move |i| after(b) + i))
        .collect();
    let out = joint_forward(
        vec![ExpertTokens {
            decoder: &m.expert,
            x: m.action_io.action_in_proj.forward(x.clone()),
            positions: Tensor::from_data(TensorData::new(positions, [BATCH, h]), &device),
            cond: Some(cond),
        }],
        Generator::Spatial.visibility(
            &layout,
            &plan.prefix_valid,
            &vec![true; BATCH * h],
            BATCH,
            &device,
        ),
        Some(&plan.cache),
    );
    let openpi = x + m.action_io.action_out_proj.forward(out.hidden[0].clone()) * (-1.0 / steps);
    let err = (ours - openpi).abs().max().into_scalar::<f32>();
    assert!(err < 1e-6, "{err}");
}

/// Under `[model] state = "tokens"` the state is text in the instruction slot (SPEC §3.5):
/// `[BOS] Task: … , State: b_1 … b_n ;\nAction: [PAD …]`. Nothing in the network tells a state
/// token from a word of the instruction, so a change to either reaches exactly the same rows:
/// every prefix row (bidirectional), every prompt and caption row (all attend the prefix).
#[test]
fn state_tokens_are_attended_like_instruction_tokens() {
    let device = Device::default();
    let mut config = StPiConfig::tiny();
    // A budget that holds a short instruction and its state, as `state = "tokens"` grows it.
    config.shape.instruction_tokens = 12;
    let layout = config.layout();
    let m = random_model(&config, &device);
    let (obs, text) = inputs(&config, &device);
    let width = config.shape.instruction_tokens;
    let vocab = config.llm.vocab_size.unwrap() as i64;
    let edit = |sample: usize, slot: usize| {
        let mut ids: Vec<i64> = text
            .instruction_ids
            .to_data()
            .convert::<i64>()
            .try_to_vec()
            .unwrap();
        let i = sample * width + slot;
        ids[i] = (ids[i] + 7) % vocab;
        let mut t = text.clone();
        t.instruction_ids =
            Tensor::<1, Int>::from_data(TensorData::new(ids, [BATCH * width]), &device)
                .reshape([BATCH, width]);
        m.plan(&obs, t).hidden
    };
    let base = m.plan(&obs, text.clone()).hidden;
    let reached = |hidden: &Tensor<3>| -> Vec<bool> {
        let len = base.dims()[1];
        (0..len)
            .map(|i| differs(&rows(&base, i, 1), &rows(hidden, i, 1)))
            .collect()
    };
    // Sample 1 (all slots valid), slot 2: a word of the instruction; slot 9: a state bin.
    let (word, bin) = (reached(&edit(1, 2)), reached(&edit(1, 9)));
    assert_eq!(
        word, bin,
        "state and instruction tokens reach the same rows"
    );
    assert_eq!(word.len(), layout.len());
    assert!(
        word.iter().all(|&r| r),
        "every row attends the instruction block"
    );
    // The last slot of sample 0 is padding (a text shorter than the budget): no other row
    // attends it (its own row changes with its embedding, and is never read).
    let padded = reached(&edit(0, width - 1));
    let own = layout.prefix_len() - 1;
    assert!(padded[own]);
    assert!(padded.iter().enumerate().all(|(i, &r)| i == own || !r));
}
