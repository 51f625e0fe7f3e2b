"""Run the `cosim` command in a fresh process, as a user would (shared by the CLI tests)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "OPENBLAS_NUM_THREADS": "1",
       "OMP_NUM_THREADS": "1"}  # fmt: skip


def cosim(*args: str, timeout_s: float = 300.0) -> subprocess.CompletedProcess:
    """`python -m cosim ARGS` from the project root: exit code, stdout and stderr as text."""
    return subprocess.run(
        [sys.executable, "-m", "cosim", *args],
        capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=timeout_s,
    )  # fmt: skip
