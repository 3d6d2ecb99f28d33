//! A trained checkpoint made ready to act and to be measured: the model with its tokenizer and
//! action statistics, checked against each other and against the model, plus the two things
//! that inference adds to training's forward pass — greedy caption decoding (SPEC §3.5:
//! captions are teacher-forced in training, "decoded greedily at inference") and the inverse of
//! the action normalisation (SPEC §3.9).
//!
//! One plan from one window is [`act`]; its uses: [`rollout`], the paper's rolling-horizon execution over one episode
//! (`stpi-infer`), [`metrics`], the figures over a dataset (`stpi-eval`), and live windows
//! ([`act::LiveWindow`], `stpi-serve`).

pub mod act;
pub mod metrics;
pub mod rollout;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::tensor::{Device, Int, Tensor, TensorData};
use stpi_config::StateInput;
use stpi_data::actions::ACTION_REAL_DIM;
use stpi_data::config::SourceConfig;
use stpi_data::loader::LoaderConfig;
use stpi_data::normalize::DimStats;
use stpi_data::sample::SampleConfig;
use stpi_data::source::{EpisodeSource, SampleSource};
use stpi_data::tokenize::TextTokenizer;
use stpi_model::dual_generator::Generators;
use stpi_model::groups::ALL_GROUPS;
use stpi_model::prompts::PromptMask;
use stpi_model::stpi::{Observations, Plan, StPi, TextInputs};

use crate::batch::BatchBuilder;
use crate::checkpoint;
use crate::config::Normalization;
use crate::error::TrainError;
use crate::precision::{self, Dtype, Precision};
use crate::trained::Trained;

/// How to open a checkpoint. `prompt_mask` and `generators` change how a trained model runs
/// without changing its parameters, so they can be flipped on a checkpoint at inference time
/// (the paper's mask and generator ablations); K and `observation` change what the model was
/// trained on and are set in the training config's `[model]` table instead.
#[derive(Clone, Debug)]
pub struct OpenOptions {
    pub prompt_mask: Option<PromptMask>,
    pub generators: Option<Generators>,
    /// The folder training ran in: relative paths in the checkpoint's config (tokenizer,
    /// datasets) are resolved against it. `None`: the current folder.
    pub root: Option<PathBuf>,
    /// Every weight stored, and activations computed, in this dtype instead of the run's
    /// `[precision]`.
    pub precision: Option<Dtype>,
    /// The device's backend default, for the fields the run's `[precision]` leaves unset.
    pub default_precision: Precision,
    /// The moving average of the weights where the checkpoint has one (`[ema]`), else the raw
    /// weights. Default: true.
    pub ema: bool,
}

impl Default for OpenOptions {
    fn default() -> Self {
        OpenOptions {
            prompt_mask: None,
            generators: None,
            root: None,
            precision: None,
            default_precision: Precision::default(),
            ema: true,
        }
    }
}

pub struct Policy {
    pub trained: Trained,
    /// Loader batches → model tensors, with the checkpoint's tokenizer and action statistics.
    pub builder: BatchBuilder,
}

impl Policy {
    /// Opens a run folder (its latest checkpoint) or a checkpoint folder: verified against its
    /// checksums, its `config.toml` and `norm_stats.json` parsed and checked against the model,
    /// and the tokenizer its config names opened and checked against the vocabulary.
    pub fn open(path: &Path, device: &Device, options: &OpenOptions) -> Result<Self, TrainError> {
        if !path.exists() {
            return Err(TrainError::NoCheckpoint {
                path: path.to_path_buf(),
            });
        }
        let mut trained = Trained::load(path, device, options.ema)?;
        // Nothing trains at inference: every group is stored as the run stored its frozen ones,
        // which halves a paper-scale policy's weights in bf16.
        let precision = match options.precision {
            Some(dtype) if !precision::runs(dtype, device) => {
                return Err(TrainError::UnsupportedPrecision {
                    config: None,
                    fields: dtype.name().into(),
                });
            }
            Some(dtype) => Precision::uniform(dtype),
            None => {
                let table = &trained.config.precision;
                if let Some(fields) = table.unsupported_on(options.default_precision, device) {
                    return Err(TrainError::UnsupportedPrecision {
                        config: Some(trained.dir.join(checkpoint::CONFIG)),
                        fields,
                    });
                }
                table.resolve(options.default_precision)
            }
        };
        trained.model = precision::apply(trained.model, &ALL_GROUPS, precision);
        if let Some(root) = &options.root {
            let data = &mut trained.config.data;
            data.tokenizer = data.tokenizer.as_ref().map(|t| root.join(t));
            for source in &mut data.sources {
                *source = source.resolved(root);
            }
        }
        let norm_path = trained.dir.join(checkpoint::NORM_STATS);
        let action_stats = trained.norm_stats.norm_stats.get("actions").cloned();
        if let Some(stats) = &action_stats {
            check_action_stats(&norm_path, stats)?;
        }
        let config_path = trained.dir.join(checkpoint::CONFIG);
        let Some(tokenizer_path) = &trained.config.data.tokenizer else {
            return Err(TrainError::NoTokenizer {
                config: config_path,
            });
        };
        let tokenizer =
            TextTokenizer::open(tokenizer_path).map_err(|source| TrainError::CheckpointInput {
                config: config_path.clone(),
                field: "data.tokenizer".into(),
                source: Box::new(source),
            })?;
        let vocab = trained.model_config.llm.vocab_size.unwrap_or(0);
        if tokenizer.vocab_size() > vocab {
            return Err(TrainError::Vocabulary {
                config: config_path,
                tokenizer: tokenizer_path.clone(),
                tokens: tokenizer.vocab_size(),
                vocab,
            });
        }
        if let Some(mode) = options.prompt_mask {
            trained.model.config.prompt_mask = mode;
            trained.model_config.prompt_mask = mode;
        }
        if let Some(generators) = options.generators {
            trained.model.config.generators = generators;
            trained.model_config.generators = generators;
        }
        let builder = BatchBuilder {
            config: trained.model_config.clone(),
            tokenizer,
            action_stats,
            state_stats: state_stats(&trained, &norm_path)?,
            normalization: trained.config.data.normalization,
        };
        Ok(Policy { trained, builder })
    }

