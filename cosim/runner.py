"""Run one scenario in a chosen mode and write its outputs (metrics.csv, summary.json).

Modes are small classes with one `run(on_sample, progress)` method, looked up by name,
so adding a mode never threads a flag through the code.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any, Protocol

from cosim.kernel import Kernel, ProgressHook, RunResult, SampleHook, Snapshot
from cosim.output import MetricsCsv, recovery, write_summary
from cosim.params import Params
from cosim.tlog import TlogWriter
from scenarios import Scenario, ScenarioError

log = logging.getLogger(__name__)


class Mode(Protocol):
    """A way of running a scenario: the bare kernel or the co-simulation."""

    def run(self, on_sample: SampleHook | None, progress: ProgressHook | None) -> RunResult: ...


#: (params, seed, frame taps) → a runnable mode; taps see every MAVLink frame batch.
ModeFactory = Callable[[Params, int, list], Mode]


def _kernel(params: Params, seed: int, taps: list) -> Mode:
    if taps:
        raise ScenarioError("--tlog needs --mode cosim: the kernel sends no MAVLink frames")
    return Kernel(params, seed)


def _cosim(params: Params, seed: int, taps: list) -> Mode:
    from cosim.engine import CoSimulation  # imported late: simpy and MAVLink only here

    return CoSimulation(params, seed, taps)


MODES: dict[str, ModeFactory] = {"kernel": _kernel, "cosim": _cosim}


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


def run_scenario(
    scenario: Scenario,
    seed: int,
    out_dir: Path | None,
    mode: str = "cosim",
    observers: list[Observer] | None = None,
    progress: ProgressHook | None = None,
    tlog: Path | None = None,
) -> dict[str, Any]:
    """Run and write outputs; returns the summary that summary.json holds."""
    params = scenario.params
    writer = TlogWriter(tlog) if tlog is not None and mode == "cosim" else None
    taps = [lambda t_us, _link, batch: writer.write(t_us, batch)] if writer else []
    if tlog is not None and writer is None:
        taps = [None]  # let the mode refuse it with its own message
    sim = MODES[mode](params, seed, taps)
    obs: list[Observer] = list(observers or [])
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        extra = tuple(getattr(sim, "extra_columns", ()))
        obs.insert(0, CsvObserver(out_dir / "metrics.csv", extra))

    def on_sample(snap: Snapshot) -> None:
        for o in obs:
            o.on_sample(snap)

    t0 = time.perf_counter()
    try:
        result = sim.run(on_sample, progress)
    finally:
        for o in obs:
            o.close()
        if writer is not None:
            writer.close()
    summary = make_summary(scenario, seed, mode, result, time.perf_counter() - t0)
    if writer is not None:
        summary["tlog"] = {"path": str(tlog), "frames": writer.frames}
    if out_dir is not None:
        write_summary(out_dir / "summary.json", summary)
    return summary


def make_summary(
    scenario: Scenario, seed: int, mode: str, result: RunResult, total_wall_s: float
) -> dict[str, Any]:
    """What summary.json records: inputs, final metrics, resilience, speed, counters."""
    params = scenario.params
    final = asdict(result.samples[-1]) if result.samples else {}
    summary: dict[str, Any] = {
        "scenario": scenario.name,
        "description": scenario.description,
        "seed": seed,
        "mode": mode,
        "parameters": params.model_dump(mode="json"),
        "final": final,
        "wall_time_s": result.wall_s,
        "total_wall_time_s": total_wall_s,
        "steps": result.steps,
        "steps_per_s": result.steps / result.wall_s if result.wall_s > 0 else math.nan,
        "realtime_factor": params.duration_s / result.wall_s if result.wall_s > 0 else math.nan,
        "stats": result.stats,
        "events": result.events,
    }

    if params.failures and result.samples:
        t_fail = min(e.t_s for e in params.failures)
        summary["recovery"] = recovery(result.samples, t_fail, params.window_s)
    return summary
