//! Action and state normalisation statistics (`norm_stats.json`, openpi's layout
//! `{"norm_stats": {"actions": {mean, std, q01, q99}, "state": {…}}}`) and the two
//! normalisations of SPEC §3.9: quantile (π0.5: q01/q99 → [−1, 1]) and z-score.

use std::collections::BTreeMap;
use std::num::NonZeroUsize;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;

use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use crate::actions::{ACTION_REAL_DIM, action_at};
use crate::config::{DataConfig, Normalization};
use crate::episode::Episode;
use crate::error::{DataError, Location, Result, parse_json, read_text};
use crate::sidecar::Subtask;
use crate::source::{EpisodeReader, SubtaskSource};

/// Added to the denominators, as openpi does, so a constant dimension does not divide by zero.
const EPS: f64 = 1e-6;

/// Below this spread a dimension is "near-constant": quantile normalisation would multiply its
/// noise by more than 1/spread and training diverges (openpi's README troubleshooting).
pub const MIN_SPREAD: f64 = 1e-4;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DimStats {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub q01: Vec<f64>,
    pub q99: Vec<f64>,
    /// Number of vectors the statistics came from.
    #[serde(default)]
    pub count: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NormStats {
    pub norm_stats: BTreeMap<String, DimStats>,
}

/// Vectors gathered column by column: 8 bytes per value and no allocation per vector, so the
/// exact statistics of a full DROID (about 27 M action steps × 8 dims, 1.7 GB) fit in memory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Columns {
    columns: Vec<Vec<f64>>,
}

impl Columns {
    /// Appends one vector; every vector has the first one's width.
    pub fn push(&mut self, row: &[f64]) {
        if self.columns.is_empty() {
            self.columns = vec![Vec::new(); row.len()];
        }
        debug_assert_eq!(row.len(), self.columns.len(), "vectors of one width");
        for (column, &v) in self.columns.iter_mut().zip(row) {
            column.push(v);
        }
    }

    /// Number of vectors.
    pub fn len(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Values per vector (0 before the first).
    pub fn width(&self) -> usize {
        self.columns.len()
    }
}

impl<R: AsRef<[f64]>> FromIterator<R> for Columns {
    fn from_iter<I: IntoIterator<Item = R>>(rows: I) -> Self {
        let mut columns = Columns::default();
        for row in rows {
            columns.push(row.as_ref());
        }
        columns
    }
}

/// Quantile with linear interpolation between ranks (numpy's default), by selection rather than
/// a sort; reorders `values`.
fn quantile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let pos = q * (values.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let (_, &mut a, above) = values.select_nth_unstable_by(lo, f64::total_cmp);
    if pos == lo as f64 {
        return a;
    }
    let b = above.iter().copied().min_by(f64::total_cmp).unwrap_or(a);
    a + (b - a) * (pos - lo as f64)
}

impl DimStats {
    /// Exact statistics of the gathered vectors.
    pub fn compute(mut data: Columns) -> Self {
        let count = data.len();
        let n = (count as f64).max(1.0);
        let dims = data.columns.len();
        let mut s = DimStats {
            mean: vec![0.0; dims],
            std: vec![0.0; dims],
            q01: vec![0.0; dims],
            q99: vec![0.0; dims],
            count: count as u64,
        };
        for (d, col) in data.columns.iter_mut().enumerate() {
            let mean = col.iter().sum::<f64>() / n;
            let var = col.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
            s.mean[d] = mean;
            s.std[d] = var.sqrt();
            s.q01[d] = quantile(col, 0.01);
            s.q99[d] = quantile(col, 0.99);
        }
        s
    }

    /// Dimensions whose q99 − q01 or std is below [`MIN_SPREAD`].
    pub fn near_constant(&self) -> Vec<usize> {
        (0..self.mean.len())
            .filter(|&d| self.q99[d] - self.q01[d] < MIN_SPREAD || self.std[d] < MIN_SPREAD)
            .collect()
    }

    /// (x − q01)/(q99 − q01 + ε)·2 − 1 on the first dims (padding dims pass through).
    pub fn quantile_normalize(&self, x: &mut [f32]) {
        for (d, v) in x.iter_mut().enumerate().take(self.mean.len()) {
            let (lo, hi) = (self.q01[d], self.q99[d]);
            *v = ((f64::from(*v) - lo) / (hi - lo + EPS) * 2.0 - 1.0) as f32;
        }
    }

