#!/usr/bin/env bash
# Times forward+backward of the same Gemma stack, or (`step`) a full ST-π training step, in stpi
# (Burn/flex) and in PyTorch (HF transformers), back to back on the same threads, and prints both
# JSON lines and the ratio of our throughput to PyTorch's (> 1 means we are faster).
#
#   scripts/bench_compare.sh [--threads N] [stpi-bench gemma flags ...]
#   scripts/bench_compare.sh step [--threads N] --preset mid --batch 2 [--warmup N --iters N]
#   scripts/bench_compare.sh loader [--threads N] [--workers "1 2"]   (bench_loader_compare.sh)
#   scripts/bench_compare.sh infer [--threads N] [--preset mid] [--eager-only] [--warmup N --iters N]
#   PYTHON=/path/to/venv/bin/python scripts/bench_compare.sh --width 512 --depth 4 --heads 8 \
#       --kv-heads 1 --head-dim 64 --mlp 2048 --seq 256 --batch 2
#
# `loader` (bench_loader_compare.sh) and `infer` (bench_infer.sh) have their own scripts, which
# build nothing: they run the release stpi-bench ($STPI_BENCH, default under $CARGO_TARGET_DIR or
# target/). `infer` compares the latency of one action chunk (plan + T Euler steps over its
# cache, batch 1) with `scripts/bench_reference.py --infer` in eager PyTorch and under
# torch.compile (a ratio < 1 means we are faster).
set -euo pipefail
cd "$(dirname "$0")/.."
case "${1:-}" in
  loader) shift; exec scripts/bench_loader_compare.sh "$@" ;;
  infer) shift; exec scripts/bench_infer.sh "$@" ;;
esac
PYTHON=${PYTHON:-/work/venvs/parity/bin/python}
threads=$(nproc)
mode=gemma
if [ "${1:-}" = step ]; then mode=step; shift; fi
args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --threads) threads=$2; shift 2 ;;
    *) args+=("$1"); shift ;;
  esac
done
cargo build --release -q -p stpi-cli --bin stpi-bench
ours=$(RAYON_NUM_THREADS=$threads target/release/stpi-bench "$mode" "${args[@]}")
if [ "$mode" = step ]; then
  # `--preset NAME` of stpi-bench is `--stpi NAME` of the reference.
  ref_args=("${args[@]/--preset/--stpi}")
else
  ref_args=("${args[@]}")
fi
theirs=$("$PYTHON" scripts/bench_reference.py --threads "$threads" "${ref_args[@]}")
echo "$ours"
echo "$theirs"
"$PYTHON" - "$ours" "$theirs" <<'PY'
import json, sys
ours, theirs = (json.loads(s) for s in sys.argv[1:3])
if "timing" in ours:  # a training step
    t = ours["timing"]
    print(json.dumps({
        "ratio_ours_over_pytorch": round(t["samples_per_s"] / theirs["samples_per_s"], 3),
        "ours_samples_per_s": round(t["samples_per_s"], 3),
        "pytorch_samples_per_s": theirs["samples_per_s"],
        "ours_ms_fwd_bwd_opt": [round(t[k]) for k in ("forward_ms", "backward_ms", "optimizer_ms")],
        "pytorch_ms_fwd_bwd_opt": [round(theirs[k]) for k in ("forward_ms", "backward_ms", "optimizer_ms")],
        "ours_peak_rss_mb": round(t["peak_rss_mb"]),
        "pytorch_peak_rss_mb": theirs["peak_rss_mb"],
        "pytorch_base_rss_mb": theirs["base_rss_mb"],
        # Both sides do the same FLOPs (torch's count of the step's matmuls).
        "ours_achieved_gflops": round(theirs["model_gflop_per_step"] * t["samples_per_s"] / t["batch"], 1),
        "pytorch_achieved_gflops": theirs["achieved_gflops"],
        "ours_matmul_gflops": round(ours["matmul_gflops"], 1),
        "pytorch_matmul_gflops": round(theirs["matmul_gflops"], 1),
        "loadavg_1m": theirs["loadavg_1m"],
    }))
    sys.exit()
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
