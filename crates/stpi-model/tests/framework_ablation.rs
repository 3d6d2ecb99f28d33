//! The framework ablation's variants on the real network (README, "The model at a glance"):
//! `generators = "full"` reads f_4D, s_1, x_1 and τ_1 and nothing else, bidirectionally over the
//! action steps; `decomposition = false` has no prompt blocks, captions or heads, and its expert
//! reads f_4D and the instruction. Batch of 2 with a padded instruction slot in sample 0.

use burn::module::Param;
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use stpi_model::dual_generator::Generators;
use stpi_model::groups::{Group, parameter_table};
use stpi_model::stpi::{Observations, StPi, StPiConfig, TextInputs};
use stpi_model::synthetic::{random_model, synthetic_inputs};

const BATCH: usize = 2;

fn inputs(config: &StPiConfig, device: &Device) -> (Observations, TextInputs) {
    let (obs, mut text) = synthetic_inputs(config, BATCH, device);
    text.prefix_valid[config.layout().prefix_len() - 1] = false;
    (obs, text)
}

fn noisy(config: &StPiConfig, device: &Device) -> Tensor<3> {
    Tensor::random(
        [BATCH, config.shape.horizon, config.action_dim],
        Distribution::Normal(0.0, 1.0),
        device,
    )
}

/// Per-sample velocities as host values, for comparing one sample while another changes.
fn velocity(m: &StPi, obs: &Observations, text: &TextInputs, noisy: &Tensor<3>) -> Vec<Vec<f32>> {
    let v = m.velocity(&m.plan(obs, text.clone()), noisy.clone(), &[0.3, 0.8]);
    (0..BATCH)
        .map(|b| {
            v.clone()
                .narrow(0, b, 1)
                .into_data()
                .iter::<f32>()
                .collect()
        })
        .collect()
}

/// `param` with 1 added to row `index` of its first axis.
fn bump<const D: usize>(param: &Param<Tensor<D>>, index: usize) -> Param<Tensor<D>> {
    let t = param.val();
    let ranges: Vec<_> = t
        .dims()
        .iter()
        .enumerate()
        .map(|(d, &n)| if d == 0 { index..index + 1 } else { 0..n })
        .collect();
    let mut shape = t.dims();
    shape[0] = 1;
    let one = Tensor::<D>::ones(shape, &t.device());
    Param::from_tensor(
        t.clone()
            .slice_assign(ranges.as_slice(), one + t.slice(ranges.as_slice())),
    )
}

/// Sample 0's pixels of the current frame replaced: f_4D of sample 0 only changes.
fn other_pixels(obs: &Observations) -> Observations {
    let mut changed = obs.clone();
    let [_, images, c, s, _] = obs.siglip_pixels.dims();
    let ranges = [0..1, images - 1..images, 0..c, 0..s, 0..s];
    let device = obs.siglip_pixels.device();
    let fill = Tensor::<5>::ones([1, 1, c, s, s], &device) * 0.5;
    changed.siglip_pixels = changed
        .siglip_pixels
        .slice_assign(ranges.clone(), fill.clone());
    changed.dino_pixels = changed.dino_pixels.slice_assign(ranges, fill);
    changed
}

/// Sample 0's instruction token `slot` replaced by another id.
fn other_instruction(text: &TextInputs, slot: usize) -> TextInputs {
    let mut changed = text.clone();
    let [batch, tokens] = text.instruction_ids.dims();
    let mut ids: Vec<i64> = text.instruction_ids.to_data().iter::<i64>().collect();
    ids[slot] = 2 + (ids[slot] + 11) % 50;
    changed.instruction_ids = Tensor::<2, Int>::from_data(
        TensorData::new(ids, [batch, tokens]),
        &text.instruction_ids.device(),
    );
    changed
}

/// `m` with prompt k's `token` (s: its semantic queries, x, τ) moved.
fn bumped_prompt(m: &StPi, token: &str, k: usize) -> StPi {
    let mut m = m.clone();
    let mut p = m.prompts.take().expect("decomposition on");
    match token {
        "s" => p.semantic = bump(&p.semantic, k),
        "x" => p.spatial = bump(&p.spatial, k),
        _ => p.temporal = bump(&p.temporal, k),
    }
    m.prompts = Some(p);
    m
}

