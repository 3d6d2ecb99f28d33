//! π0.5 against openpi's own JAX model (issue 18.1): `tests/fixtures/openpi/` holds a tiny
//! random π0.5 built and run by openpi (`scripts/make_openpi_fixtures.py`), its weights in the
//! layout openpi's JAX→PyTorch converter writes and in LeRobot's, and openpi's outputs for fixed
//! inputs. Both layouts go through `stpi-convert`'s import; the network must then give openpi's
//! velocity, sampled actions and flow loss.

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Int, Tensor, TensorData};
use stpi_cli::convert::{Imported, import};
use stpi_data::preprocess::siglip_normalize;
use stpi_model::import::{Checkpoint, Layout};
use stpi_model::pi05::{Pi05, Pi05Observation, Pi05Prefix, sincos_time_embedding};

const TOLERANCE: f32 = 1e-4;
/// openpi computes the time embedding in f32; rounded the same way ours is 1.3e-5 off (XLA's f32
/// sin/cos of angles up to 1571 rad), exact f64 angles are 8.2e-5 off, and that shifts the
/// velocity at t = 1 by 1.5e-4 in a 4-layer model. Tighter than [`TOLERANCE`] so that it fails.
const EMBEDDING_TOLERANCE: f32 = 3e-5;
/// `sample_actions(num_steps = …)` in the generator.
const SAMPLE_STEPS: usize = 3;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/openpi")
}

struct Reference {
    file: Checkpoint,
    device: Device,
}

impl Reference {
    fn open() -> Self {
        let path = fixtures().join("reference.safetensors");
        Self {
            file: Checkpoint::open(&path).unwrap_or_else(|e| panic!("{e}")),
            device: Device::default(),
        }
    }

    fn values(&self, key: &str) -> (Vec<f32>, Vec<usize>) {
        self.file.read_f32(key).unwrap_or_else(|e| panic!("{e}"))
    }

    fn flags(&self, key: &str) -> (Vec<bool>, Vec<usize>) {
        let (values, shape) = self.file.read_i64(key).unwrap_or_else(|e| panic!("{e}"));
        (values.into_iter().map(|v| v != 0).collect(), shape)
    }

    fn float<const D: usize>(&self, key: &str) -> Tensor<D> {
        let (values, shape) = self.values(key);
        Tensor::from_data(TensorData::new(values, shape), &self.device)
    }

    /// openpi's `Observation.from_dict` on uint8 images, through our own normalisation.
    fn observation(&self) -> Pi05Observation {
        let (pixels, shape) = self.values("images"); // [cams, b, h, w, 3], 0..255
        let [cams, batch, h, w, _] = shape[..] else {
            panic!("images: {shape:?}")
        };
        let images: Vec<Tensor<4>> = pixels
            .chunks(batch * h * w * 3)
            .map(|camera| {
                let mut chw: Vec<f32> = camera
                    .chunks(h * w * 3)
                    .flat_map(|hwc| (0..3).flat_map(move |c| hwc.iter().skip(c).step_by(3)))
                    .map(|v| v / 255.0)
                    .collect();
                siglip_normalize(&mut chw);
                Tensor::from_data(TensorData::new(chw, [batch, 3, h, w]), &self.device)
            })
            .collect();
        assert_eq!(images.len(), cams);
        let (masks, _) = self.flags("image_masks");
        let (ids, id_shape) = self.file.read_i64("tokens").unwrap();
        Pi05Observation {
            images,
            image_masks: masks.chunks(batch).map(<[bool]>::to_vec).collect(),
            tokens: Tensor::<2, Int>::from_data(TensorData::new(ids, id_shape), &self.device),
            token_mask: self.flags("token_mask").0,
        }
    }
}

fn imported(dir: &Path) -> Imported {
    let device = Device::default();
    let config = fixtures().join("stpi_model.json");
    let (model, report) =
        import(Layout::Pi05, dir, Some(&config), &device).unwrap_or_else(|e| panic!("{e}"));
    let layout_dir = dir.display();
    println!("{layout_dir}: {report}");
    report
        .strict()
        .unwrap_or_else(|e| panic!("{layout_dir}: {e}"));
    model
}

