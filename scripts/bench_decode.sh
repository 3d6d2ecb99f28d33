#!/usr/bin/env bash
# AV1 decoding: frames/s of stpi's in-process decoder (rav1d, `stpi-bench decode`) against
# libdav1d through PyAV (`scripts/bench_decode.py`) on the same file and decoder thread count,
# one pass of each in turn; prints every pass's JSON line, then one with the medians and the
# ratio (> 1 means we are faster).
# Builds nothing: it runs $STPI_BENCH (default target/release/stpi-bench, under
# $CARGO_TARGET_DIR where set; build it with `cargo build --release -p stpi-cli --bin
# stpi-bench`, which includes rav1d's assembly, or add `--no-default-features` for the
# pure-Rust decoder).
#
#   scripts/bench_decode.sh [--video FILE.mp4] [--frames N] [--threads N] [--window W] [--passes N]
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-/work/venvs/lerobot/bin/python}
BENCH=${STPI_BENCH:-${CARGO_TARGET_DIR:-target}/release/stpi-bench}
video=/work/bench/lerobot_bench/videos/observation.images.exterior_1_left/chunk-000/file-000.mp4
frames=1200 threads=1 passes=3 window=()
while [ $# -gt 0 ]; do
  case "$1" in
    --video) video=$2; shift 2 ;;
    --frames) frames=$2; shift 2 ;;
    --threads) threads=$2; shift 2 ;;
    --passes) passes=$2; shift 2 ;;
    --window) window=(--window "$2"); shift 2 ;;
    *) echo "bench_decode.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
[ -x "$BENCH" ] || { echo "bench_decode.sh: no $BENCH (build it, or set STPI_BENCH)" >&2; exit 2; }
# One pass of each side at a time, alternating, so that a loaded machine slows both alike.
ours=() theirs=()
for _ in $(seq "$passes"); do
  ours+=("$(RAYON_NUM_THREADS=1 "$BENCH" decode --video "$video" --frames "$frames" \
    --threads "$threads" --passes 1 "${window[@]}")")
  theirs+=("$("$PYTHON" scripts/bench_decode.py --video "$video" --frames "$frames" \
    --threads "$threads" --passes 1)")
done
printf '%s\n' "${ours[@]}" "${theirs[@]}"
"$PYTHON" - "${ours[@]}" "${theirs[@]}" <<'PY'
import json, statistics, sys
runs = [json.loads(s) for s in sys.argv[1:]]
ours, theirs = runs[: len(runs) // 2], runs[len(runs) // 2 :]
med = lambda xs: round(statistics.median(xs), 1)
mine = med([o["timing"]["sequential_frames_per_s"] for o in ours])
rgb = med([t["rgb_frames_per_s"] for t in theirs])
tc = [t["torchcodec_rgb_frames_per_s"] for t in theirs]
out = {
    "ratio_ours_over_pyav_rgb": round(mine / rgb, 3),
    "ours_frames_per_s": mine,
    "pyav_rgb_frames_per_s": rgb,
    "pyav_decode_only_frames_per_s": med([t["decode_only_frames_per_s"] for t in theirs]),
    "torchcodec_rgb_frames_per_s": None if None in tc else med(tc),
    "asm": ours[0]["asm"],
    "decoder_threads": ours[0]["decoder_threads"],
    "frames": ours[0]["timing"]["frames"],
    "passes": len(ours),
    "loadavg_1m": theirs[-1]["loadavg_1m"],
}
if ours[0]["timing"].get("window"):
    w = [o["timing"]["window"] for o in ours]
    out["window"] = {"window": w[0]["window"], "windows": w[0]["windows"]}
    for k in ("fresh_frames_per_s", "kept_frames_per_s", "kept_sorted_frames_per_s"):
        out["window"][k] = med([x[k] for x in w])
print(json.dumps(out))
PY
