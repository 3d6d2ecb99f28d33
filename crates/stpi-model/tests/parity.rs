//! Numerical parity with HF transformers.
//!
//! Every `.safetensors` file in `tests/fixtures/parity/` (written by transformers 5.0.0), in its
//! subfolders (`transformers-5.27.1/`: the newest release, whose `state_dict()` and
//! `save_pretrained` renamed modules) and in `$STPI_PARITY_DIR`, if set, holds a small random-weight HF model (`param.<HF key>`), its inputs (`input.*`) and the
//! outputs HF computed (`output.*`), with the model class in metadata `kind` and its
//! `config.to_dict()` in `config` (see `scripts/make_parity_fixtures.py`). The model is built
//! from that config, loaded through the same import path real checkpoints use (no missing or
//! unexpected key allowed), run, and compared: max |ours − HF| ≤ 1e-4 in f32.

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Int, Tensor, TensorData};
use stpi_model::attention::causal_visibility;
use stpi_model::dinov2::Dinov2Config;
use stpi_model::gemma::GemmaConfig;
use stpi_model::import::{Checkpoint, Layout, import_into};
use stpi_model::paligemma::PaliGemmaConfig;
use stpi_model::siglip::SiglipConfig;

const TOLERANCE: f32 = 1e-4;

fn fixture_files() -> Vec<PathBuf> {
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/parity");
    let extra = std::env::var_os("STPI_PARITY_DIR").map(PathBuf::from);
    // This binary carried to another machine (`scripts/gpu_check.sh`) finds no checkout where
    // it was built: STPI_PARITY_DIR then names the committed fixtures, which are read once.
    let mut dirs = Vec::new();
    if committed.is_dir() || extra.is_none() {
        dirs.push(committed);
    }
    if let Some(extra) = extra {
        let canonical = |d: &Path| d.canonicalize().ok();
        if !dirs.iter().any(|d| canonical(d) == canonical(&extra)) {
            dirs.push(extra);
        }
    }
    let mut files = Vec::new();
    while let Some(dir) = dirs.pop() {
        let entries = std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        for entry in entries {
            let path = entry.expect("readable directory entry").path();
            if path.is_dir() {
                dirs.push(path);
            } else if path.extension().is_some_and(|e| e == "safetensors") {
                files.push(path);
            }
        }
    }
    files.sort();
    files
}

fn float_input<const D: usize>(file: &Checkpoint, key: &str, device: &Device) -> Tensor<D> {
    let (values, shape) = file.read_f32(key).unwrap_or_else(|e| panic!("{e}"));
    Tensor::from_data(TensorData::new(values, shape), device)
}

fn int_input<const D: usize>(file: &Checkpoint, key: &str, device: &Device) -> Tensor<D, Int> {
    let (values, shape) = file.read_i64(key).unwrap_or_else(|e| panic!("{e}"));
    Tensor::from_data(TensorData::new(values, shape), device)
}

/// The fixture's `input.position_ids`, or HF's default 0..seq for every row.
fn positions_or_arange(
    file: &Checkpoint,
    batch: usize,
    seq: usize,
    device: &Device,
) -> Tensor<2, Int> {
    if file.get("input.position_ids").is_some() {
        return int_input(file, "input.position_ids", device);
    }
    Tensor::<1, Int>::arange(0..seq as i64, device)
        .unsqueeze::<2>()
        .expand([batch, seq])
}

fn max_abs_diff<const D: usize>(ours: Tensor<D>, reference: Tensor<D>) -> f32 {
    assert_eq!(ours.dims(), reference.dims(), "output shapes differ");
    (ours - reference).abs().max().into_scalar()
}

