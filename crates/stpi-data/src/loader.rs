//! The multi-threaded loader: sources mixed by weight, a per-epoch order that depends only on
//! the seed, worker threads that decode and preprocess batches ahead of the trainer, and a
//! cursor (epoch, position) that a checkpoint saves so a resumed run sees exactly the batches
//! it would have seen (SPEC §7).
//!
//! Batch b always holds the same samples whichever worker builds it; a reorder buffer hands
//! batches out in order, so thread timing never changes what the trainer sees.

use std::collections::BTreeMap;
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

use serde::{Deserialize, Serialize};

use crate::episode::Episode;
use crate::error::{DataError, Location, Result};
use crate::image_io::frames_rgb_from;
use crate::preprocess::resize_with_pad_into;
use crate::sample::{Sample, SampleConfig};
use crate::seed::{GOLDEN_GAMMA, SplitMix64};
use crate::source::SampleSource;
use crate::video::{Av1Options, Decoders};

/// How batches are built: from a config's `[data]` and the model's shape
/// ([`crate::config::DataConfig::loader_config`]).
#[derive(Debug, Clone, PartialEq)]
pub struct LoaderConfig {
    pub seed: u64,
    pub batch_size: usize,
    /// Worker threads decoding batches.
    pub workers: usize,
    /// Batches built ahead of the one being consumed.
    pub prefetch: usize,
    /// V: camera views per frame; sources with fewer views get black, masked images.
    pub views: usize,
    pub image_size: u32,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        LoaderConfig {
            seed: 0,
            batch_size: 8,
            workers: 2,
            prefetch: 4,
            views: 2,
            image_size: 224,
        }
    }
}

/// Where the loader is: batches are taken from epoch `epoch` starting at sample `position`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Cursor {
    pub epoch: u64,
    pub position: u64,
}

/// One loaded sample: targets plus its W·V preprocessed images.
#[derive(Debug, Clone)]
pub struct LoadedSample {
    pub sample: Sample,
    /// Index of the source in the mixture.
    pub source: usize,
    /// [W, V, 3, S, S] in [0, 1], frames oldest → current, views in config order.
    pub images: Vec<f32>,
    /// [V]: false for views the source does not have.
    pub view_mask: Vec<bool>,
}

#[derive(Debug, Clone)]
pub struct Batch {
    pub samples: Vec<LoadedSample>,
    /// The cursor to save after this batch has been trained on.
    pub cursor: Cursor,
}

/// The draws of one (seed, epoch, stream): a [`SplitMix64`] from the packed coordinates.
struct Rng(SplitMix64);

impl Rng {
    fn new(seed: u64, epoch: u64, stream: u64) -> Self {
        let mut r =
            SplitMix64::new(seed ^ epoch.wrapping_mul(GOLDEN_GAMMA) ^ stream.rotate_left(32));
        r.next_u64();
        Rng(r)
    }

    fn unit(&mut self) -> f64 {
        self.0.unit()
    }

    fn below(&mut self, n: usize) -> usize {
        (self.unit() * n as f64) as usize
    }
}

/// Sources with their mixing weights.
pub struct Mixture {
    pub sources: Vec<(Arc<dyn SampleSource>, f64)>,
}

impl Mixture {
    fn usable(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.sources.len())
            .filter(|&s| !self.sources[s].0.is_empty() && self.sources[s].1 > 0.0)
    }

    /// An epoch is as many samples as the sources with a positive weight hold together.
    pub fn epoch_len(&self) -> usize {
        self.usable().map(|s| self.sources[s].0.len()).sum()
    }

    /// The epoch's (source, sample) order: each position picks a source with probability
    /// proportional to its weight and takes that source's next sample from its own shuffled
    /// order (wrapping around, so a heavily weighted small source repeats).
    pub fn epoch_order(&self, seed: u64, epoch: u64) -> Vec<(usize, usize)> {
        let perms: Vec<Vec<usize>> = self
            .sources
            .iter()
            .enumerate()
            .map(|(s, (src, _))| {
                let mut p: Vec<usize> = (0..src.len()).collect();
                let mut rng = Rng::new(seed, epoch, s as u64 + 1);
                for i in (1..p.len()).rev() {
                    p.swap(i, rng.below(i + 1));
                }
                p
            })
            .collect();
        let usable: Vec<usize> = self.usable().collect();
        let total: f64 = usable.iter().map(|&s| self.sources[s].1).sum();
        let mut next = vec![0usize; self.sources.len()];
        let mut rng = Rng::new(seed, epoch, 0);
        let mut order = Vec::with_capacity(self.epoch_len());
        for _ in 0..self.epoch_len() {
            let mut x = rng.unit() * total;
            // Rounding can leave x just above 0 after the last source: it then wins.
            let Some(&s) = usable
                .iter()
                .find(|&&s| {
                    x -= self.sources[s].1;
                    x < 0.0
                })
                .or(usable.last())
            else {
                break;
            };
            order.push((s, perms[s][next[s] % perms[s].len()]));
            next[s] += 1;
        }
        order
    }
}

