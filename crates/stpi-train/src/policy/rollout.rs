//! The paper's rolling-horizon execution over one recorded episode (`stpi-infer`): at the
//! current frame the window is observed as the loader would observe it, the VLM plans K
//! prompts (captions decoded greedily, each with its box and duration), the fused dual
//! generator samples an action chunk with T Euler steps reusing the plan's cached prefix, the
//! chunk is denormalised and executed step by step, and a new plan is made once the current
//! sub-task's predicted duration has elapsed or the chunk is used up.
//!
//! The episode is replayed open loop: observations are the recorded frames (a recording cannot
//! show what the predicted actions would have done), the clock is the recording's, and the
//! predicted end-effector path integrates the predicted Δx from the recorded start position.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::tensor::Device;
use serde::Serialize;
use stpi_data::actions::{ACTION_REAL_DIM, ActionChunk, action_at};
use stpi_data::episode::Episode;
use stpi_data::error::EpisodeKey;
use stpi_data::loader::{LoadedSample, load_window};
use stpi_data::sample::{PromptTarget, Sample, SampleConfig, assemble, current_subtask};
use stpi_data::sidecar::Subtask;
use stpi_data::source::EpisodeSource;
use stpi_plot::{Path3, PlotError, plot_paths, write_png};

use super::Policy;
pub use super::act::PromptReport;
use super::act::act;
use crate::error::TrainError;

#[derive(Clone, Debug)]
pub struct RolloutOptions {
    /// Index into the checkpoint config's `data.sources`.
    pub source: usize,
    /// Episode position within that source.
    pub episode: usize,
    /// T, Euler steps per chunk.
    pub steps: usize,
    /// Seeds the sampler's noise; re-plan i draws from `seed + i`.
    pub seed: u64,
    /// The first current frame (default: the start of the first sub-task, else 0).
    pub start_frame: Option<usize>,
    /// Stop after this many plans (default: run to the episode's end).
    pub max_replans: Option<usize>,
}

/// Why a plan's chunk stopped being executed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Replanned {
    /// The current sub-task's predicted duration elapsed.
    Duration,
    /// All H steps of the chunk were executed.
    ChunkUsed,
    /// The recording has no further frame.
    EpisodeEnd,
}

/// Prompt k's training target at the same frame, where the sidecar has one.
#[derive(Clone, Debug, Serialize)]
pub struct TargetReport {
    pub k: usize,
    pub caption: String,
    pub center: Option<[f32; 3]>,
    pub size: Option<[f32; 3]>,
    pub duration_s: Option<f32>,
}

#[derive(Clone, Debug, Serialize)]
pub struct PlanReport {
    /// 0, 1, … in execution order.
    pub index: usize,
    /// The current frame the plan was made at.
    pub frame: usize,
    /// Seconds since the episode's first frame.
    pub time_s: f64,
    /// K prompts.
    pub prompts: Vec<PromptReport>,
    /// The recorded sub-tasks' targets at this frame (empty between sub-tasks).
    pub targets: Vec<TargetReport>,
    /// [H][action_dim], denormalised with the checkpoint's norm_stats.json: Δx (m), Δθ (rad),
    /// gripper, Δt (s), then the zero padding dims.
    pub chunk: Vec<Vec<f32>>,
    /// Steps of the chunk executed before the next plan.
    pub executed_steps: usize,
    /// [executed_steps][8]: the recorded actions over the same frames, for comparison.
    pub recorded_actions: Vec<[f64; ACTION_REAL_DIM]>,
    pub replanned: Replanned,
}

