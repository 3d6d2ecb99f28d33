//! Stop requests from outside the process: Ctrl-C (SIGINT) and SIGTERM, which `docker stop`,
//! Slurm preemption and `timeout` send. The first one asks the loop to finish its step, save
//! and exit; a second one exits at once. Either way the exit status is the shell's for that
//! signal (128 + its number: 130, 143), so a scheduler sees the run was stopped, not failed.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};

/// A signal that stops a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopSignal {
    /// Ctrl-C.
    Interrupt,
    /// `kill`, `docker stop`, Slurm preemption, `timeout`.
    Terminate,
}

impl StopSignal {
    pub fn name(self) -> &'static str {
        match self {
            StopSignal::Interrupt => "SIGINT",
            StopSignal::Terminate => "SIGTERM",
        }
    }

    /// 128 + the signal number, as a shell reports a process that signal ended.
    pub fn exit_code(self) -> u8 {
        match self {
            StopSignal::Interrupt => 130,
            StopSignal::Terminate => 143,
        }
    }

    fn from_exit_code(code: u8) -> Option<Self> {
        [StopSignal::Interrupt, StopSignal::Terminate]
            .into_iter()
            .find(|s| s.exit_code() == code)
    }
}

/// The first stop signal received (as its exit code; 0 for none), read by the loop after
/// every step.
#[derive(Default)]
pub struct StopRequest(AtomicU8);

impl StopRequest {
    pub fn get(&self) -> Option<StopSignal> {
        StopSignal::from_exit_code(self.0.load(Ordering::SeqCst))
    }

    /// Records `signal`; returns the one recorded before, if any.
    fn raise(&self, signal: StopSignal) -> Option<StopSignal> {
        StopSignal::from_exit_code(self.0.swap(signal.exit_code(), Ordering::SeqCst))
    }
}

/// Routes SIGINT and SIGTERM to the returned request. Must run before the process starts any
/// thread: the signals are blocked in this thread, which every later thread inherits, and a
/// dedicated thread takes them with `sigwait`, so no code runs in signal-handler context.
/// (Child processes start with the signals unblocked again: `std::process::Command` resets
/// the mask.)
#[cfg(unix)]
pub fn listen() -> Arc<StopRequest> {
    use nix::sys::signal::{SigSet, Signal};

    let request = Arc::new(StopRequest::default());
    let mut set = SigSet::empty();
    set.add(Signal::SIGINT);
    set.add(Signal::SIGTERM);
    if let Err(e) = set.thread_block() {
        eprintln!("warning: Ctrl-C and SIGTERM will not save a checkpoint ({e})");
        return request;
    }
    let seen = request.clone();
    let spawned = std::thread::Builder::new()
        .name("stop-signals".into())
        .spawn(move || {
            loop {
                // sigwait fails only for an invalid set, which this one is not.
                let signal = match set.wait().expect("SIGINT and SIGTERM form a valid set") {
                    Signal::SIGTERM => StopSignal::Terminate,
                    _ => StopSignal::Interrupt,
                };
                on_signal(&seen, signal);
            }
        });
    if let Err(e) = spawned {
        // Blocked with no one to take them, the signals would be lost: restore them.
        let _ = set.thread_unblock();
        eprintln!("warning: Ctrl-C and SIGTERM will not save a checkpoint ({e})");
    }
    request
}

/// Elsewhere only Ctrl-C is caught (`ctrlc` maps console close to the same handler).
#[cfg(not(unix))]
pub fn listen() -> Arc<StopRequest> {
    let request = Arc::new(StopRequest::default());
    let seen = request.clone();
    if let Err(e) = ctrlc::set_handler(move || on_signal(&seen, StopSignal::Interrupt)) {
        eprintln!("warning: Ctrl-C will not save a checkpoint ({e})");
    }
    request
}

fn on_signal(request: &StopRequest, signal: StopSignal) {
    if request.raise(signal).is_some() {
        eprintln!(
            "second stop signal ({}): exiting without saving",
            signal.name()
        );
        std::process::exit(i32::from(signal.exit_code()));
    }
    eprintln!(
        "{}: saving a checkpoint after this step (send it again to exit without saving)",
        signal.name()
    );
}
