//! The short seeded run of the stpi-data fuzz targets (fuzz/seeded.rs): each target's entry
//! function, as `cargo fuzz` runs it, over its seeds and a few hundred fixed mutations.

#[path = "../../../fuzz/src/data.rs"]
mod data;
#[path = "../../../fuzz/src/scratch.rs"]
mod scratch;
#[path = "../../../fuzz/seeded.rs"]
mod seeded;

#[global_allocator]
static ALLOCATOR: seeded::LargestAllocation = seeded::LargestAllocation;

/// Runs a target and checks that some inputs got through: an entry that failed every input
/// early would pass vacuously.
fn run(target: &str, entry: fn(&[u8]) -> stpi_data::Result<()>) {
    let summary = seeded::run(target, 300, entry);
    assert!(
        summary.parsed > 0,
        "`{target}`: no input parsed ({summary:?})"
    );
}

#[test]
fn tfrecord() {
    run("tfrecord", data::tfrecord);
}

#[test]
fn tf_example() {
    run("tf_example", data::tf_example);
}

#[test]
fn ply() {
    run("ply", data::ply);
}

/// Off until rav1d can be called without aborting: a panic inside its `extern "C"` API (an
/// unwrap of a missing sequence header, decode.rs:4997 in rav1d 1.1.0) aborts the process, past
/// any catch_unwind. The input is fuzz/unfixed/mp4_av1/; `cargo test -- --ignored` runs it.
#[test]
#[ignore = "rav1d aborts the process on a corrupt AV1 stream (fuzz/unfixed/mp4_av1/)"]
fn mp4_av1() {
    run("mp4_av1", data::mp4_av1);
}

#[test]
fn parquet() {
    run("parquet", data::parquet);
}

#[test]
fn lerobot_info() {
    run("lerobot_info", data::lerobot_info);
}

#[test]
fn sidecar() {
    run("sidecar", data::sidecar);
}

// Regressions: the fuzzers' finds, each with its input in fuzz/regressions/<target>/.

fn regression(target: &str, name: &str) -> Vec<u8> {
    let path = seeded::root()
        .join("fuzz/regressions")
        .join(target)
        .join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Runs `f` on a thread and fails unless it ends within `seconds` (a hang would otherwise
/// stall the suite instead of failing it).
fn within<T: Send + 'static>(seconds: u64, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(f()));
    rx.recv_timeout(std::time::Duration::from_secs(seconds))
        .unwrap_or_else(|_| panic!("no answer within {seconds} s: the reader hangs"))
}

/// A child box of size 0 inside `minf`: re_mp4 seeked back to its header and read it again,
/// forever. The demux now stops on a read budget with an error.
#[test]
fn a_box_smaller_than_its_header_is_an_error_not_a_hang() {
    let input = regression("mp4_av1", "minf-child-of-size-0.mp4");
    let err = within(20, move || data::mp4_av1(&input).map_err(|e| e.to_string()));
    let err = err.unwrap_err();
    assert!(
        err.contains("malformed MP4") && err.contains("a box smaller than its header loops it"),
        "{err}"
    );
}
