//! Datasets opened for sampling: the list of (episode, frame) pairs that make samples, and how to
//! build sample i. One kind for episode data (LeRobot, RLDS — with their sub-task sidecar) and
//! one for ScanNet; [`crate::sample`] decides what each sample holds.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::episode::Episode;
use crate::error::{DataError, Location, Result};
use crate::lerobot::LeRobotDataset;
use crate::rlds::{RecordRef, RldsDataset};
use crate::sample::{
    Sample, SampleConfig, assemble, assemble_scene, grounding_index, sample_frames,
};
use crate::scannet::ScanNetDataset;
use crate::sidecar::{Subtask, SubtaskSidecar};
use crate::subtasks::{SubtaskMode, read_sidecar, whole_episode};

pub trait SampleSource: Send + Sync {
    /// The dataset's root, for messages.
    fn root(&self) -> &Path;
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Sample `i` and the episode whose views hold its pixels.
    fn sample(&self, i: usize, config: &SampleConfig) -> Result<(Sample, Arc<Episode>)>;
}

/// The episode readers behind an [`EpisodeSource`].
// One reader per source, never in a collection: boxing the larger variant would buy nothing.
#[allow(clippy::large_enum_variant)]
pub enum EpisodeReader {
    LeRobot(LeRobotDataset),
    Rlds(RldsDataset, Vec<RecordRef>),
}

impl EpisodeReader {
    pub fn root(&self) -> &Path {
        match self {
            EpisodeReader::LeRobot(d) => &d.root,
            EpisodeReader::Rlds(d, _) => &d.root,
        }
    }

    /// Where the sub-task sidecar is unless a config names it (SPEC §5.1): one rule for
    /// `check`, `sample` and training, whether a folder or a single RLDS shard was given.
    pub fn default_sidecar(&self) -> PathBuf {
        self.root().join("meta/subtasks.jsonl")
    }

    pub fn count(&self) -> usize {
        match self {
            EpisodeReader::LeRobot(d) => d.episodes.len(),
            EpisodeReader::Rlds(_, refs) => refs.len(),
        }
    }

    /// The reader without views: its episodes hold the tables only ([`LeRobotDataset::without_views`]).
    pub fn without_views(self) -> Self {
        match self {
            EpisodeReader::LeRobot(d) => EpisodeReader::LeRobot(d.without_views()),
            EpisodeReader::Rlds(mut d, refs) => {
                d.config.views.clear();
                EpisodeReader::Rlds(d, refs)
            }
        }
    }

    /// Episode positions in groups that [`read_group`](Self::read_group) reads together
    /// ([`LeRobotDataset::shared_reads`]; an RLDS record is its own group).
    pub fn shared_reads(&self) -> Result<Vec<Vec<usize>>> {
        match self {
            EpisodeReader::LeRobot(d) => d.shared_reads(),
            EpisodeReader::Rlds(_, refs) => Ok((0..refs.len()).map(|p| vec![p]).collect()),
        }
    }

    /// Episodes `positions`, validated, in the order given.
    pub fn read_group(&self, positions: &[usize]) -> Result<Vec<Episode>> {
        let episodes = match self {
            EpisodeReader::LeRobot(d) => d.read_episodes_unvalidated(positions)?,
            EpisodeReader::Rlds(..) => positions
                .iter()
                .map(|&p| self.read_unvalidated(p))
                .collect::<Result<_>>()?,
        };
        episodes.into_iter().map(Episode::validated).collect()
    }

    pub fn read(&self, pos: usize) -> Result<Episode> {
        self.read_unvalidated(pos)?.validated()
    }

    pub fn read_unvalidated(&self, pos: usize) -> Result<Episode> {
        match self {
            EpisodeReader::LeRobot(d) => d.read_episode_unvalidated(pos),
            EpisodeReader::Rlds(d, refs) => {
                let r = refs.get(pos).copied().ok_or_else(|| {
                    DataError::invalid(
                        Location::at(&d.root),
                        format!("an episode position below {}", refs.len()),
                        pos.to_string(),
                    )
                })?;
                d.read_episode_unvalidated(r)
            }
        }
    }
}

/// Where an episode reader's sub-tasks come from: its sidecar, or each whole episode.
pub struct SubtaskSource(Option<SubtaskSidecar>);

impl SubtaskSource {
    /// `mode` says where the sub-tasks come from ([`crate::subtasks`]); `sidecar_path` is the
    /// sidecar's, default `<root>/meta/subtasks.jsonl`.
    pub fn read(
        reader: &EpisodeReader,
        sidecar_path: Option<PathBuf>,
        mode: SubtaskMode,
    ) -> Result<Self> {
        Ok(SubtaskSource(match mode {
            SubtaskMode::Sidecar => {
                let path = sidecar_path.unwrap_or_else(|| reader.default_sidecar());
                Some(read_sidecar(&path)?)
            }
            SubtaskMode::Episode => None,
        }))
    }

