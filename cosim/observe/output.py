"""Run outputs a user opens with the tools they have: metrics.csv and summary.json.

The CSV is written row by row as samples arrive (whole rows, at least once per
simulated second), so an interrupted run still leaves every sample taken so far and a
killed one all but the last second's; summary.json is replaced atomically. Floats are
written with Python's shortest round-trip repr: same run, same bytes.
"""

from __future__ import annotations

import json
import math
import os
import threading
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import astuple
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from cosim.core.types import Sample, SampleColumns, Snapshot

if TYPE_CHECKING:
    import pandas as pd


def format_value(v: object) -> str:
    """CSV cell text: ints as ints, floats by round-trip repr, NaN as empty."""
    if isinstance(v, bool | np.bool_):
        return str(int(v))
    if isinstance(v, int | np.integer):
        return str(int(v))
    f = float(v)  # type: ignore[arg-type]
    return "" if math.isnan(f) else repr(f)


class MetricsCsv:
    """Streams metric rows to DIR/metrics.csv; extra columns (e.g. radio) follow the core.

    Rows wait in memory and reach the file in one write() of whole rows at least once
    per `flush_period_s` of simulated time (and every `flush_every` rows): a process
    killed outright (SIGKILL) leaves a file of whole rows that lacks at most the rows
    of the last simulated second.
    """

    def __init__(
        self,
        path: Path,
        extra_columns: tuple[str, ...] = (),
        flush_every: int = 50,
        flush_period_s: float = 1.0,
    ) -> None:
        self.path = path
        self.extra_columns = extra_columns
        self.flush_every = flush_every
        self.flush_period_s = flush_period_s
        self.rows = 0
        self._pending: list[str] = []
        self._flushed_t_s = -math.inf
        self._fh: IO[bytes] | None = path.open("wb", buffering=0)
        self._pending.append(",".join([*Sample.columns(), *extra_columns]) + "\n")
        self.flush()

    def write(self, s: Sample, extra: dict[str, float] | None = None) -> None:
        """Append one sample row (to the file within `flush_period_s` of simulated time)."""
        if self._fh is None:
            return
        cells = [format_value(v) for v in astuple(s)]
        cells += [format_value((extra or {}).get(c, math.nan)) for c in self.extra_columns]
        self._pending.append(",".join(cells) + "\n")
        self.rows += 1
        due = s.t_s - self._flushed_t_s >= self.flush_period_s - 1e-9
        if due or len(self._pending) >= self.flush_every:
            self.flush()
            self._flushed_t_s = s.t_s

    def flush(self) -> None:
        """Write the pending rows with one write() (a kill cannot cut a row in two)."""
        if self._fh is None or not self._pending:
            return
        data = memoryview("".join(self._pending).encode("utf-8"))
        self._pending.clear()
        while data:  # a raw file may take fewer bytes than offered
            data = data[self._fh.write(data) or 0 :]

    def close(self) -> None:
        """Flush and close (safe to call twice)."""
        if self._fh is not None:
            self.flush()
            self._fh.close()
            self._fh = None


def read_metrics(path: Path) -> dict[str, np.ndarray]:
    """metrics.csv back as one float array per column (for plots and tests)."""
    lines = path.read_text(encoding="utf-8").splitlines()
    header = lines[0].split(",")
    rows = [[float(c) if c else math.nan for c in line.split(",")] for line in lines[1:] if line]
    data = np.array(rows, dtype=float).reshape(-1, len(header))
    return {name: data[:, k] for k, name in enumerate(header)}


class MetricsTable:
    """metrics.csv's table kept in memory as compact columns, for a library caller who
    asked for it (`cosim.run`'s `Run.metrics`): the samples as `SampleColumns`, the
    mode's extra columns (`Snapshot.extra`, in their order) as float64 arrays grown by
    doubling; ~8 bytes a cell, no object per sample. `frame()` gives the DataFrame
    pandas reads from metrics.csv: an extra column of integers only is int64, NaN
    (an empty cell) makes a column float64."""

    def __init__(self) -> None:
        self.samples = SampleColumns()
        self._extra: dict[str, np.ndarray] = {}
        self._ints: dict[str, bool] = {}  # extra columns that held integers only

    def on_sample(self, snap: Snapshot) -> None:
        """Append one sample's row."""
        n = len(self.samples)
        self.samples.append(snap.sample)
        for name, value in (snap.extra or {}).items():
            col = self._extra.get(name)
            if col is None:  # NaN where earlier rows had no such column (metrics.csv: empty)
                col = self._extra[name] = np.full(max(16, n + 1), np.nan)
                self._ints[name] = n == 0
            elif n >= len(col):
                col = self._extra[name] = np.concatenate([col, np.full(len(col), np.nan)])
            col[n] = value
            self._ints[name] &= isinstance(value, int | np.integer | np.bool_)

    def close(self) -> None:
        pass

    def frame(self) -> pd.DataFrame:
        """The table as a DataFrame, metrics.csv's columns in its order."""
        import pandas as pd

        n = len(self.samples)
        data: dict[str, np.ndarray] = dict(self.samples.columns())
        for name, col in self._extra.items():
            values = col[:n]
            data[name] = values.astype(np.int64) if self._ints[name] else values.copy()
        return pd.DataFrame({k: np.array(v) for k, v in data.items()})


class SummarySamples(Sequence):
    """The samples a run's summary reads, and no more: the last one ("final"), and for
    `recovery` the window before the first failure and the last window. A served
    session runs for hours: holding every sample grew ~17 KB per simulated second.

    Holds the samples in [t_fail_s − window_s, t_fail_s) and those within window_s of
    the newest, in time order; `recovery` over them equals `recovery` over every
    sample (the same samples fall in its windows, in the same order).
    """

    def __init__(self, t_fail_s: float | None, window_s: float) -> None:
        self.t_fail_s, self.window_s = t_fail_s, window_s
        self.taken = 0  # samples seen
        self._before: list[Sample] = []
        self._tail: deque[Sample] = deque()

    def append(self, sample: Sample) -> None:
        """See one sample; keep it while a window may need it."""
        self.taken += 1
        t_fail = self.t_fail_s
        if t_fail is not None and t_fail - self.window_s <= sample.t_s < t_fail:
            self._before.append(sample)
        self._tail.append(sample)
        while sample.t_s - self._tail[0].t_s > self.window_s:
            self._tail.popleft()

    def _kept(self) -> list[Sample]:
        """The kept samples in time order (the before-window first, no sample twice)."""
        if not self._before:
            return list(self._tail)
        last = self._before[-1].t_s
        return self._before + [s for s in self._tail if s.t_s > last]

    def __len__(self) -> int:
        return len(self._kept())

    def __getitem__(self, k):
        if k == -1 and self._tail:
            return self._tail[-1]  # "final": the newest, without building the list
        return self._kept()[k]

    def __iter__(self) -> Iterator[Sample]:
        return iter(self._kept())


def recovery(samples: Sequence[Sample], t_fail_s: float, window_s: float) -> dict[str, float]:
    """method.md §10.4: each metric's mean over the last window over its mean over the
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
    """summary.json, pretty-printed, keys in insertion order; NaN written as null.

    Atomic: written to a temporary file beside it, synced, then renamed over it, so a
    reader (or a kill at any moment) sees the old summary or the new one, never half.
    """
    text = json.dumps(_clean(summary), indent=2) + "\n"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        with tmp.open("w", encoding="utf-8") as fh:  # the umask's mode, as a plain write
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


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
