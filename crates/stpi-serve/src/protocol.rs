//! What the frames hold: the metadata sent on connect, the kinds of request, and the reply to
//! an observation.
//!
//! Requests besides observations: `{"reset": True}` alone starts a new episode and is answered
//! `{"reset": True}`; an observation with `"reset": True` among its keys starts a new episode
//! at that frame. openpi-client's `reset()` sends nothing, so a client resets through either
//! of these (or a new prompt). Newer openpi clients' `{"__ctrl__": "episode_start" | …}`
//! control messages reset too and get openpi's `{"__ack__": …}`.

use rmpv::Value;
use stpi_data::actions::ACTION_REAL_DIM;
use stpi_train::policy::Policy;

use crate::numpy::{f32_array, get, map};
use crate::server::ServeOptions;
use crate::worker::Timed;

/// The model's shape as a client needs it, and the metadata frame made from it.
pub struct Info {
    /// W, V, K, H.
    pub window: usize,
    pub views: usize,
    pub prompts: usize,
    pub horizon: usize,
    metadata: Vec<(&'static str, Value)>,
}

impl Info {
    pub fn of(policy: &Policy, options: &ServeOptions) -> Self {
        let sample = policy.sample_config();
        let image_size = policy.loader_config(1).image_size;
        let mapping = &options.mapping;
        let strings =
            |v: &[String]| Value::Array(v.iter().map(|s| Value::from(s.as_str())).collect());
        let metadata = vec![
            ("policy", Value::from("stpi")),
            (
                "checkpoint",
                Value::from(policy.trained.dir.display().to_string()),
            ),
            ("trained_steps", Value::from(policy.trained.state.step)),
            ("action_horizon", Value::from(sample.horizon as u64)),
            ("action_dim", Value::from(ACTION_REAL_DIM as u64)),
            (
                "action_names",
                strings(
                    &["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper", "dt"]
                        .map(String::from),
                ),
            ),
            ("prompts", Value::from(sample.prompts as u64)),
            ("window", Value::from(sample.window as u64)),
            ("image_size", Value::from(u64::from(image_size))),
            ("observation", Value::from(mapping.name.as_str())),
            ("image_keys", strings(&mapping.views)),
            ("state_keys", strings(&mapping.state)),
            ("prompt_key", Value::from(mapping.instruction.as_str())),
            ("sampler_steps", Value::from(options.steps as u64)),
        ];
        Info {
            window: sample.window,
            views: policy.views(),
            prompts: sample.prompts,
            horizon: sample.horizon,
            metadata,
        }
    }

    pub fn metadata(&self) -> Value {
        map(self.metadata.clone())
    }
}

pub enum Request {
    Reset,
    Control(String),
    ResetAndObserve,
    Observe,
}

pub fn classify(entries: &[(Value, Value)]) -> Request {
    if let Some(ctrl) = get(entries, "__ctrl__") {
        return Request::Control(ctrl.as_str().unwrap_or_default().to_string());
    }
    match get(entries, "reset") {
        Some(Value::Boolean(true)) if entries.len() == 1 => Request::Reset,
        Some(Value::Boolean(true)) => Request::ResetAndObserve,
        _ => Request::Observe,
    }
}

/// openpi's reply: `actions` [H, 8] float32 (the real dims, denormalised) and `server_timing`
/// (`infer_ms`, and `prev_total_ms`: the previous request's time in the server), plus the plan:
/// K `captions`, `boxes` [K, 6] (centre xyz, size xyz in metres), `durations` [K] (seconds)
/// and `plan_index` (plans since the last reset).
pub fn reply(
    info: &Info,
    timed: &Timed,
    prev_total: Option<std::time::Duration>,
    index: u64,
) -> Value {
    let acted = &timed.acted;
    let actions: Vec<f32> = acted
        .chunk
        .iter()
        .flat_map(|row| row[..ACTION_REAL_DIM].iter().copied())
        .collect();
    let mut timing = vec![("infer_ms", Value::from(timed.infer.as_secs_f64() * 1e3))];
    if let Some(prev) = prev_total {
        timing.push(("prev_total_ms", Value::from(prev.as_secs_f64() * 1e3)));
    }
    let boxes: Vec<f32> = acted
        .prompts
        .iter()
        .flat_map(|p| p.center.iter().chain(&p.size).copied())
        .collect();
    let durations: Vec<f32> = acted.prompts.iter().map(|p| p.duration_s).collect();
    map(vec![
        (
            "actions",
            f32_array(&actions, &[info.horizon, ACTION_REAL_DIM]),
        ),
        ("server_timing", map(timing)),
        (
            "captions",
            Value::Array(
                acted
                    .prompts
                    .iter()
                    .map(|p| Value::from(p.caption.as_str()))
                    .collect(),
            ),
        ),
        ("boxes", f32_array(&boxes, &[info.prompts, 6])),
        ("durations", f32_array(&durations, &[info.prompts])),
        ("plan_index", Value::from(index)),
    ])
}