fn model(dir: &Path) -> Pi05 {
    let Imported::Pi05(model) = imported(dir) else {
        panic!("not a π0.5")
    };
    *model
}

fn max_abs_diff<const D: usize>(ours: Tensor<D>, openpi: Tensor<D>) -> f32 {
    assert_eq!(ours.dims(), openpi.dims());
    (ours - openpi).abs().max().into_scalar()
}

fn times(reference: &Reference, key: &str) -> Vec<f32> {
    reference.values(key).0
}

/// Every output of one layout, each within [`TOLERANCE`] of openpi.
fn matches_openpi(dir: &Path) {
    let reference = Reference::open();
    let model = model(dir);
    let layout_dir = dir.file_name().unwrap_or_default().to_string_lossy();
    let prefix: Pi05Prefix = model.embed_prefix(&reference.observation());

    let velocity = model.velocity(&prefix, reference.float("x_t"), &times(&reference, "time"));
    let cache = model.prefix_cache(&prefix);
    let batch = velocity.dims()[0];
    let velocity_t1 = model.cached_velocity(
        &prefix,
        &cache,
        reference.float("sample_noise"),
        &vec![1.0; batch],
    );
    let sampled = model.sample_actions(&prefix, reference.float("sample_noise"), SAMPLE_STEPS);
    let loss = model.flow_loss(
        &prefix,
        reference.float("loss_actions"),
        reference.float("loss_noise"),
        &times(&reference, "loss_time"),
    );
    let errors = [
        (
            "velocity",
            max_abs_diff(velocity, reference.float("velocity")),
        ),
        (
            "velocity_t1 (KV cache)",
            max_abs_diff(velocity_t1, reference.float("velocity_t1")),
        ),
        (
            "sample_actions",
            max_abs_diff(sampled, reference.float("sample_actions")),
        ),
        ("compute_loss", max_abs_diff(loss, reference.float("loss"))),
    ];
    for (name, err) in errors {
        println!("{layout_dir} {name}: max |ours − openpi| = {err:.3e}");
    }
    for (name, err) in errors {
        assert!(
            err < TOLERANCE,
            "{layout_dir} {name}: {err:e} ≥ {TOLERANCE:e}"
        );
    }
}

#[test]
fn time_embedding_matches_openpis_posemb_sincos() {
    let reference = Reference::open();
    let openpi: Tensor<2> = reference.float("time_embedding");
    let width = openpi.dims()[1];
    let ours = sincos_time_embedding(
        &times(&reference, "embedding_time"),
        width,
        4e-3,
        4.0,
        &reference.device,
    );
    let err = max_abs_diff(ours, openpi);
    println!("posemb_sincos: max |ours − openpi| = {err:.3e}");
    assert!(err < EMBEDDING_TOLERANCE, "{err:e}");
}

#[test]
fn openpi_pytorch_layout_matches_openpis_jax_model() {
    matches_openpi(&fixtures().join("openpi_pytorch"));
}

#[test]
fn lerobot_pi05_layout_matches_openpis_jax_model() {
    matches_openpi(&fixtures().join("lerobot_pi05"));
}

/// Issue 18.4: what `stpi-convert export --layout pi05` writes gives openpi's outputs again.
/// With `STPI_KEEP_EXPORT=<dir>` the file stays there, for `scripts/check_openpi_export.py` to
/// run it through openpi's own JAX model.
#[test]
fn the_exported_pi05_layout_matches_openpis_jax_model() {
    let keep = std::env::var_os("STPI_KEEP_EXPORT").map(PathBuf::from);
    let scratch = std::env::temp_dir().join(format!("stpi-openpi-export-{}", std::process::id()));
    let dir = keep
        .clone()
        .unwrap_or_else(|| scratch.join("exported_pi05"));
    std::fs::create_dir_all(&dir).unwrap();
    imported(&fixtures().join("openpi_pytorch"))
        .publish(Layout::Pi05, &dir.join("model.safetensors"))
        .unwrap();
    matches_openpi(&dir);
    if keep.is_none() {
        std::fs::remove_dir_all(scratch).unwrap();
    }
}
