#!/usr/bin/env bash
# Makes the venv that `crates/stpi-cli/tests/serve.rs` drives `stpi-serve` from: openpi's client
# as published on PyPI, outside the repository. Usage: scripts/openpi_client_venv.sh [DIR]
# (default: $STPI_OPENPI_CLIENT_VENV, else ~/.cache/stpi/openpi-client, where the test looks). Does nothing when the
# venv already has the pinned version.
set -euo pipefail
venv=${1:-${STPI_OPENPI_CLIENT_VENV:-$HOME/.cache/stpi/openpi-client}}
version=0.1.2
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c \
  "import importlib.metadata as m, sys, typing_extensions; sys.exit(m.version('openpi-client') != '$version')" 2>/dev/null; then
  exit 0
fi
mkdir -p "$(dirname "$venv")"
python3 -m venv "$venv"
# openpi-client imports typing_extensions without declaring it.
"$venv/bin/pip" install -q "openpi-client==$version" "typing_extensions==4.15.0"
