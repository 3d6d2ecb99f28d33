//! The short seeded run of the config fuzz target (fuzz/seeded.rs). stpi-train installs
//! mimalloc as the global allocator, so allocation sizes are not checked here (the config is
//! text; its lengths are the text's own).

#[path = "../../../fuzz/src/scratch.rs"]
mod scratch;
#[path = "../../../fuzz/seeded.rs"]
#[allow(
    dead_code,
    reason = "LargestAllocation: this binary's allocator is stpi-train's mimalloc"
)]
mod seeded;
#[path = "../../../fuzz/src/train.rs"]
mod train;

#[test]
fn config() {
    let summary = seeded::run("config", 300, train::config);
    assert!(summary.parsed > 0, "no config parsed ({summary:?})");
}
