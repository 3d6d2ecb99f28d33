//! The allocator of the stpi binaries: mimalloc, keeping the memory it frees.
//!
//! A training step allocates every op's result afresh, hundreds of megabytes per step at the
//! mid-size config. glibc returns large blocks to the kernel on free, so each step maps them
//! again and the kernel zeroes every page: about 17 % of a mid-size CPU step went to
//! `clear_page_erms` (docs/performance.md). mimalloc with purging off reuses freed pages
//! instead: page faults fall from ~300 k to ~2 k per run and the step from 4.66–5.32 s to
//! 4.20–4.63 s, at the cost of a peak RSS that stays at its high-water mark (+20 % here).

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
