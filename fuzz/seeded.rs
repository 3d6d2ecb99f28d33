//! The fuzz targets' short seeded run, for `cargo test`: a crate's `tests/fuzz_seeded.rs`
//! includes this file and the entry functions of `fuzz/src/`, and runs each entry over the
//! target's seeds (`fuzz/seeds.txt`, `fuzz/seeds/<target>/`), its committed crash inputs
//! (`fuzz/regressions/<target>/`) and a fixed set of mutations of them. The mutations come from
//! a seeded generator, so every run tries the same inputs and a failure reproduces.
//!
//! Each input must parse or return the reader's typed error. A failure names the input and saves
//! it under `target/fuzz-seeded/`, to replay with `cargo fuzz run <target> <file>`:
//! - a panic;
//! - one allocation far larger than the input (see [`allocation_limit`]): a length field
//!   trusted before the data that should back it was seen. This is checked only where the test
//!   binary installs [`LargestAllocation`] as its global allocator, as every crate's
//!   `tests/fuzz_seeded.rs` does.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::Once;
use std::sync::atomic::{AtomicBool, Ordering};

use stpi_data::seed::SplitMix64;

/// The repository root: every crate sits at `crates/<name>`.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A target's seeds and regressions, each with the path it was read from.
pub fn seeds(target: &str) -> Vec<(String, Vec<u8>)> {
    let root = root();
    let list = std::fs::read_to_string(root.join("fuzz/seeds.txt")).expect("fuzz/seeds.txt");
    let mut paths: Vec<PathBuf> = list
        .lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| l.split_once(char::is_whitespace))
        .filter(|(t, _)| *t == target)
        .map(|(_, p)| root.join(p.trim()))
        .collect();
    for folder in ["seeds", "regressions"] {
        if let Ok(entries) = std::fs::read_dir(root.join("fuzz").join(folder).join(target)) {
            let mut files: Vec<PathBuf> =
                entries.map(|e| e.expect("a folder entry").path()).collect();
            files.sort();
            paths.extend(files);
        }
    }
    assert!(!paths.is_empty(), "no seeds for fuzz target `{target}`");
    paths
        .into_iter()
        .map(|p| {
            let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            let name = p.strip_prefix(&root).unwrap_or(&p).display().to_string();
            (name, bytes)
        })
        .collect()
}

