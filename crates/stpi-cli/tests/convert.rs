//! `stpi-convert` on the committed checkpoint fixtures: every published layout imports with
//! zero missing and zero unexpected keys, reproduces the reference outputs where the fixture has
//! them, survives an export/re-import round trip, and refuses bad checkpoints with a message that
//! names the file, the key and the shapes.

use std::path::{Path, PathBuf};
use std::process::Command;

use burn::tensor::{Device, Int, Tensor, TensorData};
use stpi_cli::convert::{Imported, import};
use stpi_model::import::{Checkpoint, Layout, import_into};
use stpi_model::paligemma::PaliGemmaConfig;

const TOLERANCE: f32 = 1e-4;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/checkpoints")
        .join(name)
}

fn float<const D: usize>(file: &Checkpoint, key: &str, device: &Device) -> Tensor<D> {
    let (values, shape) = file.read_f32(key).unwrap_or_else(|e| panic!("{e}"));
    Tensor::from_data(TensorData::new(values, shape), device)
}

fn max_abs_diff<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b).abs().max().into_scalar()
}

fn strict_import(layout: Layout, dir: &str, model_config: Option<&str>) -> Imported {
    let device = Device::default();
    let config = model_config.map(|c| fixture(dir).join(c));
    let (model, report) =
        import(layout, &fixture(dir), config.as_deref(), &device).unwrap_or_else(|e| panic!("{e}"));
    println!("{layout}: {report}");
    report.strict().unwrap_or_else(|e| panic!("{layout}: {e}"));
    model
}

#[test]
fn sharded_bf16_paligemma_reproduces_hf_logits() {
    let Imported::PaliGemma(model) = strict_import(Layout::PaliGemma, "paligemma", None) else {
        panic!("paligemma layout builds a PaliGemma");
    };
    let device = Device::default();
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixture("paligemma").join("config.json")).unwrap(),
    )
    .unwrap();
    let config = PaliGemmaConfig::from_hf(&json, "config.json").unwrap();
    let expected = Checkpoint::open(&fixture("paligemma").join("expected.safetensors")).unwrap();
    let (ids, shape) = expected.read_i64("input.input_ids").unwrap();
    let (types, _) = expected.read_i64("input.token_type_ids").unwrap();
    let (positions, _) = expected.read_i64("input.position_ids").unwrap();
    let positions = Tensor::<2, Int>::from_data(TensorData::new(positions, shape.clone()), &device);
    let logits = model
        .forward_hf(
            &config,
            float(&expected, "input.pixel_values", &device),
            &ids,
            &types,
            positions,
        )
        .unwrap();
    let err = max_abs_diff(logits, float(&expected, "output.logits", &device));
    println!("paligemma (bf16, sharded) max |Δ| = {err:.3e}");
    assert!(err <= TOLERANCE, "{err}");
}

#[test]
fn dinov2_and_vggt_reproduce_the_reference_features() {
    let device = Device::default();
    for (layout, dir, model_config) in [
        (Layout::Dinov2, "dinov2", None),
        (Layout::Vggt, "vggt", Some("stpi_model.json")),
    ] {
        let Imported::Dinov2(model) = strict_import(layout, dir, model_config) else {
            panic!("{layout} builds a DINOv2");
        };
        let expected = Checkpoint::open(&fixture(dir).join("expected.safetensors")).unwrap();
        let out = model.forward(float(&expected, "input.pixel_values", &device));
        let err = max_abs_diff(out, float(&expected, "output.last_hidden_state", &device));
        println!("{layout} max |Δ| = {err:.3e}");
        assert!(err <= TOLERANCE, "{layout}: {err}");
    }
}

#[test]
fn pi05_imports_every_key_and_runs_the_joint_stack() {
    let model = strict_import(Layout::Pi05, "pi05", Some("stpi_model.json"));
    let (outputs, _) = model.smoke_forward(&Device::default());
    assert!(outputs.contains("action velocity [1, 4, 32]"), "{outputs}");
}

#[test]
fn export_then_native_import_round_trips_bit_exactly() {
    let model = strict_import(Layout::Pi05, "pi05", Some("stpi_model.json"));
    let dir = tempdir();
    let out = dir.join("model.safetensors");
    model.save(Layout::Pi05, &out).unwrap();
    let Imported::Pi05(original) = model else {
        unreachable!()
    };

    let config: stpi_model::pi05::Pi05Config = serde_json::from_str(
        &std::fs::read_to_string(fixture("pi05").join("stpi_model.json")).unwrap(),
    )
    .unwrap();
    let fresh = config.init(&Device::default());
    let (reloaded, report) =
        import_into(fresh, &Checkpoint::open(&out).unwrap(), Layout::Native, "").unwrap();
    report.strict().unwrap();
    let a = stpi_model::import::export::collect_parameters(original.as_ref(), "");
    let b = stpi_model::import::export::collect_parameters(&reloaded, "");
    assert_eq!(a, b);
}

