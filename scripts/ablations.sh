#!/usr/bin/env bash
# Trains and evaluates the smoke-scale ablation grid of configs/ablations/ (prompt mask, K,
# observation, generators, framework) and writes a markdown table per ablation, laid out like the paper's
# ablation tables. The paper reports success rate and completion time, which need a simulator;
# the table holds stpi-eval's offline figures instead (see `stpi-eval --help`).
#
#   scripts/ablations.sh                 # → runs/ablations/<name>/ and runs/ablations/ablations.md
#   scripts/ablations.sh /tmp/abl 4      # output folder, Euler steps T for the sampled chunks
#
# At smoke scale (8 steps of a tiny model on fixture data) the numbers only show that every
# switch trains and evaluates end to end; they say nothing about the paper's claims.
set -euo pipefail
cd "$(dirname "$0")/.."

out=${1:-runs/ablations}
steps=${2:-10}
cargo build -p stpi-cli --bins
bin=${CARGO_TARGET_DIR:-target}/debug  # where cargo put the binaries
mkdir -p "$out"
table="$out/ablations.md"
{
  echo "# ST-π ablations at smoke scale"
  echo
  echo "configs/ablations/, trained with stpi-train and evaluated with"
  echo "\`stpi-eval --steps $steps\` over every sample of the configs' sources; $(date -u +%F)."
} >"$table"

section() { # title, config names...
  local title=$1
  shift
  printf '\n## %s\n\n' "$title" >>"$table"
  for name in "$@"; do
    local config="configs/ablations/$name.toml" run="$out/$name"
    echo "== $name"
    rm -rf "$run"
    mkdir -p "$run"
    "$bin/stpi-train" --config "$config" --run-dir "$run" >"$run/train.log" 2>&1 ||
      { cat "$run/train.log"; exit 1; }
    "$bin/stpi-eval" --checkpoint "$run" --steps "$steps" --json "$run/eval.json" \
      --markdown "$table" --label "$name" | tee "$run/eval.txt"
  done
}

section "Prompt mask (high-level spatiotemporal attention)" mask-none mask-bidirectional mask-causal
section "Decomposition granularity K" k-1 k-2 k-3 k-4
section "Observation modality" obs-2d obs-3d obs-4d
section "Motion generators" gen-spatial gen-temporal gen-both
section "Framework (ST-VLM decomposition × ST-AE)" framework-neither framework-no-stae \
  framework-no-decomposition framework-full

echo
cat "$table"
