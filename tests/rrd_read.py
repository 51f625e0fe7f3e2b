"""Reading a rerun recording back, for the tests: every component of every entity by time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr

from cosim.observe.frame import TIMELINE


def read_rrd(path: Path) -> dict[str, dict[str, tuple[np.ndarray, list]]]:
    """entity → component → (sim_time seconds, one value list per row), sorted by time.

    Static components get time NaN. Needs the file footer (a closed recording).
    """
    parts: dict[str, dict[str, list]] = {}
    for chunk in rr.chunk.RrdReader(str(path)).store().stream():
        rb = chunk.to_record_batch()
        names = rb.schema.names
        if TIMELINE in names:
            t = rb.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False) / 1e9
        else:
            t = np.full(rb.num_rows, np.nan)
        comps = parts.setdefault(chunk.entity_path, {})
        for name in names:
            if name == TIMELINE or name.startswith("rerun.controls"):
                continue
            comps.setdefault(name, []).append((t, rb.column(name).to_pylist()))
    return {entity: _by_time(comps) for entity, comps in parts.items()}


def _by_time(comps: dict[str, list]) -> dict[str, tuple[np.ndarray, list]]:
    """Each component's chunks as one (times, rows) pair, stably sorted by time."""
    out = {}
    for name, chunks in comps.items():
        t = np.concatenate([c[0] for c in chunks])
        values = [v for c in chunks for v in c[1]]
        order = np.argsort(t, kind="stable")
        out[name] = (t[order], [values[k] for k in order])
    return out