/// Imported, written under the same layout's published names, and imported again: every
/// parameter comes back bit for bit, with no key missing or unexpected.
#[test]
fn published_layouts_round_trip_bit_exactly() {
    let device = Device::default();
    for (layout, dir, file, model_config) in [
        (
            Layout::PaliGemma,
            "paligemma",
            "model.safetensors.index.json",
            None,
        ),
        (
            Layout::Pi05,
            "pi05",
            "model.safetensors",
            Some("stpi_model.json"),
        ),
        (Layout::Dinov2, "dinov2", "model.safetensors", None),
    ] {
        let model = strict_import(layout, dir, model_config);
        let out = tempdir().join(format!("published-{dir}"));
        std::fs::create_dir_all(&out).unwrap();
        let report = model
            .publish(layout, &out.join("model.safetensors"))
            .unwrap();
        assert!(report.left_out.is_empty(), "{layout}: {report}");
        // The hub file's names, less only the one tensor no model here has (π0.5's unused
        // expert LM head).
        let hub = Checkpoint::open(&fixture(dir).join(file)).unwrap();
        let published = Checkpoint::open(&out.join("model.safetensors")).unwrap();
        let missing: Vec<_> = hub.keys().filter(|k| published.get(k).is_none()).collect();
        let expected: &[&str] = match layout {
            Layout::Pi05 => &["paligemma_with_expert.gemma_expert.lm_head.weight"],
            _ => &[],
        };
        assert_eq!(missing, expected, "{layout}");
        assert_eq!(
            published.keys().count(),
            hub.keys().count() - expected.len()
        );
        for side_file in ["config.json", "stpi_model.json"] {
            let from = fixture(dir).join(side_file);
            if from.exists() {
                std::fs::copy(&from, out.join(side_file)).unwrap();
            }
        }
        let config = model_config.map(|c| out.join(c));
        let (reloaded, import_report) =
            import(layout, &out, config.as_deref(), &device).unwrap_or_else(|e| panic!("{e}"));
        import_report
            .strict()
            .unwrap_or_else(|e| panic!("{layout}: {e}"));
        assert_eq!(parameters(&model), parameters(&reloaded), "{layout}");
    }
}

fn parameters(model: &Imported) -> std::collections::BTreeMap<String, (Vec<usize>, Vec<u8>)> {
    use stpi_model::import::export::collect_parameters;
    match model {
        Imported::PaliGemma(m) => collect_parameters(m.as_ref(), ""),
        Imported::Pi05(m) => collect_parameters(m.as_ref(), ""),
        Imported::Dinov2(m) => collect_parameters(m.as_ref(), ""),
        Imported::Gemma(m) => collect_parameters(m.as_ref(), ""),
        Imported::Siglip(m) => collect_parameters(m.as_ref(), ""),
    }
}

fn tempdir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "stpi-convert-test-{}-{:?}",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn convert(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-convert"))
        .args(args)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), text)
}

#[test]
fn cli_imports_with_a_forward_pass_and_refuses_bad_input() {
    let pi05 = fixture("pi05");
    let config = pi05.join("stpi_model.json");
    let (ok, text) = convert(&[
        "import",
        "--layout",
        "pi05",
        pi05.to_str().unwrap(),
        "--model-config",
        config.to_str().unwrap(),
        "--forward",
    ]);
    assert!(ok, "{text}");
    assert!(
        text.contains("0 missing, 0 unexpected") && text.contains("forward:"),
        "{text}"
    );

    // A checkpoint whose shapes do not fit the model: named key, expected and found shapes.
    let vggt = fixture("vggt");
    let (ok, text) = convert(&["import", "--layout", "vggt", vggt.to_str().unwrap()]);
    assert!(!ok);
    assert!(
        text.contains("aggregator.patch_embed.cls_token")
            && text.contains("[1, 1, 32]")
            && text.contains("[1, 1, 1024]"),
        "{text}"
    );

    // The wrong layout for a checkpoint: every key is unexpected and the import fails.
    let (ok, text) = convert(&[
        "import",
        "--layout",
        "dinov2",
        vggt.to_str().unwrap(),
        "--model-config",
        vggt.join("stpi_model.json").to_str().unwrap(),
    ]);
    assert!(!ok && text.contains("unexpected"), "{text}");

    // A truncated file and a missing one.
    let dir = tempdir();
    let truncated = dir.join("model.safetensors");
    let bytes = std::fs::read(fixture("dinov2").join("model.safetensors")).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let (ok, text) = convert(&["inspect", truncated.to_str().unwrap()]);
    assert!(
        !ok && text.contains("not a valid safetensors file") && text.contains("model.safetensors"),
        "{text}"
    );
    let (ok, text) = convert(&["inspect", dir.join("absent.safetensors").to_str().unwrap()]);
    assert!(!ok && text.contains("absent.safetensors"), "{text}");

    let (ok, text) = convert(&["import", "--layout", "pi0", pi05.to_str().unwrap()]);
    assert!(!ok && text.contains("expected one of"), "{text}");
}