    /// A state vector normalised as `normalization` says, in f64 so that its bins
    /// (`crate::state::discretize`) fall where openpi's float64 arithmetic puts them.
    pub fn normalize_state(&self, state: &[f64], normalization: Normalization) -> Vec<f64> {
        let dims = state.iter().enumerate().take(self.mean.len());
        dims.map(|(d, &v)| match normalization {
            Normalization::Quantile => {
                (v - self.q01[d]) / (self.q99[d] - self.q01[d] + EPS) * 2.0 - 1.0
            }
            Normalization::Zscore => (v - self.mean[d]) / (self.std[d] + EPS),
        })
        .chain(state.iter().skip(self.mean.len()).copied())
        .collect()
    }

    /// (x − mean)/(std + ε) on the first dims.
    pub fn zscore_normalize(&self, x: &mut [f32]) {
        for (d, v) in x.iter_mut().enumerate().take(self.mean.len()) {
            *v = ((f64::from(*v) - self.mean[d]) / (self.std[d] + EPS)) as f32;
        }
    }

    /// The inverse of [`quantile_normalize`](Self::quantile_normalize): model outputs back to
    /// action units (padding dims pass through).
    pub fn quantile_denormalize(&self, x: &mut [f32]) {
        for (d, v) in x.iter_mut().enumerate().take(self.mean.len()) {
            let (lo, hi) = (self.q01[d], self.q99[d]);
            *v = ((f64::from(*v) + 1.0) / 2.0 * (hi - lo + EPS) + lo) as f32;
        }
    }

    /// The inverse of [`zscore_normalize`](Self::zscore_normalize).
    pub fn zscore_denormalize(&self, x: &mut [f32]) {
        for (d, v) in x.iter_mut().enumerate().take(self.mean.len()) {
            *v = (f64::from(*v) * (self.std[d] + EPS) + self.mean[d]) as f32;
        }
    }
}

/// The vectors the statistics come from, over every episode source of a run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Gathered {
    /// The real action dims of every valid action step: each frame of a sub-task that has a
    /// next frame (the steps a chunk can contain).
    pub actions: Columns,
    /// The state of every frame that can be a sample's current frame (each frame of a
    /// sub-task). One `state` entry serves the whole run, as in openpi, so every source's
    /// state must have the width of the first.
    pub states: Columns,
}

/// One episode's share of [`Gathered`].
struct EpisodeVectors {
    /// The episode, for messages.
    at: Location,
    actions: Vec<[f64; ACTION_REAL_DIM]>,
    states: Vec<Vec<f64>>,
}

impl EpisodeVectors {
    fn of(episode: &Episode, subtasks: &[Subtask]) -> Self {
        let mut vectors = EpisodeVectors {
            at: Location::at(&episode.source).episode(episode.key.clone()),
            actions: Vec::new(),
            states: Vec::new(),
        };
        for frames in subtasks.iter().map(|s| s.start_frame..s.end_frame) {
            let actions = frames.clone().filter_map(|i| action_at(episode, i));
            vectors.actions.extend(actions);
            let states = episode.state.get(frames).unwrap_or_default();
            vectors.states.extend(states.iter().cloned());
        }
        vectors
    }
}

/// The threads the statistics use unless told: one per core.
pub fn all_cores() -> usize {
    std::thread::available_parallelism().map_or(1, NonZeroUsize::get)
}

impl Gathered {
    /// Gathers over every episode source of `data` on `workers` threads, counting episodes on
    /// `progress`. Episodes are read in parallel but their vectors are appended in episode
    /// order, so the statistics are bit for bit those of one thread. Each episode's table is
    /// read once for its actions and its state (episodes sharing a parquet row group in one
    /// read), its views never: no video is opened, no image column read.
    pub fn of(data: &DataConfig, workers: usize, progress: &ProgressBar) -> Result<Self> {
        let mut gathered = Gathered::default();
        for source in &data.sources {
            if let Some((reader, subtasks)) = source.open_tables()? {
                gathered.add_source(&reader, &subtasks, workers, progress)?;
            }
        }
        Ok(gathered)
    }

    /// Adds the vectors of every episode `reader` holds, as [`Gathered::of`] does for each
    /// source (`reader` is best [`EpisodeReader::without_views`]).
    pub fn add_source(
        &mut self,
        reader: &EpisodeReader,
        subtasks: &SubtaskSource,
        workers: usize,
        progress: &ProgressBar,
    ) -> Result<()> {
        read_in_order(reader, subtasks, workers, progress, |e| self.add(e))
    }

