#!/usr/bin/env bash
# Samples/s of stpi's loader (`stpi-bench loader`) against LeRobot's (`LeRobotDataset` under a
# torch DataLoader, `scripts/bench_loader_lerobot.py`) on the dataset of
# `scripts/data/make_lerobot_bench.py`: W = 4 frames of both 224² views, batches of 8, random
# indices, at 1 and 2 workers; LeRobot with its default video backend and with pyav. The sides
# run back to back per worker count on the same threads. Prints every JSON line, then one line
# per worker count with the ratios ours / theirs (> 1: ours is faster). Builds nothing: it runs
# the release stpi-bench (`cargo build --release -p stpi-cli --bin stpi-bench` first).
#
#   scripts/bench_loader_compare.sh [--threads N] [--workers "1 2"] [--batches N] \
#       [--root /work/bench/lerobot_bench]
#   (also: scripts/bench_compare.sh loader ...)
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-/work/venvs/lerobot/bin/python}
BENCH=${STPI_BENCH:-${CARGO_TARGET_DIR:-target}/release/stpi-bench}
threads=$(nproc)
workers="1 2"
batches=20
root=/work/bench/lerobot_bench
while [ $# -gt 0 ]; do
  case "$1" in
    --threads) threads=$2; shift 2 ;;
    --workers) workers=$2; shift 2 ;;
    --batches) batches=$2; shift 2 ;;
    --root) root=$2; shift 2 ;;
    *) echo "unknown flag $1" >&2; exit 2 ;;
  esac
done
if [ ! -x "$BENCH" ]; then
  echo "no $BENCH: build it first (cargo build --release -p stpi-cli --bin stpi-bench)" >&2
  exit 1
fi
if [ ! -f "$root/READY" ]; then
  echo "no dataset at $root: run scripts/data/make_lerobot_bench.py $root" >&2
  exit 1
fi
common=(--window 4 --batch 8 --warmup 4 --batches "$batches")
for w in $workers; do
  ours=$(RAYON_NUM_THREADS=$threads "$BENCH" loader --data "$root/stpi.toml" --workers "$w" \
    --views 2 --image-size 224 "${common[@]}")
  default=$("$PYTHON" scripts/bench_loader_lerobot.py --root "$root" --workers "$w" \
    --threads "$threads" "${common[@]}")
  pyav=$("$PYTHON" scripts/bench_loader_lerobot.py --root "$root" --workers "$w" \
    --threads "$threads" --backend pyav "${common[@]}")
  echo "$ours"
  echo "$default"
  echo "$pyav"
  "$PYTHON" - "$ours" "$default" "$pyav" <<'PY'
import json, sys
ours, default, pyav = (json.loads(s) for s in sys.argv[1:4])
rate = ours["timing"]["samples_per_s"]
print(json.dumps({
    "workers": ours["case"]["workers"],
    "ours_samples_per_s": round(rate, 2),
    f"lerobot_{default['backend']}_samples_per_s": default["samples_per_s"],
    "lerobot_pyav_samples_per_s": pyav["samples_per_s"],
    f"ratio_ours_over_lerobot_{default['backend']}": round(rate / default["samples_per_s"], 2),
    "ratio_ours_over_lerobot_pyav": round(rate / pyav["samples_per_s"], 2),
    "loadavg_1m": pyav["loadavg_1m"],
}))
PY
done
