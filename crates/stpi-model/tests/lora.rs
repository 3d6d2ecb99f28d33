//! LoRA on the VLM (SPEC §3.1 `llm_lora`), tested on the tiny network: fresh adapters change
//! nothing, merging keeps the function, only the 7 projections of each `llm` layer are adapted
//! and only their factors train under `llm_lora`, and a checkpoint of an adapted model goes back
//! in bit for bit.

use std::collections::BTreeMap;
use std::path::PathBuf;

use burn::module::{Module, Param};
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use stpi_model::groups::{Group, parameter_table, set_trainable};
use stpi_model::import::export::collect_parameters;
use stpi_model::import::{Checkpoint, Layout, import_into, save_safetensors};
use stpi_model::lora::{LoraConfig, PROJECTIONS, apply_lora, has_lora, merge_lora};
use stpi_model::paths::{ModulePath, PathMapper, PathVisitor, map_paths, visit_paths};
use stpi_model::stpi::{Observations, StPi, StPiConfig, TextInputs};
use stpi_model::synthetic::{random_model, synthetic_inputs};

const BATCH: usize = 2;
const LORA: LoraConfig = LoraConfig {
    rank: 2,
    alpha: 4.0,
};

fn inputs(config: &StPiConfig, device: &Device) -> (Observations, TextInputs) {
    synthetic_inputs(config, BATCH, device)
}

fn hidden(m: &StPi, obs: &Observations, text: &TextInputs) -> Tensor<3> {
    m.plan(obs, text.clone()).hidden
}

/// Adds noise to the adapter factors only, so that B ≠ 0 and both factors get gradients.
struct AdapterNoise(f64);

impl PathMapper for AdapterNoise {
    fn map<const D: usize>(
        &mut self,
        path: &ModulePath,
        param: Param<Tensor<D>>,
    ) -> Param<Tensor<D>> {
        if !path.names.iter().any(|p| p == "lora") {
            return param;
        }
        param.map(|t| {
            let noise = Tensor::random(t.shape(), Distribution::Normal(0.0, self.0), &t.device());
            let value = t + noise;
            if value.is_autodiff() {
                value.detach().require_grad()
            } else {
                value
            }
        })
    }
}

/// Every float parameter's path and whether it requires a gradient.
struct Trainability(BTreeMap<String, bool>);

impl PathVisitor for Trainability {
    fn visit<const D: usize>(&mut self, path: &ModulePath, param: &Param<Tensor<D>>) {
        self.0.insert(path.dotted(), param.val().is_require_grad());
    }
}

fn trainability<M: Module>(m: &M) -> BTreeMap<String, bool> {
    let mut visitor = Trainability(BTreeMap::new());
    visit_paths(m, &mut visitor);
    visitor.0
}

/// The factor paths LoRA must create: two per projection per `llm` layer, and nothing else.
fn expected_factors(config: &StPiConfig) -> Vec<String> {
    let mut paths: Vec<String> = (0..config.llm.depth)
        .flat_map(|layer| {
            PROJECTIONS.iter().flat_map(move |proj| {
                let block = if PROJECTIONS[..4].contains(proj) {
                    "self_attn"
                } else {
                    "mlp"
                };
                ["a", "b"].map(|f| format!("llm.layers.{layer}.{block}.{proj}.weight.lora.{f}"))
            })
        })
        .collect();
    paths.sort();
    paths
}

fn max_abs_diff(a: Tensor<3>, b: Tensor<3>) -> f32 {
    (a - b).abs().max().into_scalar::<f32>()
}