    fn add(&mut self, episode: EpisodeVectors) -> Result<()> {
        for action in &episode.actions {
            self.actions.push(action);
        }
        for state in &episode.states {
            if !self.states.is_empty() && state.len() != self.states.width() {
                return Err(DataError::invalid(
                    episode.at.field("[data.sources.state]"),
                    format!(
                        "a state of {} values, as the sources before it (one `state` entry \
                         in norm_stats.json)",
                        self.states.width()
                    ),
                    format!("{} values", state.len()),
                ));
            }
            self.states.push(state);
        }
        Ok(())
    }
}

/// Each episode's vectors, by position; a group that cannot be read fails at its first one.
type GroupVectors = Vec<(usize, Result<EpisodeVectors>)>;

/// Hands the vectors of every episode of `reader` to `take` in position order, read on
/// `workers` threads that take the reader's shared-read groups in turn. The first error in
/// position order ends it, as a serial loop would.
fn read_in_order(
    reader: &EpisodeReader,
    subtasks: &SubtaskSource,
    workers: usize,
    progress: &ProgressBar,
    take: impl FnMut(EpisodeVectors) -> Result<()>,
) -> Result<()> {
    let groups = reader.shared_reads()?;
    progress.inc_length(reader.count() as u64);
    let next = AtomicUsize::new(0);
    std::thread::scope(|scope| {
        let (send, receive) = mpsc::channel::<GroupVectors>();
        for _ in 0..workers.max(1) {
            let (send, next, groups) = (send.clone(), &next, &groups);
            scope.spawn(move || {
                while let Some(positions) = groups.get(next.fetch_add(1, Ordering::Relaxed)) {
                    let vectors = group_vectors(reader, subtasks, positions);
                    progress.inc(positions.len() as u64);
                    // The receiver is gone once an error ended the gathering.
                    if send.send(vectors).is_err() {
                        break;
                    }
                }
            });
        }
        drop(send);
        merge_in_order(receive, take)
    })
}

fn group_vectors(
    reader: &EpisodeReader,
    subtasks: &SubtaskSource,
    positions: &[usize],
) -> GroupVectors {
    match reader.read_group(positions) {
        Ok(episodes) => positions
            .iter()
            .zip(episodes)
            .map(|(&pos, episode)| {
                let vectors = subtasks
                    .of(&episode)
                    .map(|mine| EpisodeVectors::of(&episode, &mine));
                (pos, vectors)
            })
            .collect(),
        Err(e) => vec![(positions.iter().copied().min().unwrap_or(0), Err(e))],
    }
}

/// Hands the vectors arriving on `receive` to `take` in position order.
fn merge_in_order(
    receive: mpsc::Receiver<GroupVectors>,
    mut take: impl FnMut(EpisodeVectors) -> Result<()>,
) -> Result<()> {
    let mut pending = BTreeMap::new();
    let mut want = 0;
    for group in receive {
        pending.extend(group);
        while let Some(vectors) = pending.remove(&want) {
            take(vectors?)?;
            want += 1;
        }
    }
    Ok(())
}

