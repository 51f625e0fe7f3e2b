"""What sees a run's samples: the observer protocol, metrics.csv, and the collector that
keeps what a partial summary needs."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Protocol

from cosim.core.params import Params
from cosim.core.types import Snapshot
from cosim.mavlink.tlog import TlogWriter
from cosim.observe.output import MetricsCsv, SummarySamples

log = logging.getLogger(__name__)


class Observer(Protocol):
    """Sees every metrics sample of a run; closed once at the end (even on errors)."""

    def on_sample(self, snap: Snapshot) -> None: ...

    def close(self) -> None: ...


class CsvObserver:
    """Streams the samples to metrics.csv."""

    def __init__(self, path: Path, extra_columns: tuple[str, ...] = ()) -> None:
        self.csv = MetricsCsv(path, extra_columns)

    def on_sample(self, snap: Snapshot) -> None:
        self.csv.write(snap.sample, snap.extra)

    def close(self) -> None:
        self.csv.close()


class Collector:
    """Keeps what a summary needs of the samples (`SummarySamples`: the last one, the
    recovery windows; a bounded few, however long the run) and the latest events and
    world, for a partial summary on interruption. The run itself puts its samples in
    `samples` (the mode's sink), so they are held once."""

    def __init__(self, params: Params) -> None:
        t_fail = min((e.t_s for e in params.failures), default=None)
        self.samples = SummarySamples(t_fail, params.window_s)
        self.events: tuple[dict, ...] = ()
        self.world = None

    def on_sample(self, snap: Snapshot) -> None:
        self.events = snap.events
        self.world = snap.world

    def close(self) -> None:
        pass


def close_all(obs: list[Observer], writer: TlogWriter | None) -> None:
    """Close every observer and the tlog even if one of them fails."""
    errors: list[BaseException] = []
    for o in obs:
        try:
            o.close()
        except Exception as exc:  # keep closing the others
            log.error("closing %s failed: %s", type(o).__name__, exc)
            errors.append(exc)
    if writer is not None:
        writer.close()
    if errors:
        raise errors[0]
