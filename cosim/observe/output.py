"""Run outputs a user opens with the tools they have: metrics.csv and summary.json.

The CSV is written row by row as samples arrive (flushed now and then), so an
interrupted run still leaves every sample taken so far. Floats are written with
Python's shortest round-trip repr: same run, same bytes.
"""

from __future__ import annotations

import json
import math
from dataclasses import astuple
from pathlib import Path
from typing import IO, Any

import numpy as np

from cosim.core.types import Sample


def format_value(v: object) -> str:
    """CSV cell text: ints as ints, floats by round-trip repr, NaN as empty."""
    if isinstance(v, bool | np.bool_):
        return str(int(v))
    if isinstance(v, int | np.integer):
        return str(int(v))
    f = float(v)  # type: ignore[arg-type]
    return "" if math.isnan(f) else repr(f)


class MetricsCsv:
    """Streams metric rows to DIR/metrics.csv; extra columns (e.g. radio) follow the core."""

    def __init__(self, path: Path, extra_columns: tuple[str, ...] = (), flush_every: int = 50):
        self.path = path
        self.extra_columns = extra_columns
        self.flush_every = flush_every
        self.rows = 0
        self._fh: IO[str] | None = path.open("w", encoding="utf-8", newline="")
        self._fh.write(",".join([*Sample.columns(), *extra_columns]) + "\n")

    def write(self, s: Sample, extra: dict[str, float] | None = None) -> None:
        """Append one sample row."""
        if self._fh is None:
            return
        cells = [format_value(v) for v in astuple(s)]
        cells += [format_value((extra or {}).get(c, math.nan)) for c in self.extra_columns]
        self._fh.write(",".join(cells) + "\n")
        self.rows += 1
        if self.rows % self.flush_every == 0:
            self._fh.flush()

    def close(self) -> None:
        """Flush and close (safe to call twice)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def read_metrics(path: Path) -> dict[str, np.ndarray]:
    """metrics.csv back as one float array per column (for plots and tests)."""
    lines = path.read_text(encoding="utf-8").splitlines()
    header = lines[0].split(",")
    rows = [[float(c) if c else math.nan for c in line.split(",")] for line in lines[1:] if line]
    data = np.array(rows, dtype=float).reshape(-1, len(header))
    return {name: data[:, k] for k, name in enumerate(header)}


def recovery(samples: list[Sample], t_fail_s: float, window_s: float) -> dict[str, float]:
    """SPEC §10.4: each metric's mean over the last window over its mean over the
    window before the failure (NaN where a window is empty or its mean is 0)."""
    t = np.array([s.t_s for s in samples])
    before = (t >= t_fail_s - window_s) & (t < t_fail_s)
    last = t >= t[-1] - window_s + 1e-9 if len(t) else before
    out = {}
    for name in ("coverage", "info_penetration", "fiedler"):
        v = np.array([getattr(s, name) for s in samples])
        b = v[before].mean() if before.any() else math.nan
        a = v[last].mean() if last.any() else math.nan
        out[name] = float(a / b) if b and not math.isnan(b) else math.nan
    return out


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    """summary.json, pretty-printed, keys in insertion order; NaN written as null."""
    path.write_text(json.dumps(_clean(summary), indent=2) + "\n", encoding="utf-8")


def _clean(x: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, NaN/inf to None."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        f = float(x)
        return f if math.isfinite(f) else None
    return x
