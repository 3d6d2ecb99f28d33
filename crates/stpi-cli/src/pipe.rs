//! A closed standard output ends the process quietly, as it does for `cat` or `grep`.
//!
//! Rust programs start with SIGPIPE ignored, so a write to a pipe whose reader has gone
//! (`stpi-train --dry-run | head`) fails with `EPIPE` and `println!` panics with a backtrace
//! hint. The binaries print reports a user pipes into `head`, `less` or `jq`; with the default
//! disposition restored the kernel ends them silently instead.

/// Restores SIGPIPE's default action: terminate on a write to a closed pipe. Call it first in
/// `main`.
#[cfg(unix)]
pub fn end_on_closed_pipe() {
    // SAFETY: `signal` with a valid signal number and `SIG_DFL` only changes this process's
    // disposition; it runs before any thread is spawned and touches no Rust state.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Windows has no SIGPIPE; a closed pipe is a write error there.
#[cfg(not(unix))]
pub fn end_on_closed_pipe() {}
