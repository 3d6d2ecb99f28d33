//! The allocator of the stpi binaries: mimalloc, keeping the memory it frees.
//!
//! A training step allocates every op's result afresh, hundreds of megabytes per step at the
//! mid-size config. glibc returns large blocks to the kernel on free, so each step maps them
//! again and the kernel zeroes every page. mimalloc with purging off reuses freed pages
//! instead, at the cost of a peak RSS that stays at its high-water mark (the measurements are
//! in docs/performance.md, "What changed").

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `mi_option_purge_delay` in `mimalloc.h`'s option enum; option numbers are stable ABI.
const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Turns mimalloc's purging off (delay −1: never hand freed memory back to the OS). Binaries
/// call it first thing in `main`; before it, mimalloc purges after its default second.
pub fn keep_freed_memory() {
    // SAFETY: sets one integer option; mimalloc reads options on every purge decision.
    unsafe { libmimalloc_sys::mi_option_set(PURGE_DELAY, -1) };
}
