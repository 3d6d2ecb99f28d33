//! The one inference thread: it owns the policy, takes windows from every connection in the
//! order they arrive and runs each on the compute pool, so connections never run the model at
//! the same time (the CPU kernels already use every core for one request).

use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use burn::tensor::Device;
use stpi_train::policy::Policy;
use stpi_train::policy::act::{Acted, LiveWindow};

/// One plan, with the time the model took.
pub struct Timed {
    pub acted: Acted,
    pub infer: Duration,
}

pub struct Job {
    pub window: LiveWindow,
    pub seed: u64,
    /// Where the plan (or the inference error's text) goes; a closed receiver (the client went
    /// away) is not an error.
    pub reply: mpsc::Sender<Result<Timed, String>>,
}

/// Starts the thread; it ends when every sender is dropped.
pub fn spawn(policy: Policy, device: Device, steps: usize) -> mpsc::Sender<Job> {
    let (jobs, queue) = mpsc::channel::<Job>();
    thread::Builder::new()
        .name("stpi-serve inference".into())
        .spawn(move || {
            for job in queue {
                let start = Instant::now();
                let acted = stpi_kernels::on_compute_pool(|| {
                    policy.act_live(&job.window, steps, job.seed, &device)
                });
                let timed = acted
                    .map(|acted| Timed {
                        acted,
                        infer: start.elapsed(),
                    })
                    .map_err(|e| e.to_string());
                let _ = job.reply.send(timed);
            }
        })
        .expect("spawning a thread");
    jobs
}
