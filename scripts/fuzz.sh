#!/usr/bin/env bash
# Runs the libFuzzer targets of fuzz/ (issue 15, point 16) for a given time each.
#
#   scripts/fuzz.sh [-t SECONDS] [-j JOBS] [-n] [TARGET...]   (default: 600 s, 2 at a time, all)
#
# -n runs the targets as last built, without `cargo fuzz build`.
#
# Needs a nightly toolchain and `cargo install cargo-fuzz`. Targets run at the lowest CPU
# priority with libFuzzer's limits: 2 GiB RSS, 10 s per input, in fork mode with crashes, OOMs
# and timeouts recorded but not stopping the run, so each target gets its whole time and every
# distinct finding is kept. Each target's working corpus,
# fuzz/corpus/<target>/, starts from its seeds (fuzz/seeds.txt, fuzz/seeds/<target>/) and its
# committed regressions and keeps growing between runs; crashes land in
# fuzz/artifacts/<target>/, logs in fuzz/logs/<target>.log. The build has no sanitizer
# (`-s none`): the readers are safe Rust, and ASAN would double an already long build of burn.
# The summary line per target is the last of libFuzzer's fork-mode status lines.
set -euo pipefail
cd "$(dirname "$0")/.."

seconds=600
jobs=2
build=1
while getopts "t:j:n" opt; do
    case $opt in
        t) seconds=$OPTARG ;;
        j) jobs=$OPTARG ;;
        n) build=0 ;;
        *) sed -n 2,6p "$0" >&2; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
all=(tfrecord tf_example ply mp4_av1 parquet lerobot_info sidecar config safetensors)
targets=("${@:-${all[@]}}")

# -O with fuzz/Cargo.toml's release profile: overflow checks on, except in rav1d (see there).
# The targets are then run as plain executables: `cargo fuzz run` would take cargo's package
# lock again for every target, and wait on any other cargo of this machine.
target_dir=${CARGO_TARGET_DIR:-fuzz/target}
if ((build)); then
    cargo +nightly fuzz build -O -s none --codegen-units 16 --fuzz-dir fuzz --target-dir "$target_dir"
fi
bin=$target_dir/x86_64-unknown-linux-gnu/release

# Scratch files of readers that take a path: on a RAM disk where there is one.
if [[ -d /dev/shm ]]; then export TMPDIR=/dev/shm; fi

mkdir -p fuzz/logs
run() {
    local target=$1 corpus=fuzz/corpus/$1
    mkdir -p "$corpus" "fuzz/artifacts/$target"
    # Named after their paths: several fixtures share a file name (info.json, episode_000000.mp4).
    # `|| true`: a target may have no listed fixtures, only fuzz/seeds/<target>/.
    { grep -E "^$target[[:space:]]" fuzz/seeds.txt || true; } | awk '{print $2}' | while read -r seed; do
        cp "$seed" "$corpus/${seed//\//_}"
    done
    for extra in fuzz/seeds/"$target" fuzz/regressions/"$target"; do
        if [[ -d $extra ]]; then cp "$extra"/* "$corpus/" 2>/dev/null || true; fi
    done
    nice -n 19 "$bin/$target" "$corpus" \
        -max_total_time="$seconds" -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 \
        -fork=1 -ignore_crashes=1 -ignore_ooms=1 -ignore_timeouts=1 \
        -artifact_prefix="fuzz/artifacts/$target/" >"fuzz/logs/$target.log" 2>&1 || true
}

for target in "${targets[@]}"; do
    while (($(jobs -rp | wc -l) >= jobs)); do wait -n || true; done
    echo "fuzzing $target for $seconds s"
    run "$target" &
done
wait

for target in "${targets[@]}"; do
    log=fuzz/logs/$target.log
    status=$(grep -E '^#[0-9]+: cov:' "$log" | tail -1 || true)
    artifacts=$(find "fuzz/artifacts/$target" -type f 2>/dev/null | wc -l)
    echo "$target: ${status:-no status line} | $artifacts artifact(s) | log $log"
done
