#!/usr/bin/env bash
# Create .venv (if missing), install the project with its test extra into it, and
# compile the hot loops once into numba's on-disk cache (runs then only load them).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip >/dev/null 2>&1 || true
# (the build backend's warnings about editable installs are noise for a user)
PYTHONWARNINGS=ignore .venv/bin/python -m pip install --quiet -e ".[test]"
# says "compiling …" only when it compiles (a first setup, or sources changed)
.venv/bin/python -m cosim.app.warmup
