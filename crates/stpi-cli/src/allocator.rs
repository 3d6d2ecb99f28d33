//! The allocator of the stpi binaries: mimalloc, keeping the memory it frees, with a count of
//! the bytes live on the heap and their peak.
//!
//! A training step allocates every op's result afresh, hundreds of megabytes per step at the
//! mid-size config. glibc returns large blocks to the kernel on free, so each step maps them
//! again and the kernel zeroes every page. mimalloc with purging off reuses freed pages
//! instead, at the cost of a peak RSS that stays at its high-water mark (the measurements are
//! in docs/performance.md, "What changed").
//!
//! The count is what `stpi-bench step` compares the memory plan with: the resident set also
//! holds the binary's code pages and the pages mimalloc keeps, which at the smoke preset's few
//! megabytes of tensors are most of it, while the heap's live bytes are what a device would
//! hold. Two relaxed atomic operations per allocation cost nothing next to a tensor op.

use std::alloc::{GlobalAlloc, Layout};
use std::sync::atomic::{AtomicUsize, Ordering};

use mimalloc::MiMalloc;

#[global_allocator]
static ALLOCATOR: Counting = Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

/// mimalloc, counting live bytes.
struct Counting;

fn grew(bytes: usize) {
    let live = LIVE.fetch_add(bytes, Ordering::Relaxed) + bytes;
    PEAK.fetch_max(live, Ordering::Relaxed);
}

// SAFETY: every call is forwarded to mimalloc unchanged; the counters only observe sizes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded with the caller's layout.
        let ptr = unsafe { MiMalloc.alloc(layout) };
        if !ptr.is_null() {
            grew(layout.size());
        }
        ptr
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded with the caller's layout.
        let ptr = unsafe { MiMalloc.alloc_zeroed(layout) };
        if !ptr.is_null() {
            grew(layout.size());
        }
        ptr
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by this allocator with `layout`.
        unsafe { MiMalloc.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: `ptr` was allocated by this allocator with `layout`.
        let moved = unsafe { MiMalloc.realloc(ptr, layout, new_size) };
        if !moved.is_null() {
            LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
            grew(new_size);
        }
        moved
    }
}

/// Bytes live on the heap now.
pub fn heap_bytes() -> usize {
    LIVE.load(Ordering::Relaxed)
}

/// The most bytes live on the heap at once since the last [`reset_heap_peak`] (or the start).
pub fn heap_peak() -> usize {
    PEAK.load(Ordering::Relaxed)
}

/// Starts a new peak from the bytes live now, and returns them.
pub fn reset_heap_peak() -> usize {
    let live = LIVE.load(Ordering::Relaxed);
    PEAK.store(live, Ordering::Relaxed);
    live
}

/// `mi_option_purge_delay` in `mimalloc.h`'s option enum; option numbers are stable ABI.
const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Turns mimalloc's purging off (delay −1: never hand freed memory back to the OS). Binaries
/// call it first thing in `main`; before it, mimalloc purges after its default second.
pub fn keep_freed_memory() {
    // SAFETY: sets one integer option; mimalloc reads options on every purge decision.
    unsafe { libmimalloc_sys::mi_option_set(PURGE_DELAY, -1) };
}