    pub fn model(&self) -> &StPi {
        &self.trained.model
    }

    /// The checkpoint's `norm_stats.json`, for messages.
    pub fn norm_stats_path(&self) -> PathBuf {
        self.trained.dir.join(checkpoint::NORM_STATS)
    }

    /// The action statistics, or a refusal naming `norm_stats.json` for a checkpoint trained
    /// without actions (stages 1 and 2 on data without robots).
    pub fn action_stats(&self) -> Result<&DimStats, TrainError> {
        self.builder
            .action_stats
            .as_ref()
            .ok_or_else(|| TrainError::NoActionStats {
                norm_stats: self.norm_stats_path(),
            })
    }

    /// A normalised action row (model units) back to action units, in place; the padding dims
    /// beyond the statistics pass through.
    pub fn denormalize(&self, stats: &DimStats, row: &mut [f32]) {
        match self.builder.normalization {
            Normalization::Quantile => stats.quantile_denormalize(row),
            Normalization::Zscore => stats.zscore_denormalize(row),
        }
    }

    /// The sample shape the model was trained on (W, stride, K, H, action width).
    pub fn sample_config(&self) -> SampleConfig {
        let shape = self.trained.model_config.sample_shape();
        self.trained.config.data.sample_config(&shape)
    }

    /// Image size and views as the loader produced them in training.
    pub fn loader_config(&self, batch_size: usize) -> LoaderConfig {
        let shape = self.trained.model_config.sample_shape();
        LoaderConfig {
            batch_size,
            workers: 1,
            prefetch: 1,
            ..self
                .trained
                .config
                .data
                .loader_config(self.trained.config.seed, &shape)
        }
    }

    /// The checkpoint config's `data.sources`.
    pub fn sources(&self) -> &[SourceConfig] {
        &self.trained.config.data.sources
    }

    /// Episode source `index` of the checkpoint's config, with range and kind checked.
    pub fn episode_source(&self, index: usize) -> Result<EpisodeSource, TrainError> {
        let config = self.trained.dir.join(checkpoint::CONFIG);
        let sources = self.sources();
        let paths = || sources.iter().map(|s| s.path().to_path_buf()).collect();
        let source = sources.get(index).ok_or_else(|| TrainError::SourceIndex {
            index,
            config: config.clone(),
            sources: paths(),
        })?;
        let opened = source
            .open_episodes()
            .map_err(|e| source_error(&config, index, e))?;
        opened.ok_or_else(|| TrainError::NoEpisodes {
            index,
            sources: paths(),
        })
    }
}

/// Every source of `sources` opened for sampling, with errors naming the config field.
pub fn open_sources(
    sources: &[SourceConfig],
    config: &Path,
) -> Result<Vec<Arc<dyn SampleSource>>, TrainError> {
    sources
        .iter()
        .enumerate()
        .map(|(i, s)| s.open().map_err(|e| source_error(config, i, e)))
        .collect()
}

fn source_error(config: &Path, index: usize, source: stpi_data::DataError) -> TrainError {
    TrainError::CheckpointInput {
        config: config.to_path_buf(),
        field: format!("data.sources[{index}]"),
        source: Box::new(source),
    }
}

/// The state statistics of a checkpoint trained with `[model] state = "tokens"` (`None`
/// otherwise), finite wherever they are used.
fn state_stats(trained: &Trained, path: &Path) -> Result<Option<DimStats>, TrainError> {
    if trained.config.model.state() == StateInput::None {
        return Ok(None);
    }
    let bad = |message: String| TrainError::Io {
        path: path.to_path_buf(),
        message,
    };
    let stats = trained.norm_stats.norm_stats.get("state").ok_or_else(|| {
        bad(
            "no \"state\" entry, which a checkpoint trained with [model] state = \"tokens\" needs"
                .into(),
        )
    })?;
    let values = [&stats.mean, &stats.std, &stats.q01, &stats.q99];
    if !values.iter().all(|v| v.iter().all(|x| x.is_finite())) {
        return Err(bad("\"state\" has non-finite statistics".into()));
    }
    Ok(Some(stats.clone()))
}