/// The mutations' draws: the workspace's one seeded generator, so runs repeat on every platform.
struct Rng(SplitMix64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in `0..n` (`n` > 0; the modulo bias is irrelevant here).
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Integers that break length and offset arithmetic, written over 4 or 8 bytes.
const INTERESTING: [u64; 8] = [
    0,
    1,
    0x7f,
    0xffff,
    0x7fff_ffff,
    0xffff_ffff,
    1 << 40,
    u64::MAX,
];

/// Numbers that break text formats' numeric fields, written over a run of digits.
const NUMBERS: [&str; 7] = [
    "0",
    "-1",
    "4294967296",
    "18446744073709551616",
    "1e308",
    "nan",
    "99999999999999999999999",
];

/// One to three of libFuzzer's classic mutations, applied to a copy of `seed`; `other` is
/// another seed of the target, for splicing.
fn mutate(rng: &mut Rng, seed: &[u8], other: &[u8]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..1 + rng.below(3) {
        let at = rng.below(b.len().max(1));
        match rng.below(9) {
            0 if !b.is_empty() => b[at] ^= 1 << rng.below(8),
            1 if !b.is_empty() => b[at] = [0x00, 0x01, 0x7f, 0x80, 0xff][rng.below(5)],
            2 => {
                let width = [4, 8][rng.below(2)];
                let value = INTERESTING[rng.below(INTERESTING.len())].to_le_bytes();
                let end = (at + width).min(b.len());
                b.splice(at..end, value[..width].iter().copied());
            }
            3 => b.truncate(at),
            4 => {
                let end = (at + 1 + rng.below(64)).min(b.len());
                b.drain(at..end);
            }
            5 => {
                let end = (at + 1 + rng.below(64)).min(b.len());
                let copy = b[at..end].to_vec();
                b.splice(at..at, copy);
            }
            6 => {
                let random: Vec<u8> = (0..1 + rng.below(16)).map(|_| rng.next() as u8).collect();
                b.splice(at..at, random);
            }
            7 => {
                // The digit run at or after `at`, if any, becomes one of NUMBERS.
                if let Some(start) = b[at..].iter().position(u8::is_ascii_digit).map(|p| at + p) {
                    let len = b[start..].iter().take_while(|c| c.is_ascii_digit()).count();
                    let number = NUMBERS[rng.below(NUMBERS.len())].bytes();
                    b.splice(start..start + len, number);
                }
            }
            _ => {
                let cut = rng.below(other.len().max(1));
                b.truncate(at);
                b.extend_from_slice(&other[cut.min(other.len())..]);
            }
        }
    }
    b
}

/// The largest single allocation a reader may make for an input of `len` bytes: generous for
/// decompression, decoded pictures and per-value row structs, and far below what a 32- or
/// 64-bit length field can ask for.
pub fn allocation_limit(len: usize) -> usize {
    (64 << 20) + 256 * len
}

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

static INSTALLED: AtomicBool = AtomicBool::new(false);

/// The system allocator, noting each thread's largest request. Install it in a test binary with
/// `#[global_allocator] static A: seeded::LargestAllocation = seeded::LargestAllocation;`.
pub struct LargestAllocation;

fn note(size: usize) {
    INSTALLED.store(true, Ordering::Relaxed);
    // `try_with`: the allocator also serves threads whose locals are already torn down.
    let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
}

// SAFETY: forwards every call to `System` unchanged.
unsafe impl GlobalAlloc for LargestAllocation {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: the caller's contract for `alloc` is `System.alloc`'s.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: the caller's contract for `alloc_zeroed` is `System.alloc_zeroed`'s.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System` through this allocator, with this `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: `ptr` came from `System` through this allocator, with this `layout`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// What a run did, for the test to check that inputs got through as well as failed.
#[derive(Debug)]
pub struct Summary {
    pub parsed: usize,
    pub refused: usize,
}

thread_local! {
    static IN_CASE: Cell<bool> = const { Cell::new(false) };
    static PANIC: Cell<Option<String>> = const { Cell::new(None) };
}

/// A panic inside a case is reported by the run, with its input, rather than printed; one that
/// the code under test catches itself (stpi_data::video does) leaves only this note, which the
/// next case overwrites. Panics outside cases (the run's own verdict) print as usual.
fn quiet_panics_in_cases() {
    static HOOK: Once = Once::new();
    HOOK.call_once(|| {
        let default = panic::take_hook();
        panic::set_hook(Box::new(move |info| match IN_CASE.with(Cell::get) {
            true => PANIC.with(|p| p.set(Some(info.to_string()))),
            false => default(info),
        }))
    });
}

/// Runs `entry` on every seed and `cases` mutations spread over them; fails on any panic or
/// oversized allocation, naming the inputs.
pub fn run<E: std::fmt::Display>(
    target: &str,
    cases: usize,
    entry: impl Fn(&[u8]) -> Result<(), E>,
) -> Summary {
    quiet_panics_in_cases();
    let seeds = seeds(target);
    let per_seed = cases.div_ceil(seeds.len());
    // The target's name seeds the generator, so targets draw different mutations.
    let mut rng = Rng(SplitMix64::new(
        target
            .bytes()
            .fold(0u64, |h, c| h.wrapping_mul(31) ^ u64::from(c)),
    ));
    let (mut summary, mut failures) = (
        Summary {
            parsed: 0,
            refused: 0,
        },
        Vec::new(),
    );
    for (s, (name, seed)) in seeds.iter().enumerate() {
        let other = &seeds[(s + 1) % seeds.len()].1;
        for case in 0..=per_seed {
            // Case 0 is the seed itself.
            let input = match case {
                0 => seed.clone(),
                _ => mutate(&mut rng, seed, other),
            };
            LARGEST.with(|l| l.set(0));
            IN_CASE.with(|c| c.set(true));
            let outcome = panic::catch_unwind(AssertUnwindSafe(|| entry(&input)));
            IN_CASE.with(|c| c.set(false));
            let largest = LARGEST.with(Cell::get);
            let label = format!("{name}, case {case}");
            let problem = match outcome {
                Ok(Ok(())) => {
                    summary.parsed += 1;
                    None
                }
                Ok(Err(e)) => {
                    summary.refused += 1;
                    // A typed error must still say something.
                    let text = e.to_string();
                    text.trim()
                        .is_empty()
                        .then(|| "an empty error message".to_string())
                }
                Err(_) => Some(format!(
                    "panicked: {}",
                    PANIC.with(|p| p.take()).unwrap_or_default()
                )),
            };
            let limit = allocation_limit(input.len());
            let problem = problem.or_else(|| {
                (INSTALLED.load(Ordering::Relaxed) && largest > limit).then(|| {
                    format!(
                        "allocated {largest} bytes at once for a {}-byte input",
                        input.len()
                    )
                })
            });
            if let Some(problem) = problem {
                let dir = root().join("target/fuzz-seeded");
                let file = dir.join(format!("{target}-{s}-{case}"));
                let _ = std::fs::create_dir_all(&dir).and_then(|_| std::fs::write(&file, &input));
                failures.push(format!("{label} (saved as {}): {problem}", file.display()));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "fuzz target `{target}`: {} of its inputs failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
    summary
}
