#!/usr/bin/env bash
# Makes the venv that `scripts/bench_stats.sh` runs openpi's and LeRobot's norm statistics in: a
# venv layered over a lerobot 0.4.4 + torch venv (LEROBOT_VENV) with openpi's sources (OPENPI_SRC,
# a checkout's `src`) on its path and the one package openpi's `normalize.py` adds, numpydantic.
# openpi's own environment pins a lerobot that cannot read v3.0 datasets, hence the layering.
# Usage: scripts/openpi_norm_venv.sh [DIR]   (default /work/venvs/openpi-norm)
set -euo pipefail
venv=${1:-/work/venvs/openpi-norm}
lerobot=${LEROBOT_VENV:-/work/venvs/lerobot}
openpi=${OPENPI_SRC:-/work/venvs/openpi-src/src}
"$lerobot/bin/python" -m venv "$venv"
site=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
"$lerobot/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])' > "$site/lerobot-venv.pth"
echo "$openpi" > "$site/openpi-src.pth"
"$venv/bin/pip" install -q "numpydantic==2.0.0"
"$venv/bin/python" -c "import lerobot, openpi.shared.normalize"