/// Statistics that can be inverted: one finite value per real action dim, std ≥ 0,
/// q01 ≤ q99. (`Trained::load` has checked that the four vectors agree in length.)
fn check_action_stats(path: &Path, stats: &DimStats) -> Result<(), TrainError> {
    let bad = |message: String| TrainError::Io {
        path: path.to_path_buf(),
        message,
    };
    if stats.mean.len() != ACTION_REAL_DIM {
        return Err(bad(format!(
            "\"actions\" has {} dims; expected the {ACTION_REAL_DIM} real action dims of SPEC \
             §3.9 (Δx, Δθ, gripper, Δt)",
            stats.mean.len()
        )));
    }
    for d in 0..ACTION_REAL_DIM {
        let (mean, std, lo, hi) = (stats.mean[d], stats.std[d], stats.q01[d], stats.q99[d]);
        if ![mean, std, lo, hi].iter().all(|v| v.is_finite()) || std < 0.0 || lo > hi {
            return Err(bad(format!(
                "\"actions\" dim {d} has mean {mean}, std {std}, q01 {lo}, q99 {hi}; expected \
                 finite values with std ≥ 0 and q01 ≤ q99"
            )));
        }
    }
    Ok(())
}

/// Captions decoded greedily, with the plan and head outputs of the same observation.
pub struct Decoded {
    /// The plan of the first decoding pass. Captions are attended only by later tokens of the
    /// same caption (SPEC §3.5), so the prefix, the prompt blocks and everything the action
    /// expert reads are identical in every pass: this plan serves the heads and the sampler.
    pub plan: Plan,
    /// [batch · K · caption_tokens]: decoded ids up to and including EOS, PAD after.
    pub ids: Vec<u32>,
    /// Same layout: true for the decoded tokens (EOS included).
    pub valid: Vec<bool>,
    /// [batch · K]: whether the caption ended with EOS within its slots.
    pub ended: Vec<bool>,
    /// [batch · K · 6]: box centre and size in metres, as reported (sizes ≥ 0).
    pub spatial: Vec<f32>,
    /// [batch · K]: remaining duration in seconds.
    pub temporal: Vec<f32>,
}

/// Greedy decoding of all K captions at once: pass i runs the VLM with the tokens decoded so
/// far (slots ≥ i invalid) and takes the argmax of caption slot i's logits. Caption k's token
/// i + 1 is predicted from its token i (SPEC §3.6), and captions do not see each other, so the
/// K captions decode independently; a caption stops at EOS. At most `caption_tokens` VLM
/// forwards; the model has no incremental KV decoding, so each pass reruns the sequence.
pub fn decode_greedy(
    model: &StPi,
    observations: &Observations,
    text: &TextInputs,
    eos: u32,
    pad: u32,
) -> Decoded {
    let [batch, k, c] = text.caption_ids.dims();
    let device = text.caption_ids.device();
    let mut ids = vec![pad; batch * k * c];
    let mut valid = vec![false; batch * k * c];
    // Without decomposition the model has no captions to decode: one pass for the plan.
    let mut ended = vec![!model.config.decomposition; batch * k];
    let mut first: Option<(Plan, Vec<f32>, Vec<f32>)> = None;
    for i in 0..c {
        if i > 0 && ended.iter().all(|&e| e) {
            break;
        }
        let ids_i64: Vec<i64> = ids.iter().map(|&t| i64::from(t)).collect();
        let inputs = TextInputs {
            instruction_ids: text.instruction_ids.clone(),
            caption_ids: Tensor::<3, Int>::from_data(
                TensorData::new(ids_i64, [batch, k, c]),
                &device,
            ),
            prefix_valid: text.prefix_valid.clone(),
            caption_valid: valid.clone(),
        };
        let plan = model.plan(observations, inputs);
        let readout = model.readout(&plan);
        // [b, K, C, vocab] → slot i → [b, K, 1, 1]
        let next: Vec<i64> = readout
            .caption_logits
            .clone()
            .narrow(2, i, 1)
            .argmax(3)
            .into_data()
            .iter::<i64>()
            .collect();
        for (p, &token) in next.iter().enumerate() {
            if ended[p] {
                continue;
            }
            let token = token as u32;
            ids[p * c + i] = token;
            valid[p * c + i] = true;
            ended[p] = token == eos;
        }
        if first.is_none() {
            let boxes = to_vec(readout.reported_boxes());
            first = Some((plan, boxes, to_vec(readout.temporal)));
        }
    }
    let (plan, spatial, temporal) = first.expect("caption_tokens ≥ 1 (validated)");
    Decoded {
        plan,
        ids,
        valid,
        ended,
        spatial,
        temporal,
    }
}

/// A float tensor's values, row-major.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().iter::<f32>().collect()
}
