#!/usr/bin/env bash
# Set up, then co-simulate the paper scenario; outputs land in out/paper/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out/paper
.venv/bin/cosim run paper --seed 0 --out out/paper \
  --tlog out/paper/run.tlog --rrd out/paper/run.rrd "$@"