/// Loads `param.*` of the fixture into `module` through `layout`, insisting on a complete import.
fn load<M: burn::module::Module>(module: M, path: &Path, layout: Layout, scope: &str) -> M {
    let params = Checkpoint::open(path)
        .expect("fixture opens")
        .subtree("param.");
    let (module, report) =
        import_into(module, &params, layout, scope).unwrap_or_else(|e| panic!("{e}"));
    if let Err(e) = report.strict() {
        panic!("{}: {e}", path.display());
    }
    module
}

fn run_case(path: &Path, device: &Device) -> (String, f32) {
    let file = Checkpoint::open(path).unwrap_or_else(|e| panic!("{e}"));
    let meta = file.metadata();
    let kind = meta
        .get("kind")
        .unwrap_or_else(|| panic!("{}: no `kind` metadata", path.display()));
    let config: serde_json::Value =
        serde_json::from_str(&meta["config"]).expect("config metadata is JSON");
    let source = path.display().to_string();
    // Which transformers wrote it: the generator records the versions.
    let versions = meta.get("versions").map_or("", |v| v.as_str());
    let transformers = versions.rsplit("transformers ").next().unwrap_or("?");
    let label = format!(
        "{} ({kind}, transformers {transformers})",
        path.file_stem().unwrap_or_default().to_string_lossy()
    );
    let err = match kind.as_str() {
        "gemma" => {
            let cfg = GemmaConfig::from_hf(&config, &source).expect("gemma config");
            let model = load(cfg.init(device), path, Layout::Gemma, "llm.");
            let ids = int_input::<2>(&file, "input.input_ids", device);
            let [batch, seq] = ids.dims();
            let positions = positions_or_arange(&file, batch, seq, device);
            let logits = model.forward_lm(ids, causal_visibility(batch, seq, device), positions);
            max_abs_diff(logits, float_input(&file, "output.logits", device))
        }
        "siglip" => {
            let cfg = SiglipConfig::from_hf(&config, &source).expect("siglip config");
            let model = load(cfg.init(device), path, Layout::Siglip, "vision.");
            let out = model.forward(float_input(&file, "input.pixel_values", device));
            max_abs_diff(out, float_input(&file, "output.last_hidden_state", device))
        }
        "dinov2" => {
            let cfg = Dinov2Config::from_hf(&config, &source).expect("dinov2 config");
            let model = load(cfg.init(device), path, Layout::Dinov2, "geometry.encoder.");
            let out = model.forward(float_input(&file, "input.pixel_values", device));
            max_abs_diff(out, float_input(&file, "output.last_hidden_state", device))
        }
        "paligemma" => {
            let cfg = PaliGemmaConfig::from_hf(&config, &source).expect("paligemma config");
            let model = load(cfg.init(device), path, Layout::PaliGemma, "");
            let pixels = float_input::<4>(&file, "input.pixel_values", device);
            let (ids, shape) = file.read_i64("input.input_ids").expect("input_ids");
            let (batch, seq) = (shape[0], shape[1]);
            let (types, _) = file
                .read_i64("input.token_type_ids")
                .expect("token_type_ids");
            let positions = positions_or_arange(&file, batch, seq, device);
            let logits = model
                .forward_hf(&cfg, pixels, &ids, &types, positions)
                .unwrap_or_else(|e| panic!("{e}"));
            max_abs_diff(logits, float_input(&file, "output.logits", device))
        }
        other => panic!("{}: unknown fixture kind `{other}`", path.display()),
    };
    (label, err)
}

#[test]
fn every_fixture_matches_hf_transformers() {
    let device = Device::default();
    let files = fixture_files();
    assert!(!files.is_empty(), "no parity fixtures found");
    let mut failures = Vec::new();
    for path in &files {
        let (label, err) = run_case(path, &device);
        let verdict = if err <= TOLERANCE { "ok" } else { "FAIL" };
        println!("parity {label:<56} max |Δ| = {err:.3e}  {verdict}");
        if err > TOLERANCE {
            failures.push(label);
        }
    }
    assert!(
        failures.is_empty(),
        "parity above {TOLERANCE}: {failures:?}"
    );
}
