//! AdamW and global-norm clipping against `torch.optim.AdamW` and
//! `torch.nn.utils.clip_grad_norm_` (fixture: scripts/make_optimizer_fixture.py). Four steps at
//! changing learning rates, some clipped and some not, on two parameters of different ranks;
//! parameters must agree to 1e-6 and the norm to 1e-5 relative.

use std::path::Path;

use burn::module::{Module, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use stpi_train::config::OptimConfig;
use stpi_train::optimizer::{AdamW, clip_factor, global_grad_norm};

#[derive(Module, Debug)]
struct Pair {
    a: Param<Tensor<2>>,
    b: Param<Tensor<1>>,
}

fn floats(v: &serde_json::Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap()
}

/// The fused CPU update and the tensor-op update that other devices run.
fn both_paths(config: &OptimConfig) -> [(&'static str, AdamW); 2] {
    [
        ("fused CPU path", AdamW::new(config)),
        ("tensor path", AdamW::new(config).with_tensor_ops_on_cpu()),
    ]
}

#[test]
fn adamw_with_global_clipping_matches_pytorch() {
    let config = fixture_config();
    for (label, optim) in both_paths(&config) {
        matches_pytorch(label, optim);
    }
}

fn fixture() -> serde_json::Value {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/optimizer/adamw.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn fixture_config() -> OptimConfig {
    let fixture = fixture();
    let c = &fixture["config"];
    OptimConfig {
        lr: 1.0,
        beta1: c["beta1"].as_f64().unwrap(),
        beta2: c["beta2"].as_f64().unwrap(),
        eps: c["eps"].as_f64().unwrap(),
        weight_decay: c["weight_decay"].as_f64().unwrap(),
        clip_norm: c["clip_norm"].as_f64(),
        accumulation: 1,
        group_lr: Default::default(),
    }
}

fn matches_pytorch(label: &str, mut optim: AdamW) {
    let fixture = fixture();
    let config = fixture_config();
    let device = Device::default().autodiff();
    let tensor = |v: Vec<f32>, shape: Vec<usize>| TensorData::new(v, shape);
    let mut model = Pair {
        a: Param::from_tensor(
            Tensor::<2>::from_data(
                tensor(floats(&fixture["initial"]["a"]), vec![2, 3]),
                &device,
            )
            .require_grad(),
        ),
        b: Param::from_tensor(
            Tensor::<1>::from_data(tensor(floats(&fixture["initial"]["b"]), vec![4]), &device)
                .require_grad(),
        ),
    };
    let inner = Device::default();
    for (i, step) in fixture["steps"].as_array().unwrap().iter().enumerate() {
        let mut grads = GradientsParams::new();
        grads.register(
            model.a.id,
            Tensor::<2>::from_data(tensor(floats(&step["grad_a"]), vec![2, 3]), &inner),
        );
        grads.register(
            model.b.id,
            Tensor::<1>::from_data(tensor(floats(&step["grad_b"]), vec![4]), &inner),
        );
        let norm = global_grad_norm(&model, &grads);
        let want_norm = step["norm"].as_f64().unwrap();
        assert!(
            (norm - want_norm).abs() <= 1e-5 * want_norm,
            "{label}, step {i}: norm {norm} vs {want_norm}"
        );
        let lr = step["lr"].as_f64().unwrap();
        let factor = clip_factor(norm, config.clip_norm);
        let nonfinite;
        (model, nonfinite) = optim.step(model, &mut grads, factor, &|_| lr);
        assert_eq!(nonfinite, None, "{label}, step {i}");
        for (name, got, want) in [
            ("a", host(model.a.val()), floats(&step["a"])),
            ("b", host(model.b.val()), floats(&step["b"])),
        ] {
            let worst = got
                .iter()
                .zip(&want)
                .map(|(g, w)| (g - w).abs())
                .fold(0.0f32, f32::max);
            assert!(
                worst <= 1e-6,
                "{label}, step {i}, {name}: max |Δ| {worst}: {got:?} vs {want:?}"
            );
        }
    }
    assert_eq!(optim.paths(), ["a", "b"]);
}

#[test]
fn saved_state_continues_exactly() {
    for (label, (make, reload)) in [
        (
            "fused CPU path",
            (
                AdamW::new as fn(&OptimConfig) -> AdamW,
                AdamW::new as fn(&OptimConfig) -> AdamW,
            ),
        ),
        ("tensor path", (tensor_ops, tensor_ops)),
        (
            "fused, resumed on the tensor path",
            (AdamW::new, tensor_ops),
        ),
    ] {
        continues_exactly(label, make, reload);
    }
}

fn tensor_ops(config: &OptimConfig) -> AdamW {
    AdamW::new(config).with_tensor_ops_on_cpu()
}

fn continues_exactly(
    label: &str,
    make: fn(&OptimConfig) -> AdamW,
    reload: fn(&OptimConfig) -> AdamW,
) {
    let config = OptimConfig {
        lr: 1.0,
        beta1: 0.9,
        beta2: 0.95,
        eps: 1e-8,
        weight_decay: 0.01,
        clip_norm: None,
        accumulation: 1,
        group_lr: Default::default(),
    };
    let device = Device::default().autodiff();
    let inner = Device::default();
    let start = || Pair {
        a: Param::from_tensor(Tensor::<2>::ones([2, 2], &device).require_grad()),
        b: Param::from_tensor(Tensor::<1>::zeros([3], &device).require_grad()),
    };
    let grads_for = |m: &Pair, k: f32| {
        let mut g = GradientsParams::new();
        g.register(m.a.id, Tensor::<2>::full([2, 2], k, &inner));
        g.register(m.b.id, Tensor::<1>::full([3], -k, &inner));
        g
    };
    // Straight: three steps.
    let mut straight = start();
    let mut optim = make(&config);
    for k in [0.5, -1.0, 2.0] {
        let mut g = grads_for(&straight, k);
        straight = optim.step(straight, &mut g, 1.0, &|_| 1e-2).0;
    }
    // Two steps, save, a fresh optimizer loads, one more step.
    let mut resumed = start();
    let mut optim = make(&config);
    for k in [0.5, -1.0] {
        let mut g = grads_for(&resumed, k);
        resumed = optim.step(resumed, &mut g, 1.0, &|_| 1e-2).0;
    }
    let file = std::env::temp_dir().join(format!("stpi-adamw-{}.safetensors", std::process::id()));
    optim.save(&file).unwrap();
    let mut reloaded = reload(&config);
    reloaded.load(&file).unwrap();
    std::fs::remove_file(&file).unwrap();
    let mut g = grads_for(&resumed, 2.0);
    resumed = reloaded.step(resumed, &mut g, 1.0, &|_| 1e-2).0;
    assert_eq!(host(straight.a.val()), host(resumed.a.val()), "{label}");
    assert_eq!(host(straight.b.val()), host(resumed.b.val()), "{label}");
}

#[test]
fn an_update_that_leaves_a_parameter_non_finite_names_the_first_such_parameter() {
    let config = OptimConfig {
        lr: 1e-3,
        beta1: 0.9,
        beta2: 0.95,
        eps: 1e-8,
        weight_decay: 0.0,
        clip_norm: None,
        accumulation: 1,
        group_lr: Default::default(),
    };
    let device = Device::default().autodiff();
    let inner = Device::default();
    let start = || Pair {
        a: Param::from_tensor(Tensor::<2>::ones([2, 2], &device).require_grad()),
        b: Param::from_tensor(Tensor::<1>::ones([3], &device).require_grad()),
    };
    // 1e20² overflows f32: the second moment becomes inf (and with it every later update of
    // that parameter); a NaN gradient makes the value NaN.
    let cases: [(f32, f32, Option<&str>); 4] = [
        (0.5, -0.5, None),
        (0.5, 1e20, Some("b")),
        (f32::NAN, 1e20, Some("a")),
        (1e20, 0.5, Some("a")),
    ];
    for (ga, gb, want) in cases {
        for (label, mut optim) in both_paths(&config) {
            let model = start();
            let mut grads = GradientsParams::new();
            grads.register(model.a.id, Tensor::<2>::full([2, 2], ga, &inner));
            grads.register(model.b.id, Tensor::<1>::full([3], gb, &inner));
            let (_, nonfinite) = optim.step(model, &mut grads, 1.0, &|_| 1e-3);
            assert_eq!(
                nonfinite.as_deref(),
                want,
                "{label}, gradients {ga} and {gb}"
            );
        }
    }
}
