#!/usr/bin/env bash
# The main job at smoke scale: build everything (tests too), then train the paper's three stages
# chained on the fixture datasets — stage 1 on ScanNet, stage 2 (2a then 2b) on DROID-ST from
# stage 1's weights, stage 3 on DROID-ST + STAR from stage 2's — each in runs/smoke/stageN/.
# Re-running starts the runs over (--restart).
set -euo pipefail
cd "$(dirname "$0")/.."

cargo build --workspace --all-targets
# Where cargo put the binaries: CARGO_TARGET_DIR when set, as cargo itself reads it.
train=${CARGO_TARGET_DIR:-target}/debug/stpi-train
$train --config configs/smoke/stage1.toml --stage 1 --restart
$train --config configs/smoke/stage2.toml --stage 2 --restart --init-from runs/smoke/stage1
$train --config configs/smoke/stage3.toml --stage 3 --restart --init-from runs/smoke/stage2
echo "loss curves: runs/smoke/stage{1,2,3}/loss.png; checkpoints: runs/smoke/stage*/checkpoints/"
