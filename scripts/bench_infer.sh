#!/usr/bin/env bash
# `scripts/bench_compare.sh infer`: one action chunk of ours (`stpi-bench infer --chunk-only`)
# against the same network's sampling in PyTorch (`bench_reference.py --infer`, eager and
# torch.compile), back to back on the same threads. Builds nothing. Prints both JSON lines, then
# one line with the p50/p90 latencies and the ratios ours / PyTorch (< 1: we are faster).
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-/work/venvs/parity/bin/python}
bench=${STPI_BENCH:-${CARGO_TARGET_DIR:-target}/release/stpi-bench}
threads=$(nproc) preset=mid batch=1 steps=10 warmup=3 iters=20 compile=--compile
while [ $# -gt 0 ]; do
  case "$1" in
    --threads) threads=$2; shift 2 ;;
    --preset) preset=$2; shift 2 ;;
    --batch) batch=$2; shift 2 ;;
    --steps) steps=$2; shift 2 ;;
    --warmup) warmup=$2; shift 2 ;;
    --iters) iters=$2; shift 2 ;;
    --eager-only) compile=; shift ;;
    *) echo "bench_compare.sh infer: unknown argument $1" >&2; exit 2 ;;
  esac
done
if [ ! -x "$bench" ]; then
  echo "bench_compare.sh infer: no $bench; build it first (cargo build --release -p stpi-cli --bin stpi-bench) or set STPI_BENCH" >&2
  exit 2
fi
common=(--batch "$batch" --steps "$steps" --warmup "$warmup" --iters "$iters")
ours=$(RAYON_NUM_THREADS=$threads "$bench" infer --preset "$preset" --chunk-only "${common[@]}")
theirs=$("$PYTHON" scripts/bench_reference.py --threads "$threads" --stpi "$preset" --infer $compile --compile-budget-s 900 "${common[@]}")
echo "$ours"
echo "$theirs"
"$PYTHON" - "$ours" "$theirs" <<'PY'
import json, sys
ours, theirs = (json.loads(s) for s in sys.argv[1:3])
t = ours["timing"]
line = {
    "preset": theirs["preset"], "threads": theirs["threads"], "batch": t["batch"],
    "sampler_steps": t["sampler_steps"], "iters": theirs["iters"],
    "ours_chunk_ms_p50": round(t["chunk_ms_p50"], 1), "ours_chunk_ms_p90": round(t["chunk_ms_p90"], 1),
    "ours_plan_sample_ms": [round(t["plan_ms"], 1), round(t["sample_ms"], 1)],
}
for name in ("eager", "compiled"):
    if name in theirs:
        r = theirs[name]
        line[f"{name}_chunk_ms_p50"] = r["chunk_ms_p50"]
        line[f"{name}_chunk_ms_p90"] = r["chunk_ms_p90"]
        line[f"{name}_plan_sample_ms"] = [round(r["plan_ms_p50"], 1), round(r["sample_ms_p50"], 1)]
        line[f"ratio_p50_ours_over_{name}"] = round(t["chunk_ms_p50"] / r["chunk_ms_p50"], 3)
        line[f"ratio_p90_ours_over_{name}"] = round(t["chunk_ms_p90"] / r["chunk_ms_p90"], 3)
for key in ("compile_s", "compile_error"):
    if key in theirs:
        line[key] = theirs[key]
line["ours_matmul_gflops"] = round(ours["matmul_gflops"], 1)
line["pytorch_matmul_gflops"] = theirs["matmul_gflops"]
line["loadavg_1m"] = theirs["loadavg_1m"]
print(json.dumps(line))
PY