fn tempdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("stpi-lora-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn fresh_adapters_leave_the_output_and_every_other_parameter_unchanged() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let base = random_model(&config, &device);
    let (obs, text) = inputs(&config, &device);
    let before = hidden(&base, &obs, &text).into_data();
    let params_before = collect_parameters(&base, "");

    let m = apply_lora(base, &LORA).unwrap();
    assert!(has_lora(&m.llm));
    assert!(!has_lora(&m.expert) && !has_lora(&m.vision) && !has_lora(&m.geometry));
    assert_eq!(hidden(&m, &obs, &text).into_data(), before, "B = 0");

    let params_after = collect_parameters(&m, "");
    for (key, value) in &params_before {
        assert_eq!(params_after.get(key), Some(value), "`{key}` changed");
    }
    let added: Vec<_> = params_after
        .keys()
        .filter(|k| !params_before.contains_key(*k))
        .cloned()
        .collect();
    assert_eq!(added, expected_factors(&config));

    assert!(matches!(
        apply_lora(m, &LORA),
        Err(stpi_model::ModelError::Config { field, .. }) if field == "lora"
    ));
}

#[test]
fn only_the_adapted_weights_are_frozen_and_only_the_factors_are_new() {
    let device = Device::default().autodiff();
    let config = StPiConfig::tiny();
    let trainable = [Group::Fusion, Group::Llm, Group::Expert];
    let base = set_trainable(random_model(&config, &device), &trainable);
    let before = trainability(&base);
    let m = apply_lora(base, &LORA).unwrap();
    let after = trainability(&m);
    let factors = expected_factors(&config);
    for (path, grad) in &after {
        let adapted = factors
            .iter()
            .any(|f| f.strip_suffix(".lora.a") == Some(path.as_str()));
        let expected = if factors.contains(path) {
            true
        } else if adapted {
            false
        } else {
            before[path]
        };
        assert_eq!(*grad, expected, "`{path}`");
    }
}

#[test]
fn merged_adapters_compute_what_the_adapted_model_computes() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let base = random_model(&config, &device);
    let (obs, text) = inputs(&config, &device);
    let plain = hidden(&base, &obs, &text);
    let m = map_paths(apply_lora(base, &LORA).unwrap(), &mut AdapterNoise(0.2));
    let adapted = hidden(&m, &obs, &text);
    assert!(
        max_abs_diff(adapted.clone(), plain) > 1e-2,
        "the perturbed adapters must matter for this test to mean anything"
    );

    let merged = merge_lora(m);
    assert!(!has_lora(&merged));
    let keys: Vec<_> = collect_parameters(&merged, "").into_keys().collect();
    let plain_keys: Vec<_> = collect_parameters(&config.init(&device), "")
        .into_keys()
        .collect();
    assert_eq!(keys, plain_keys, "a merged model saves like a plain one");
    let err = max_abs_diff(hidden(&merged, &obs, &text), adapted);
    assert!(err < 1e-5, "{err}");
}

#[test]
fn llm_lora_trains_the_factors_and_nothing_else() {
    let device = Device::default().autodiff();
    let config = StPiConfig::tiny();
    let base = random_model(&config, &device);
    let (table_before, _) = parameter_table(&base);
    let m = map_paths(apply_lora(base, &LORA).unwrap(), &mut AdapterNoise(0.2));

    let (table, orphans) = parameter_table(&m);
    assert!(orphans.is_empty(), "{orphans:?}");
    let count = |t: &[(Group, usize)], g: Group| t.iter().find(|(x, _)| *x == g).unwrap().1;
    let g = &config.llm;
    let attn = g.heads * g.head_dim;
    let kv = g.kv_heads * g.head_dim;
    let per_layer: usize = [
        (g.width, attn),
        (g.width, kv),
        (g.width, kv),
        (attn, g.width),
        (g.width, g.mlp_width),
        (g.width, g.mlp_width),
        (g.mlp_width, g.width),
    ]
    .iter()
    .map(|(d_in, d_out)| LORA.rank * (d_in + d_out))
    .sum();
    assert_eq!(count(&table, Group::LlmLora), g.depth * per_layer);
    for (group, n) in &table_before {
        if *group != Group::LlmLora {
            assert_eq!(count(&table, *group), *n, "{group}");
        }
    }

    let m = set_trainable(m, &[Group::LlmLora]);
    let trainable: Vec<_> = trainability(&m)
        .into_iter()
        .filter(|(_, t)| *t)
        .map(|(p, _)| p)
        .collect();
    assert_eq!(trainable, expected_factors(&config));
    for path in &trainable {
        assert_eq!(Group::of(path), Some(Group::LlmLora), "{path}");
    }

    let before = collect_parameters(&m, "");
    let (obs, text) = inputs(&config, &device);
    let loss = hidden(&m, &obs, &text).powf_scalar(2.0).mean();
    let grads = GradientsParams::from_grads(loss.backward(), &m);
    let mut optim = AdamWConfig::new().init();
    let m = optim.step(1e-2, m, grads);
    let after = collect_parameters(&m, "");
    assert_eq!(
        before.keys().collect::<Vec<_>>(),
        after.keys().collect::<Vec<_>>()
    );
    for (key, value) in &before {
        if trainable.contains(key) {
            assert_ne!(&after[key], value, "adapter `{key}` did not move");
        } else {
            assert_eq!(&after[key], value, "frozen `{key}` moved");
        }
    }
}

