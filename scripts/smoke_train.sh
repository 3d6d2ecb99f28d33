#!/usr/bin/env bash
# The main job at smoke scale: build everything (tests too), then train the paper's three stages
# chained on the fixture datasets — stage 1 on ScanNet, stage 2 (2a then 2b) on DROID-ST from
# stage 1's weights, stage 3 on DROID-ST + STAR from stage 2's — each in runs/smoke/stageN/.
# Re-running starts the runs over (--restart).
set -euo pipefail
cd "$(dirname "$0")/.."

# rav1d's AV1 assembly (the default `av1-asm` feature) needs nasm on x86-64: installed here
# where apt can, as .ci/run does; elsewhere the build stops with rav1d's message naming it.
if [ "$(uname -m)" = x86_64 ] && ! command -v nasm >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then apt=(apt-get); else apt=(sudo apt-get); fi
  if command -v apt-get >/dev/null 2>&1; then
    "${apt[@]}" install -y -q nasm >/dev/null ||
      { "${apt[@]}" update -q >/dev/null && "${apt[@]}" install -y -q nasm >/dev/null; }
  else
    echo "smoke_train.sh: install nasm (>= 2.14) for rav1d's assembly, or build with --no-default-features" >&2
  fi
fi

cargo build --workspace --all-targets
# Where cargo put the binaries: CARGO_TARGET_DIR when set, as cargo itself reads it.
train=${CARGO_TARGET_DIR:-target}/debug/stpi-train
$train --config configs/smoke/stage1.toml --stage 1 --restart
$train --config configs/smoke/stage2.toml --stage 2 --restart --init-from runs/smoke/stage1
$train --config configs/smoke/stage3.toml --stage 3 --restart --init-from runs/smoke/stage2
echo "loss curves: runs/smoke/stage{1,2,3}/loss.png; checkpoints: runs/smoke/stage*/checkpoints/"