#[derive(Clone, Debug, Serialize)]
pub struct Trajectory {
    /// Episode frame of each point.
    pub frames: Vec<usize>,
    /// Seconds since the episode's first frame.
    pub time_s: Vec<f64>,
    /// End-effector positions (m): the recorded start plus the predicted Δx, summed.
    pub predicted: Vec<[f64; 3]>,
    /// The recorded end-effector positions (m) at the same frames.
    pub recorded: Vec<[f64; 3]>,
    /// Mean and final ‖predicted − recorded‖ (m).
    pub mean_error_m: f64,
    pub final_error_m: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct RolloutReport {
    pub checkpoint: PathBuf,
    /// Optimizer steps the checkpoint was trained for.
    pub trained_steps: u64,
    pub source: usize,
    pub source_path: PathBuf,
    pub episode: usize,
    pub episode_key: EpisodeKey,
    pub instruction: String,
    pub frames: usize,
    /// T.
    pub sampler_steps: usize,
    pub seed: u64,
    /// K, H and the action width of the chunks.
    pub prompts: usize,
    pub horizon: usize,
    pub action_dim: usize,
    pub plans: Vec<PlanReport>,
    pub trajectory: Trajectory,
}

/// Runs the rolling-horizon scheme over one episode (see the module docs).
pub fn rollout(
    policy: &Policy,
    options: &RolloutOptions,
    device: &Device,
) -> Result<RolloutReport, TrainError> {
    if options.steps == 0 {
        return Err(TrainError::Zero { option: "steps" });
    }
    // Refused before any frame is decoded.
    policy.action_stats()?;
    let source = policy.episode_source(options.source)?;
    let source_path = policy.sources()[options.source].path().to_path_buf();
    let episode = robot_episode(&source, options, &source_path)?;
    let subtasks = source.subtasks(options.episode);
    let frames = episode.len();
    let start = options
        .start_frame
        .unwrap_or_else(|| subtasks.first().map_or(0, |s| s.start_frame));
    if start + 1 >= frames {
        return Err(TrainError::StartFrame {
            start,
            episode: options.episode,
            frames,
        });
    }

    let planner = Planner {
        policy,
        episode: &episode,
        subtasks,
        options,
        device,
    };
    let mut execution = Execution::start(&episode, start);
    let mut plans = Vec::new();
    while execution.t + 1 < frames && options.max_replans.is_none_or(|m| plans.len() < m) {
        let frame = execution.t;
        let planned = planner.plan(frame, plans.len())?;
        // Without decomposition no sub-task duration is predicted: the chunk runs out, as π0.5's.
        let duration = planned
            .prompts
            .first()
            .map_or(f64::INFINITY, |p| f64::from(p.duration_s));
        let (executed, replanned) = execution.run(&planned.chunk, duration);
        plans.push(PlanReport {
            index: plans.len(),
            frame,
            time_s: episode.timestamps[frame],
            prompts: planned.prompts,
            targets: planned.targets,
            chunk: planned.chunk,
            executed_steps: executed,
            recorded_actions: (frame..frame + executed)
                .filter_map(|f| action_at(&episode, f))
                .collect(),
            replanned,
        });
    }
    let sample_config = policy.sample_config();
    Ok(RolloutReport {
        checkpoint: policy.trained.dir.clone(),
        trained_steps: policy.trained.state.step,
        source: options.source,
        source_path,
        episode: options.episode,
        episode_key: episode.key.clone(),
        instruction: episode.instruction.clone(),
        frames,
        sampler_steps: options.steps,
        seed: options.seed,
        prompts: sample_config.prompts,
        horizon: sample_config.horizon,
        action_dim: sample_config.action_dim,
        plans,
        trajectory: execution.finish(),
    })
}

/// The episode `options` names, refused when out of range or without end-effector poses.
fn robot_episode(
    source: &EpisodeSource,
    options: &RolloutOptions,
    source_path: &Path,
) -> Result<Arc<Episode>, TrainError> {
    let count = source.episode_count();
    if options.episode >= count {
        return Err(TrainError::EpisodeIndex {
            episode: options.episode,
            source_index: options.source,
            source_path: source_path.to_path_buf(),
            count,
        });
    }
    let episode = source.episode(options.episode)?;
    if !episode.has_actions() {
        return Err(TrainError::NotRobotEpisode {
            episode: options.episode,
            source_path: source_path.to_path_buf(),
        });
    }
    Ok(episode)
}

/// What one plan needs beyond its frame: the policy, the episode and the run's options.
struct Planner<'a> {
    policy: &'a Policy,
    episode: &'a Episode,
    subtasks: &'a [Subtask],
    options: &'a RolloutOptions,
    device: &'a Device,
}

/// One plan's predictions, with the recorded targets of its frame.
struct Planned {
    prompts: Vec<PromptReport>,
    targets: Vec<TargetReport>,
    /// [H][action_dim], denormalised.
    chunk: Vec<Vec<f32>>,
}

impl Planner<'_> {
    /// The plan made at frame `t` as re-plan `index`: the recorded targets at `t`, and the
    /// plan of the window the loader observes there.
    fn plan(&self, t: usize, index: usize) -> Result<Planned, TrainError> {
        let policy = self.policy;
        let sample_config = policy.sample_config();
        let loader = policy.loader_config(1);
        let (images, view_mask) =
            load_window(self.episode, &sample_config.window_frames(t), &loader)?;
        let sample = observed_sample(self.episode, self.subtasks, t, &sample_config)?;
        let targets = target_reports(&sample.prompts);
        let loaded = LoadedSample {
            sample,
            source: self.options.source,
            images,
            view_mask,
        };
        let seed = self.options.seed.wrapping_add(index as u64);
        let acted = act(policy, loaded, self.options.steps, seed, self.device)?;
        Ok(Planned {
            prompts: acted.prompts,
            targets,
            chunk: acted.chunk,
        })
    }
}

/// The open-loop execution: the current frame and the predicted end-effector path so far.
struct Execution<'a> {
    episode: &'a Episode,
    t: usize,
    predicted: [f64; 3],
    path: Trajectory,
}

impl<'a> Execution<'a> {
    fn start(episode: &'a Episode, t: usize) -> Self {
        let position = episode.ee_poses[t].position;
        Execution {
            episode,
            t,
            predicted: position,
            path: Trajectory {
                frames: vec![t],
                time_s: vec![episode.timestamps[t]],
                predicted: vec![position],
                recorded: vec![position],
                mean_error_m: 0.0,
                final_error_m: 0.0,
            },
        }
    }

