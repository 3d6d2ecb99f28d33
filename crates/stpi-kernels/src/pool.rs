//! Where the binaries run their compute: one thread of rayon's global pool, the pool the kernels
//! split their work over, with the pool's other threads kept awake to take that work.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How long a helper with nothing to do polls the pool back to back.
const SPIN: Duration = Duration::from_micros(100);
/// How long it then keeps polling while giving its core to any other runnable thread (a data
/// loader's workers) between polls. Long enough to span the serial code between two kernels of
/// a training step; beyond it the compute is doing something else (writing a checkpoint,
/// evaluating, loading weights).
const YIELD: Duration = Duration::from_millis(50);
/// The pause between polls after that.
const NAP: Duration = Duration::from_millis(1);

/// Runs `work` on a thread of rayon's global pool and returns its result. The binaries run their
/// compute this way.
///
/// From any other thread (a binary's main thread) every parallel kernel hands its work to the
/// pool and sleeps until the pool is done, and the serial code between two kernels runs while the
/// pool's threads go back to sleep: thousands of context switches per training step
/// (docs/performance.md, "What changed"). From a pool thread the
/// serial code and the kernels share the same threads, and a kernel's split is a work-stealing
/// `join` that the calling thread takes part in.
///
/// While `work` runs, each other thread of the pool runs a helper that polls the pool for work
/// instead of going to sleep: rayon puts an idle thread to sleep within microseconds, and waking
/// it again for the next kernel is a futex call and, on a virtual machine, an interrupt to a
/// halted virtual CPU, thousands of times per training step. A helper backs off as the compute
/// goes quiet: after 100 µs without work it yields its core to other threads between polls, and
/// after 50 ms it polls once a millisecond. PyTorch's OpenMP threads also spin before they sleep
/// (`OMP_WAIT_POLICY`, `GOMP_SPINCOUNT`).
pub fn on_compute_pool<R: Send>(work: impl FnOnce() -> R + Send) -> R {
    let done = AtomicBool::new(false);
    rayon::scope(|scope| {
        let home = rayon::current_thread_index();
        for _ in 1..rayon::current_num_threads() {
            let done = &done;
            scope.spawn(move |_| help(home, done));
        }
        // Set on unwind too: the scope waits for its helpers before it passes a panic on.
        let _finished = Finished(&done);
        work()
    })
}

/// Tells the helpers that `work` has ended, when dropped.
struct Finished<'a>(&'a AtomicBool);

impl Drop for Finished<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Release);
    }
}

/// Runs the pool's pending work until `done`, backing off while there is none.
fn help(home: Option<usize>, done: &AtomicBool) {
    // The thread running `work` can pop a helper off its own deque while it waits in a join;
    // that helper would hold the thread until `work` ends, which it then never would.
    if rayon::current_thread_index() != home {
        lend_until(|| done.load(Ordering::Acquire));
    }
}

/// Blocks until `finished()`, running the pool's pending work meanwhile. A pool thread waiting
/// for another thread whose kernels need the pool must wait this way: a plain wait would hold
/// one of the pool's threads idle, and with a one-thread pool (`RAYON_NUM_THREADS=1`) never
/// return.
pub fn lend_until(finished: impl Fn() -> bool) {
    let mut idle_since = Instant::now();
    while !finished() {
        if rayon::yield_now() == Some(rayon::Yield::Executed) {
            idle_since = Instant::now();
            continue;
        }
        let idle = idle_since.elapsed();
        if idle < SPIN {
            std::hint::spin_loop();
        } else if idle < YIELD {
            std::thread::yield_now();
        } else {
            std::thread::sleep(NAP);
        }
    }
}
