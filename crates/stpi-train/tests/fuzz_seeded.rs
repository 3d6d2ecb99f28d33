//! The short seeded run of the config fuzz target (fuzz/seeded.rs).

#[path = "../../../fuzz/src/scratch.rs"]
mod scratch;
#[path = "../../../fuzz/seeded.rs"]
mod seeded;
#[path = "../../../fuzz/src/train.rs"]
mod train;

#[global_allocator]
static ALLOCATOR: seeded::LargestAllocation = seeded::LargestAllocation;

#[test]
fn config() {
    let summary = seeded::run("config", 300, train::config);
    assert!(summary.parsed > 0, "no config parsed ({summary:?})");
}
