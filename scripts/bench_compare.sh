#!/usr/bin/env bash
# Times forward+backward of the same Gemma stack in stpi (Burn/flex) and in PyTorch
# (HF transformers), back to back on the same threads, and prints both JSON lines and the ratio
# of our throughput to PyTorch's (> 1 means we are faster).
#
#   scripts/bench_compare.sh [--threads N] [stpi-bench gemma flags ...]
#   PYTHON=/path/to/venv/bin/python scripts/bench_compare.sh --width 512 --depth 4 --heads 8 \
#       --kv-heads 1 --head-dim 64 --mlp 2048 --seq 256 --batch 2
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-/work/venvs/parity/bin/python}
threads=$(nproc)
args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --threads) threads=$2; shift 2 ;;
    *) args+=("$1"); shift ;;
  esac
done
cargo build --release -q -p stpi-train --bin stpi-bench
ours=$(RAYON_NUM_THREADS=$threads target/release/stpi-bench gemma "${args[@]}")
theirs=$("$PYTHON" scripts/bench_reference.py --threads "$threads" "${args[@]}")
echo "$ours"
echo "$theirs"
"$PYTHON" - "$ours" "$theirs" <<'PY'
import json, sys
ours, theirs = (json.loads(s) for s in sys.argv[1:3])
ratio = ours["tokens_per_s"] / theirs["tokens_per_s"]
print(json.dumps({
    "ratio_ours_over_pytorch": round(ratio, 3),
    "ours_tokens_per_s": round(ours["tokens_per_s"], 1),
    "pytorch_tokens_per_s": round(theirs["tokens_per_s"], 1),
    "ours_peak_rss_mb": ours["peak_rss_mb"],
    "pytorch_peak_rss_mb": theirs["peak_rss_mb"],
    "ours_matmul_gflops": round(ours["matmul_gflops"], 1),
    "pytorch_matmul_gflops": round(theirs["matmul_gflops"], 1),
}))
PY