/// Builds one loaded sample: targets, then every window frame of every view, preprocessed.
pub fn load_sample(
    source: &dyn SampleSource,
    index: usize,
    sample_config: &SampleConfig,
    loader: &LoaderConfig,
) -> Result<(Sample, Vec<f32>, Vec<bool>)> {
    let mut decoders = Decoders::new(Av1Options::default());
    load_sample_from(source, index, sample_config, loader, &mut decoders)
}

/// [`load_sample`] through a worker's open `decoders` (the same sample, often less decoding).
fn load_sample_from(
    source: &dyn SampleSource,
    index: usize,
    sample_config: &SampleConfig,
    loader: &LoaderConfig,
    decoders: &mut Decoders,
) -> Result<(Sample, Vec<f32>, Vec<bool>)> {
    let (sample, episode) = source.sample(index, sample_config)?;
    let (images, view_mask) = window_from(&episode, &sample.window_frames, loader, decoders)?;
    Ok((sample, images, view_mask))
}

/// The pixels of window frames `frames` of `episode` as a sample holds them: [W, V, 3, S, S]
/// in [0, 1], and [V] true for the views the episode has (the rest stay black). Inference
/// uses it to observe any frame, covered by a sub-task or not, exactly as training did.
pub fn load_window(
    episode: &Episode,
    frames: &[usize],
    loader: &LoaderConfig,
) -> Result<(Vec<f32>, Vec<bool>)> {
    window_from(
        episode,
        frames,
        loader,
        &mut Decoders::new(Av1Options::default()),
    )
}

fn window_from(
    episode: &Episode,
    frames: &[usize],
    loader: &LoaderConfig,
    decoders: &mut Decoders,
) -> Result<(Vec<f32>, Vec<bool>)> {
    let s = loader.image_size as usize;
    let per_image = 3 * s * s;
    let w = frames.len();
    let mut images = vec![0.0f32; w * loader.views * per_image];
    let mut view_mask = vec![false; loader.views];
    let at = Location::at(&episode.source).episode(episode.key.clone());
    for (v, view) in episode.views.iter().take(loader.views).enumerate() {
        view_mask[v] = true;
        let view_at = at.clone().field(view.name.clone());
        let decoded = frames_rgb_from(&view.frames, &view_at, frames, decoders)?;
        for (f, img) in decoded.iter().enumerate() {
            let o = (f * loader.views + v) * per_image;
            resize_with_pad_into(img, loader.image_size, &mut images[o..o + per_image]);
        }
    }
    Ok((images, view_mask))
}

struct Shared {
    /// Next batch number a worker may take, and finished batches not yet handed out.
    state: Mutex<State>,
    changed: Condvar,
}

struct State {
    next_to_build: u64,
    next_to_hand_out: u64,
    done: BTreeMap<u64, Result<Batch>>,
    stop: bool,
    /// Per epoch, its order (the current and the next epoch at most).
    orders: BTreeMap<u64, Arc<Vec<(usize, usize)>>>,
}

pub struct Loader {
    shared: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
}