    /// The sub-tasks of `episode`, checked against its length.
    pub fn of(&self, episode: &Episode) -> Result<Vec<Subtask>> {
        match &self.0 {
            Some(sidecar) => {
                if let Some(first) = sidecar
                    .check_episode(&episode.key, episode.len())
                    .into_iter()
                    .next()
                {
                    return Err(first);
                }
                Ok(sidecar.get(&episode.key).unwrap_or_default().to_vec())
            }
            None => whole_episode(episode),
        }
    }
}

/// How many decoded episodes an [`EpisodeSource`] keeps: enough for the loader's workers to
/// share the episodes of neighbouring samples without holding a whole dataset.
const EPISODE_CACHE: usize = 16;

pub struct EpisodeSource {
    reader: EpisodeReader,
    /// Per episode position, its sidecar sub-tasks.
    subtasks: Vec<Vec<Subtask>>,
    /// (episode position, frame) per sample.
    index: Vec<(usize, usize)>,
    cache: Mutex<Vec<(usize, Arc<Episode>)>>,
}

impl EpisodeSource {
    /// Reads every episode once (validating it against its sub-tasks) to index the samples;
    /// `sidecar_path` and `mode` as [`SubtaskSource::read`] takes them.
    pub fn open(
        reader: EpisodeReader,
        sidecar_path: Option<PathBuf>,
        mode: SubtaskMode,
    ) -> Result<Self> {
        let source = SubtaskSource::read(&reader, sidecar_path, mode)?;
        let mut subtasks = Vec::new();
        let mut index = Vec::new();
        for pos in 0..reader.count() {
            let mine = source.of(&reader.read(pos)?)?;
            index.extend(sample_frames(&mine).map(|f| (pos, f)));
            subtasks.push(mine);
        }
        Ok(EpisodeSource {
            reader,
            subtasks,
            index,
            cache: Mutex::new(Vec::new()),
        })
    }

    pub fn episode_count(&self) -> usize {
        self.subtasks.len()
    }

    pub fn subtasks(&self, pos: usize) -> &[Subtask] {
        self.subtasks
            .get(pos)
            .map(Vec::as_slice)
            .unwrap_or_default()
    }

    /// Episode `pos`, shared with the loader's cache.
    pub fn episode(&self, pos: usize) -> Result<Arc<Episode>> {
        // A poisoned lock only means another worker panicked mid-update; the cache is still a
        // list of complete entries.
        let lock = || self.cache.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((_, e)) = lock().iter().find(|(p, _)| *p == pos) {
            return Ok(e.clone());
        }
        let episode = Arc::new(self.reader.read(pos)?);
        let mut cache = lock();
        if cache.len() >= EPISODE_CACHE {
            cache.remove(0);
        }
        cache.push((pos, episode.clone()));
        Ok(episode)
    }
}

impl SampleSource for EpisodeSource {
    fn root(&self) -> &Path {
        self.reader.root()
    }

    fn len(&self) -> usize {
        self.index.len()
    }

    fn sample(&self, i: usize, config: &SampleConfig) -> Result<(Sample, Arc<Episode>)> {
        let (pos, frame) = entry(&self.index, i, self.root())?;
        let episode = self.episode(pos)?;
        let sample = assemble(&episode, &self.subtasks[pos], frame, config)?;
        Ok((sample, episode))
    }
}

/// A ScanNet dataset opened for sampling: the (description, frame) pairs that make samples.
pub struct ScanNetSource {
    pub dataset: ScanNetDataset,
    /// (index into `dataset.descriptions`, position into its scene's `frames`).
    pub samples: Vec<(usize, usize)>,
    /// Descriptions with no sample: their object has no box (an excluded class, or no
    /// vertices) or no frame sees it.
    pub unused_descriptions: Vec<usize>,
}

impl ScanNetSource {
    pub fn open(dataset: ScanNetDataset) -> Self {
        let (samples, unused_descriptions) = grounding_index(&dataset);
        ScanNetSource {
            dataset,
            samples,
            unused_descriptions,
        }
    }
}

impl SampleSource for ScanNetSource {
    fn root(&self) -> &Path {
        &self.dataset.root
    }

    fn len(&self) -> usize {
        self.samples.len()
    }

    fn sample(&self, i: usize, config: &SampleConfig) -> Result<(Sample, Arc<Episode>)> {
        let (d, position) = entry(&self.samples, i, self.root())?;
        let description = &self.dataset.descriptions[d];
        let scene = &self.dataset.scenes[&description.scene_id];
        let fps = self.dataset.config.fps;
        let sample = assemble_scene(scene, description, position, fps, config)?;
        Ok((
            sample,
            Arc::new(scene.episode(fps, &description.description)),
        ))
    }
}

/// Entry `i` of a source's sample index.
fn entry(index: &[(usize, usize)], i: usize, root: &Path) -> Result<(usize, usize)> {
    index.get(i).copied().ok_or_else(|| {
        DataError::invalid(
            Location::at(root),
            format!("a sample index below {}", index.len()),
            i.to_string(),
        )
    })
}