/// The state statistics a run with `data` uses: the `state` entry of its `norm_stats` file, or
/// computed over its sources as the trainer computes them when the file is not named. `None`
/// where there are none (the file has no entry, or no source reads a state).
pub fn state_stats(data: &DataConfig, progress: &ProgressBar) -> Result<Option<DimStats>> {
    if let Some(path) = &data.norm_stats {
        let mut file: NormStats = parse_json(path, &read_text(path)?)?;
        return Ok(file.norm_stats.remove("state"));
    }
    let states = Gathered::of(data, all_cores(), progress)?.states;
    Ok((!states.is_empty()).then(|| DimStats::compute(states)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_and_normalisations_by_hand() {
        // Dim 0: 0..=100 (q01 = 1, q99 = 99, mean 50); dim 1 constant.
        let rows: Columns = (0..=100).map(|i| [f64::from(i), 3.0]).collect();
        let s = DimStats::compute(rows);
        assert_eq!((s.q01[0], s.q99[0], s.mean[0]), (1.0, 99.0, 50.0));
        assert!((s.std[0] - (850.0f64).sqrt()).abs() < 1e-9);
        assert_eq!(s.near_constant(), [1]);
        let mut x = [99.0f32, 3.0, 7.0];
        s.quantile_normalize(&mut x);
        assert!(
            (x[0] - 1.0).abs() < 1e-6 && x[1] == -1.0 && x[2] == 7.0,
            "{x:?}"
        );
        let mut z = [50.0f32 + 850f32.sqrt()];
        s.zscore_normalize(&mut z);
        assert!((z[0] - 1.0).abs() < 1e-5);
    }

    #[test]
    fn selected_quantiles_equal_sorted_ones() {
        // numpy.quantile([...], [0.01, 0.99]) of 0, 7, 14, … mod 101 (a shuffled 0..=100 scaled
        // by 0.5) and of 10 values, where the ranks fall between values.
        let shuffled: Columns = (0..=100).map(|i| [f64::from(i * 7 % 101) * 0.5]).collect();
        let s = DimStats::compute(shuffled);
        assert_eq!((s.q01[0], s.q99[0]), (0.5, 49.5));
        let ten: Columns = [3.0, -1.0, 8.0, 2.0, 2.0, 9.5, 0.0, 4.0, 7.0, 1.0]
            .map(|v| [v])
            .into_iter()
            .collect();
        let s = DimStats::compute(ten);
        // Ranks 0.09 and 8.91 of the sorted -1, 0, 1, 2, 2, 3, 4, 7, 8, 9.5.
        assert!((s.q01[0] - (-1.0 + 0.09)).abs() < 1e-12, "{}", s.q01[0]);
        assert!(
            (s.q99[0] - (8.0 + 0.91 * 1.5)).abs() < 1e-12,
            "{}",
            s.q99[0]
        );
        assert_eq!(DimStats::compute(Columns::default()).count, 0);
    }

    #[test]
    fn states_normalise_in_f64_like_the_actions() {
        let rows: Columns = (0..=100).map(|i| [f64::from(i), 3.0]).collect();
        let s = DimStats::compute(rows);
        let q = s.normalize_state(&[99.0, 3.0, 7.0], Normalization::Quantile);
        assert!(
            (q[0] - (98.0 / (98.0 + EPS) * 2.0 - 1.0)).abs() < 1e-15,
            "{q:?}"
        );
        assert_eq!((q[1], q[2]), (-1.0, 7.0));
        let z = s.normalize_state(&[50.0 + 850f64.sqrt()], Normalization::Zscore);
        assert!((z[0] - 850f64.sqrt() / (850f64.sqrt() + EPS)).abs() < 1e-15);
    }

    #[test]
    fn episodes_arriving_out_of_order_are_merged_in_position_order() {
        let vectors = |pos: usize| {
            let at = Location::at("x").episode(crate::error::EpisodeKey::Index(pos as u64));
            Ok(EpisodeVectors {
                at,
                actions: vec![[pos as f64; ACTION_REAL_DIM]],
                states: vec![vec![pos as f64]],
            })
        };
        let run = |groups: Vec<GroupVectors>| {
            let (send, receive) = mpsc::channel();
            for group in groups {
                send.send(group).unwrap();
            }
            drop(send);
            let mut seen = Vec::new();
            let result = merge_in_order(receive, |e| {
                seen.push(e.actions[0][0] as usize);
                Ok(())
            });
            (seen, result)
        };
        // Groups finish in any order; episodes come out 0, 1, 2, 3.
        let groups = vec![
            vec![(2, vectors(2)), (3, vectors(3))],
            vec![(1, vectors(1))],
            vec![(0, vectors(0))],
        ];
        let (seen, result) = run(groups);
        assert_eq!(seen, [0, 1, 2, 3]);
        assert!(result.is_ok());
        // The first error in position order ends it, whenever it arrived.
        let failed = Err(DataError::invalid(Location::at("x"), "a table", "none"));
        let groups = vec![
            vec![(3, vectors(3))],
            vec![(2, failed)],
            vec![(0, vectors(0)), (1, vectors(1))],
        ];
        let (seen, result) = run(groups);
        assert_eq!(seen, [0, 1]);
        assert!(result.is_err());
    }

    #[test]
    fn denormalisations_invert_the_normalisations() {
        let rows: Columns = (0..=100)
            .map(|i| [0.01 * f64::from(i), -3.0 + f64::from(i % 7)])
            .collect();
        let s = DimStats::compute(rows);
        let original = [0.37f32, 1.5, 42.0];
        let mut x = original;
        s.quantile_normalize(&mut x);
        s.quantile_denormalize(&mut x);
        let mut z = original;
        s.zscore_normalize(&mut z);
        s.zscore_denormalize(&mut z);
        for (got, want) in x.iter().chain(&z).zip(original.iter().chain(&original)) {
            assert!((got - want).abs() < 1e-5, "{x:?} {z:?}");
        }
    }
}
