#!/usr/bin/env bash
# Norm statistics (issue 21 point 3) three ways on one LeRobot v3.0 dataset, back to back on the
# same threads: `stpi-data stats`, openpi's compute_norm_stats loop and LeRobot's quantile stats
# for π0.5 (scripts/bench_stats_reference.py). Prints one JSON line: frames/s of each, our rate
# over theirs, and the hours a DROID-sized dataset (27 M frames) would take on 8 cores.
#
#   scripts/bench_stats.sh [--threads N] [--root DATASET] [--frames F] [--repeat K]
#
# DATASET: default /work/bench/lerobot_bench (scripts/data/make_lerobot_bench.py). The Python
# tools decode every frame's two views, so they run on the first F frames (default 600); ours
# runs on the whole dataset, and again on a K-fold copy of its tables (default 50,
# scripts/data/repeat_lerobot_table.py; videos linked, never read) for a rate that startup does
# not dominate, at 1 and N threads. Builds nothing: STPI_DATA (default target/release/stpi-data,
# else target/debug/stpi-data) must exist; PYTHON is the venv of scripts/openpi_norm_venv.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-/work/venvs/openpi-norm/bin/python}
target=${CARGO_TARGET_DIR:-target}
STPI_DATA=${STPI_DATA:-$( [ -x "$target/release/stpi-data" ] && echo "$target/release/stpi-data" \
  || echo "$target/debug/stpi-data")}
root=/work/bench/lerobot_bench threads=$(nproc) frames=600 repeat=50
while [ $# -gt 0 ]; do
  case "$1" in
    --threads) threads=$2; shift 2 ;;
    --root) root=$2; shift 2 ;;
    --frames) frames=$2; shift 2 ;;
    --repeat) repeat=$2; shift 2 ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done
[ -x "$STPI_DATA" ] || { echo "no $STPI_DATA: cargo build --release -p stpi-cli --bin stpi-data" >&2; exit 2; }
root=$(cd "$root" && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# Ours reads the same state as openpi's DROID inputs (joints + measured gripper).
config() {
  cat > "$2" <<EOF
[model]
preset = "paper"
[data]
batch_size = 8
[[data.sources]]
kind = "lerobot"
path = "$1"
state = { kind = "joints" }
[data.sources.features]
views = ["observation.images.exterior_1_left", "observation.images.wrist_left"]
EOF
}
# Seconds of the fastest of 3 runs of `stpi-data stats CONFIG --workers N`.
ours() {
  for _ in 1 2 3; do
    start=$(date +%s.%N)
    "$STPI_DATA" stats "$1" --out "$work/norm_stats.json" --workers "$2" > /dev/null 2>&1
    echo "$start $(date +%s.%N)"
  done | awk '{ t = $2 - $1; if (NR == 1 || t < best) best = t } END { printf "%.4f", best }'
}
config "$root" "$work/bench.toml"
"$PYTHON" scripts/data/repeat_lerobot_table.py "$root" "$work/repeated" "$repeat"
config "$work/repeated" "$work/repeated.toml"
total=$("$PYTHON" -c "import json,sys; print(json.load(open(sys.argv[1]))['total_frames'])" \
  "$root/meta/info.json")
ours_s=$(ours "$work/bench.toml" "$threads")
big_1=$(ours "$work/repeated.toml" 1)
big_n=$(ours "$work/repeated.toml" "$threads")
openpi=$(OMP_NUM_THREADS=$threads "$PYTHON" scripts/bench_stats_reference.py openpi \
  --root "$root" --threads "$threads" --frames "$frames" 2> /dev/null | tail -1)
cp -r "$root" "$work/copy"
lerobot=$(OMP_NUM_THREADS=$threads "$PYTHON" scripts/bench_stats_reference.py lerobot \
  --root "$work/copy" --threads "$threads" --frames "$frames" 2> /dev/null | tail -1)
"$PYTHON" - "$threads" "$total" "$ours_s" "$repeat" "$big_1" "$big_n" "$openpi" "$lerobot" \
  "$STPI_DATA" <<'PY'
import json, sys
threads, total, ours_s, repeat, big_1, big_n = (float(v) for v in sys.argv[1:7])
openpi, lerobot = (json.loads(s) for s in sys.argv[7:9])
ours = total / ours_s
steady_1, steady_n = total * repeat / big_1, total * repeat / big_n
droid, cores = 27e6, 8
# openpi's loader workers are processes decoding in parallel: at best linear in cores. LeRobot's
# script decodes sequentially when the dataset has videos: no gain from cores. Ours: linear from
# the measured N-thread rate (the 1 -> N scaling is printed to check that).
hours = {
    "ours": droid / (steady_n * cores / threads) / 3600,
    "openpi": droid / (openpi["frames_per_s"] * cores / threads) / 3600,
    "lerobot": droid / lerobot["frames_per_s"] / 3600,
}
print(json.dumps({
    "threads": int(threads), "binary": sys.argv[9], "frames": int(total),
    "ours_frames_per_s": round(ours, 1),
    "ours_steady_frames_per_s": round(steady_n, 1),
    "ours_steady_frames_per_s_1_thread": round(steady_1, 1),
    "ours_scaling_1_to_n": round(steady_n / steady_1, 3),
    "openpi_frames_per_s": openpi["frames_per_s"], "openpi_frames": openpi["frames"],
    "lerobot_frames_per_s": lerobot["frames_per_s"], "lerobot_frames": lerobot["frames"],
    "ratio_ours_over_openpi": round(ours / openpi["frames_per_s"], 1),
    "ratio_ours_over_lerobot": round(ours / lerobot["frames_per_s"], 1),
    "ratio_steady_ours_over_openpi": round(steady_n / openpi["frames_per_s"], 1),
    "droid_27m_frames_8_cores_hours": {k: round(v, 3) for k, v in hours.items()},
}))
PY