impl Loader {
    /// Starts the workers at `cursor`. Batches never straddle epochs; an epoch's last partial
    /// batch is dropped, so every batch has `batch_size` samples.
    pub fn start(
        mixture: Mixture,
        sample_config: SampleConfig,
        config: LoaderConfig,
        cursor: Cursor,
    ) -> Result<Self> {
        sample_config.validate()?;
        let bad = |field: &str, expected: &str, found: String| {
            Err(DataError::invalid(
                Location::at("<loader config>").field(field),
                expected,
                found,
            ))
        };
        if config.batch_size == 0 || config.workers == 0 || config.prefetch == 0 {
            return bad(
                "batch_size/workers/prefetch",
                "at least 1 each",
                format!(
                    "{}/{}/{}",
                    config.batch_size, config.workers, config.prefetch
                ),
            );
        }
        if let Some((_, w)) = mixture
            .sources
            .iter()
            .find(|(_, w)| !(w.is_finite() && *w >= 0.0))
        {
            return bad("weight", "a finite weight >= 0", w.to_string());
        }
        let per_epoch = (mixture.epoch_len() / config.batch_size) as u64;
        if per_epoch == 0 {
            return bad(
                "batch_size",
                "no more than the samples in the mixture",
                format!("{} > {} samples", config.batch_size, mixture.epoch_len()),
            );
        }
        if !cursor.position.is_multiple_of(config.batch_size as u64) {
            return bad(
                "cursor.position",
                "a multiple of batch_size",
                cursor.position.to_string(),
            );
        }
        let first = cursor.epoch * per_epoch + cursor.position / config.batch_size as u64;
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                next_to_build: first,
                next_to_hand_out: first,
                done: BTreeMap::new(),
                stop: false,
                orders: BTreeMap::new(),
            }),
            changed: Condvar::new(),
        });
        let mixture = Arc::new(mixture);
        let workers = (0..config.workers)
            .map(|_| {
                let (shared, mixture) = (shared.clone(), mixture.clone());
                let (sc, lc) = (sample_config.clone(), config.clone());
                std::thread::spawn(move || worker(&shared, &mixture, &sc, &lc, per_epoch))
            })
            .collect();
        Ok(Loader { shared, workers })
    }

    /// The next batch in order (blocking until a worker has built it).
    pub fn next_batch(&mut self) -> Result<Batch> {
        let mut state = lock(&self.shared.state);
        loop {
            let want = state.next_to_hand_out;
            if let Some(batch) = state.done.remove(&want) {
                state.next_to_hand_out += 1;
                self.shared.changed.notify_all();
                return batch;
            }
            state = self
                .shared
                .changed
                .wait(state)
                .unwrap_or_else(|p| p.into_inner());
        }
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        lock(&self.shared.state).stop = true;
        self.shared.changed.notify_all();
        for w in self.workers.drain(..) {
            // A worker that panicked has nothing left to clean up.
            let _ = w.join();
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // Workers never leave the state half-updated, so a poisoned lock is still consistent.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn worker(
    shared: &Shared,
    mixture: &Mixture,
    sample_config: &SampleConfig,
    config: &LoaderConfig,
    per_epoch: u64,
) {
    // Each worker keeps its files' decoders between batches: a window at or just after the
    // last one in a file continues from there.
    let mut decoders = Decoders::new(Av1Options::default());
    loop {
        let (b, order) = {
            let mut state = lock(&shared.state);
            while !state.stop
                && state.next_to_build >= state.next_to_hand_out + config.prefetch as u64
            {
                state = shared
                    .changed
                    .wait(state)
                    .unwrap_or_else(|p| p.into_inner());
            }
            if state.stop {
                return;
            }
            let b = state.next_to_build;
            state.next_to_build += 1;
            let epoch = b / per_epoch;
            let order = state
                .orders
                .entry(epoch)
                .or_insert_with(|| Arc::new(mixture.epoch_order(config.seed, epoch)))
                .clone();
            // Older epochs can go: every batch before the one being handed out is built.
            let oldest = state.next_to_hand_out / per_epoch;
            state.orders.retain(|&e, _| e >= oldest);
            (b, order)
        };
        let in_epoch = (b % per_epoch) as usize;
        let bs = config.batch_size;
        let batch = order[in_epoch * bs..(in_epoch + 1) * bs]
            .iter()
            .map(|&(s, i)| {
                let (sample, images, view_mask) = load_sample_from(
                    mixture.sources[s].0.as_ref(),
                    i,
                    sample_config,
                    config,
                    &mut decoders,
                )?;
                Ok(LoadedSample {
                    sample,
                    source: s,
                    images,
                    view_mask,
                })
            })
            .collect::<Result<Vec<_>>>()
            .map(|samples| {
                let next = b + 1;
                Batch {
                    samples,
                    cursor: Cursor {
                        epoch: next / per_epoch,
                        position: (next % per_epoch) * bs as u64,
                    },
                }
            });
        let mut state = lock(&shared.state);
        state.done.insert(b, batch);
        shared.changed.notify_all();
    }
}