#[test]
fn a_lora_checkpoint_goes_back_in_bit_for_bit() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let m = map_paths(
        apply_lora(random_model(&config, &device), &LORA).unwrap(),
        &mut AdapterNoise(0.2),
    );
    let path = tempdir("round-trip").join("model.safetensors");
    save_safetensors(&m, &path, "", None).unwrap();
    let checkpoint = Checkpoint::open(&path).unwrap();

    // The file holds the base in PyTorch's [out, in], not base + update, and the factors in
    // PEFT's orientation: lora.a [rank, in], lora.b [out, rank].
    let weight = &m.llm.layers[1].mlp.down_proj.weight;
    let adapter = weight.adapter().expect("down_proj is adapted");
    let read = |key: &str| {
        let (values, shape) = checkpoint.read_f32(key).unwrap();
        TensorData::new(values, shape)
    };
    let key = "llm.layers.1.mlp.down_proj.weight";
    assert_eq!(read(key), weight.base().transpose().into_data());
    assert_ne!(read(key), weight.val().transpose().into_data());
    let [d_in, d_out] = weight.base().dims();
    let a = read(&format!("{key}.lora.a"));
    let b = read(&format!("{key}.lora.b"));
    assert_eq!(a.shape().to_vec(), [LORA.rank, d_in]);
    assert_eq!(b.shape().to_vec(), [d_out, LORA.rank]);
    assert_eq!(a, adapter.a.val().transpose().into_data());
    assert_eq!(b, adapter.b.val().transpose().into_data());

    let fresh = apply_lora(config.init(&device), &LORA).unwrap();
    let (loaded, report) = import_into(fresh, &checkpoint, Layout::Native, "").unwrap();
    let report = report.strict().unwrap();
    assert_eq!(
        report.loaded.len(),
        collect_parameters(&m, "").len(),
        "every parameter, base and factor, is loaded"
    );
    assert_eq!(collect_parameters(&loaded, ""), collect_parameters(&m, ""));
    let (obs, text) = inputs(&config, &device);
    assert_eq!(
        hidden(&loaded, &obs, &text).into_data(),
        hidden(&m, &obs, &text).into_data()
    );

    // Adapters are never dropped or invented silently.
    let (_, report) = import_into(config.init(&device), &checkpoint, Layout::Native, "").unwrap();
    assert_eq!(report.unexpected.len(), expected_factors(&config).len());
    let plain = tempdir("plain").join("model.safetensors");
    save_safetensors(&merge_lora(m), &plain, "", None).unwrap();
    let fresh = apply_lora(config.init(&device), &LORA).unwrap();
    let (_, report) = import_into(
        fresh,
        &Checkpoint::open(&plain).unwrap(),
        Layout::Native,
        "",
    )
    .unwrap();
    let mut missing = report.missing;
    missing.sort();
    assert_eq!(missing, expected_factors(&config));
    let _ = std::fs::remove_file(path);
    let _ = std::fs::remove_file(plain);
}