    /// Executes `chunk` step by step until the sub-task's predicted `duration` (s) has
    /// elapsed, the chunk is used up or the recording ends; the steps executed and why it
    /// stopped.
    fn run(&mut self, chunk: &[Vec<f32>], duration: f64) -> (usize, Replanned) {
        let (episode, frames) = (self.episode, self.episode.len());
        let (mut executed, mut elapsed) = (0, 0.0);
        // The recording's end wins over the other reasons, so the last plan says why the
        // rollout stopped.
        let replanned = loop {
            if self.t + 1 >= frames {
                break Replanned::EpisodeEnd;
            }
            if executed == chunk.len() {
                break Replanned::ChunkUsed;
            }
            for (p, dx) in self.predicted.iter_mut().zip(&chunk[executed][..3]) {
                *p += f64::from(*dx);
            }
            elapsed += episode.timestamps[self.t + 1] - episode.timestamps[self.t];
            self.t += 1;
            executed += 1;
            self.path.frames.push(self.t);
            self.path.time_s.push(episode.timestamps[self.t]);
            self.path.predicted.push(self.predicted);
            self.path.recorded.push(episode.ee_poses[self.t].position);
            if elapsed >= duration && self.t + 1 < frames {
                break Replanned::Duration;
            }
        };
        (executed, replanned)
    }

    /// The path with its mean and final error.
    fn finish(self) -> Trajectory {
        let mut path = self.path;
        let errors: Vec<f64> = path
            .predicted
            .iter()
            .zip(&path.recorded)
            .map(|(p, r)| distance(p, r))
            .collect();
        path.mean_error_m = errors.iter().sum::<f64>() / errors.len() as f64;
        path.final_error_m = *errors.last().expect("the start point is always there");
        path
    }
}

/// The sample the loader would build at frame `t`, or — between sub-tasks, where training has
/// no sample — the same observation with padding targets.
fn observed_sample(
    episode: &Episode,
    subtasks: &[Subtask],
    t: usize,
    config: &SampleConfig,
) -> stpi_data::Result<Sample> {
    if current_subtask(subtasks, t).is_some() {
        return assemble(episode, subtasks, t, config);
    }
    let window_frames = config.window_frames(t);
    let now = episode.timestamps[t];
    Ok(Sample {
        episode: episode.key.clone(),
        frame: t,
        instruction: episode.instruction.clone(),
        timestamps: window_frames
            .iter()
            .map(|&f| (episode.timestamps[f] - now) as f32)
            .collect(),
        window_frames,
        prompts: vec![PromptTarget::padding(); config.prompts],
        actions: ActionChunk::empty(config.horizon, config.action_dim),
        state: episode.state.get(t).cloned().unwrap_or_default(),
    })
}

fn target_reports(prompts: &[PromptTarget]) -> Vec<TargetReport> {
    prompts
        .iter()
        .enumerate()
        .filter(|(_, p)| p.valid)
        .map(|(k, p)| {
            let s = p.spatial;
            TargetReport {
                k,
                caption: p.description.clone(),
                center: p.spatial_mask[0].then_some([s[0], s[1], s[2]]),
                size: p.spatial_mask[3].then_some([s[3], s[4], s[5]]),
                duration_s: p.duration_mask.then_some(p.duration_s),
            }
        })
        .collect()
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// The predicted against the recorded end-effector path, top and side view.
pub fn plot_rollout(report: &RolloutReport, path: &Path) -> Result<(), PlotError> {
    let title = format!(
        "episode {} of {} ({} plans, T = {}): end-effector path",
        report.episode,
        report.source_path.display(),
        report.plans.len(),
        report.sampler_steps
    );
    let image = plot_paths(
        &title,
        &[
            Path3 {
                name: "recorded".into(),
                points: report.trajectory.recorded.clone(),
            },
            Path3 {
                name: "predicted".into(),
                points: report.trajectory.predicted.clone(),
            },
        ],
    )?;
    write_png(path, &image)
}

/// One line per plan for the terminal.
pub fn summary(report: &RolloutReport) -> String {
    let mut out = format!(
        "episode {} of {} ({:?}), {} frames: \"{}\"\n",
        report.episode,
        report.source_path.display(),
        report.episode_key,
        report.frames,
        report.instruction
    );
    for plan in &report.plans {
        out.push_str(&format!(
            "plan {} at frame {} (t = {:.2} s): {} step(s), then {:?}\n",
            plan.index, plan.frame, plan.time_s, plan.executed_steps, plan.replanned
        ));
        for p in &plan.prompts {
            out.push_str(&format!(
                "  k={} \"{}\"  box centre [{:.3}, {:.3}, {:.3}] size [{:.3}, {:.3}, {:.3}] m  \
                 {:.2} s\n",
                p.k,
                p.caption,
                p.center[0],
                p.center[1],
                p.center[2],
                p.size[0],
                p.size[1],
                p.size[2],
                p.duration_s
            ));
        }
    }
    let tr = &report.trajectory;
    out.push_str(&format!(
        "end-effector path: {} points, mean error {:.3} mm, final error {:.3} mm\n",
        tr.frames.len(),
        1e3 * tr.mean_error_m,
        1e3 * tr.final_error_m
    ));
    out
}