#[test]
fn the_full_pass_reads_f4d_and_the_first_prompt_and_nothing_else() {
    let device = Device::default();
    let config = StPiConfig {
        generators: Generators::Full,
        ..StPiConfig::tiny()
    };
    assert!(config.shape.prompts >= 2, "a later prompt to hide");
    let m = random_model(&config, &device);
    let (obs, text) = inputs(&config, &device);
    let noisy = noisy(&config, &device);
    let base = velocity(&m, &obs, &text, &noisy);
    let f_4d = velocity(&m, &other_pixels(&obs), &text, &noisy);
    assert!(f_4d[0] != base[0], "f_4D is not read");
    assert_eq!(f_4d[1], base[1], "sample 1 reads sample 0's f_4D");
    for k in 0..2 {
        for token in ["s", "x", "τ"] {
            let v = velocity(&bumped_prompt(&m, token, k), &obs, &text, &noisy);
            if k == 0 {
                assert!(v[0] != base[0] && v[1] != base[1], "{token}_1 is not read");
            } else {
                assert_eq!(
                    v,
                    base,
                    "{token}_{} (a later sub-task's prompt) is read",
                    k + 1
                );
            }
        }
    }
    let mut captions = text.clone();
    captions.caption_ids = captions.caption_ids.ones_like() * 7;
    assert_eq!(
        velocity(&m, &obs, &captions, &noisy),
        base,
        "captions are read"
    );
    let padded = config.layout().instruction - 1;
    let pad = velocity(&m, &obs, &other_instruction(&text, padded), &noisy);
    assert_eq!(pad[0], base[0], "a padded instruction slot is read");

    // Bidirectional among the action steps: the last step moves the first.
    let h = config.shape.horizon;
    let later = noisy.clone().slice_assign(
        [0..BATCH, h - 1..h, 0..config.action_dim],
        Tensor::ones([BATCH, 1, config.action_dim], &device) * 4.0,
    );
    let first = |v: Tensor<3>| v.narrow(1, 0, 1).into_data();
    let plan = m.plan(&obs, text.clone());
    assert!(
        first(m.velocity(&plan, noisy.clone(), &[0.5, 0.5]))
            != first(m.velocity(&plan, later, &[0.5, 0.5])),
        "the first step does not see the last"
    );
}

#[test]
fn without_decomposition_there_are_no_prompts_and_the_expert_reads_f4d_and_the_instruction() {
    let device = Device::default();
    for generators in [Generators::Both, Generators::Full] {
        let config = StPiConfig {
            decomposition: false,
            generators,
            ..StPiConfig::tiny()
        };
        let m = random_model(&config, &device);
        assert!(m.prompts.is_none() && m.heads.is_none());
        let (table, orphans) = parameter_table(&m);
        assert!(orphans.is_empty(), "{orphans:?}");
        // No LoRA until it is applied.
        for (group, count) in table.into_iter().filter(|(g, _)| *g != Group::LlmLora) {
            let absent = matches!(
                group,
                Group::PromptsSemantic
                    | Group::PromptsSpatial
                    | Group::PromptsTemporal
                    | Group::HeadsSpatial
                    | Group::HeadsTemporal
            );
            assert_eq!(count == 0, absent, "{group}: {count} parameters");
        }
        let layout = config.layout();
        assert_eq!(
            layout.len(),
            layout.prefix_len(),
            "the sequence is the prefix"
        );

        let (obs, text) = inputs(&config, &device);
        let plan = m.plan(&obs, text.clone());
        assert_eq!(plan.hidden.dims()[1], layout.prefix_len());
        let readout = m.readout(&plan);
        assert_eq!(readout.spatial.dims(), [BATCH, 0, 6]);
        assert_eq!(readout.temporal.dims(), [BATCH, 0]);
        assert_eq!(readout.caption_logits.dims()[1], 0);

        let noisy = noisy(&config, &device);
        let base = velocity(&m, &obs, &text, &noisy);
        let instruction = velocity(&m, &obs, &other_instruction(&text, 0), &noisy);
        assert!(
            instruction[0] != base[0],
            "{generators:?}: instruction not read"
        );
        assert_eq!(instruction[1], base[1], "{generators:?}: samples mix");
        let f_4d = velocity(&m, &other_pixels(&obs), &text, &noisy);
        assert!(f_4d[0] != base[0], "{generators:?}: f_4D not read");
        assert_eq!(f_4d[1], base[1], "{generators:?}: samples mix");
        let padded = layout.instruction - 1;
        let pad = velocity(&m, &obs, &other_instruction(&text, padded), &noisy);
        assert_eq!(
            pad, base,
            "{generators:?}: a padded instruction slot is read"
        );
        let mut captions = text.clone();
        captions.caption_ids = captions.caption_ids.ones_like() * 7;
        assert_eq!(
            velocity(&m, &obs, &captions, &noisy),
            base,
            "captions are read"
        );
    }
}
