"""Run one scenario in a chosen mode and write its outputs (metrics.csv, summary.json).

Modes are small classes with one `run(on_sample, progress)` method, looked up by name,
so adding a mode never threads a flag through the code.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Any, Protocol

from cosim.app.warmup import warm_up
from cosim.core.errors import ScenarioError
from cosim.core.params import Params
from cosim.core.types import ProgressHook, RunResult, SampleHook, Snapshot
from cosim.mavlink.tlog import TlogWriter
from cosim.observe.figures import SNAPSHOTS, SnapshotObserver, render
from cosim.observe.output import MetricsCsv, recovery, write_summary
from cosim.sim.kernel import Kernel
from scenarios import Scenario

log = logging.getLogger(__name__)


class Mode(Protocol):
    """A way of running a scenario: the bare kernel or the co-simulation."""

    def run(self, on_sample: SampleHook | None, progress: ProgressHook | None) -> RunResult: ...


#: (params, seed, frame taps) → a runnable mode; taps see every MAVLink frame batch.
ModeFactory = Callable[[Params, int, list], Mode]


def _kernel(params: Params, seed: int, taps: list) -> Mode:
    return Kernel(params, seed)  # no MAVLink frames: nothing for taps to see


def _cosim(params: Params, seed: int, taps: list) -> Mode:
    from cosim.sim.engine import CoSimulation  # imported late: simpy and MAVLink only here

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


class _Collector:
    """Keeps the samples and events seen so far, for a partial summary on interruption."""

    def __init__(self) -> None:
        self.samples: list = []
        self.events: tuple[dict, ...] = ()
        self.world = None

    def on_sample(self, snap: Snapshot) -> None:
        self.samples.append(snap.sample)
        self.events = snap.events
        self.world = snap.world

    def close(self) -> None:
        pass


class _HeldSignals:
    """SIGINT/SIGTERM only noted while held, acted on at safe points.

    Held while a run computes — a handler that raised wherever the signal landed could
    land inside a callback of compiled (numba) code and turn the interruption into a
    SystemError — and while outputs are written (never half a row). `act`, called in
    plain Python (between samples, after closing), restores the previous handlers and
    hands them a signal caught so far (KeyboardInterrupt, say).
    """

    def __init__(self) -> None:
        self.caught: list[int] = []
        self.previous: dict[int, Any] = {}
        self._installed = False

    def __enter__(self) -> _HeldSignals:
        if threading.current_thread() is threading.main_thread():
            self.previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
            for s in self.previous:
                signal.signal(s, lambda signum, _frame: self.caught.append(signum))
            self._installed = True
        return self

    def __exit__(self, *_exc: object) -> None:
        self._restore()

    def _restore(self) -> None:
        if self._installed:
            for s, handler in self.previous.items():
                signal.signal(s, handler)
            self._installed = False

    def act(self) -> None:
        """Deliver a signal caught so far to the handler it was meant for."""
        if not self.caught:
            return
        self._restore()
        signum = self.caught[0]
        handler = self.previous.get(signum)
        if callable(handler):
            handler(signum, None)
        elif handler == signal.SIG_DFL:
            signal.raise_signal(signum)


@contextmanager
def _signals_deferred(redeliver: bool = True) -> Iterator[None]:
    """Hold SIGINT/SIGTERM while outputs are closed; re-deliver one afterwards if asked."""
    held = _HeldSignals()
    with held:
        yield
    if redeliver:
        held.act()


def _close_all(obs: list[Observer], writer: TlogWriter | None) -> None:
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


def run_scenario(
    scenario: Scenario,
    seed: int,
    out_dir: Path | None,
    mode: str = "cosim",
    observers: list[Observer] | None = None,
    progress: ProgressHook | None = None,
    tlog: Path | None = None,
    figures: bool = True,
    factory: ModeFactory | None = None,
) -> dict[str, Any]:
    """Run and write outputs; returns the summary that summary.json holds.

    `factory` builds the mode instead of `MODES[mode]` (e.g. `cosim serve`'s, which
    carries the edge's settings); `mode` then only names it in the summary.

    With `out_dir`: metrics.csv (streamed), summary.json, and unless `figures` is False
    snapshots.npz, metrics.png and snapshots.png. If the run is interrupted (Ctrl-C,
    SIGTERM as KeyboardInterrupt) or fails, every output is still closed and a partial
    summary.json with "interrupted": true is written before the exception propagates.
    """
    params = scenario.params
    collector = _Collector()
    obs: list[Observer] = [collector, *(observers or [])]
    writer: TlogWriter | None = None
    started = False
    t0 = time.perf_counter()
    load_s = 0.0
    sim = None
    if tlog is not None and mode not in ("cosim", "serve"):
        raise ScenarioError("--tlog needs --mode cosim: the kernel sends no MAVLink frames")
    try:
        for path in (out_dir, tlog.parent if tlog is not None else None):
            if path is not None:
                path.mkdir(parents=True, exist_ok=True)
        load_s = warm_up()  # compiled code loaded before the clock starts
        writer = TlogWriter(tlog) if tlog is not None else None
        taps = [lambda t_us, _link, batch: writer.write(t_us, batch)] if writer else []
        sim = (factory or MODES[mode])(params, seed, taps)
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            extra = tuple(getattr(sim, "extra_columns", ()))
            obs.insert(0, CsvObserver(out_dir / "metrics.csv", extra))
            if figures:
                obs.append(SnapshotObserver(out_dir / SNAPSHOTS, params))

        held = _HeldSignals()

        def on_sample(snap: Snapshot) -> None:
            for o in obs:  # signals are held: none lands inside an observer
                o.on_sample(snap)
            held.act()  # an interruption takes effect here, between samples

        t0 = time.perf_counter()
        started = True
        def on_progress(fraction: float) -> None:
            if progress is not None:
                progress(fraction)
            held.act()

        with held:
            result = sim.run(on_sample, on_progress)
            held.act()
    except BaseException as exc:
        with _signals_deferred(redeliver=False):
            _close_all(obs, writer)
            if out_dir is not None and started:
                stats = sim.stats_so_far() if hasattr(sim, "stats_so_far") else {}
                summary = partial_summary(scenario, seed, mode, collector, t0, exc, load_s, stats)
                _add_tlog(summary, writer, tlog)
                write_summary(out_dir / "summary.json", summary)
        raise
    with _signals_deferred():
        _close_all(obs, writer)
        summary = make_summary(scenario, seed, mode, result, time.perf_counter() - t0, load_s)
        _add_tlog(summary, writer, tlog)
        if out_dir is not None:
            write_summary(out_dir / "summary.json", summary)
    if out_dir is not None and figures:
        t_fig = time.perf_counter()
        render(out_dir)
        log.debug("figures in %.2f s", time.perf_counter() - t_fig)
    return summary


def _add_tlog(summary: dict[str, Any], writer: TlogWriter | None, tlog: Path | None) -> None:
    if writer is not None:
        summary["tlog"] = {"path": str(tlog), "frames": writer.frames}


def partial_summary(
    scenario: Scenario,
    seed: int,
    mode: str,
    collector: _Collector,
    t0: float,
    exc: BaseException,
    load_s: float = 0.0,
    stats: dict | None = None,
) -> dict[str, Any]:
    """summary.json of a run that stopped early: what was sampled, and why it stopped."""
    wall = time.perf_counter() - t0
    samples = collector.samples
    result = RunResult(samples, collector.world, wall, 0, stats or {}, list(collector.events))
    summary = make_summary(scenario, seed, mode, result, wall, load_s)
    summary["interrupted"] = True
    summary["interruption"] = getattr(exc, "reason", None) or type(exc).__name__
    summary["sampled_until_s"] = samples[-1].t_s if samples else None
    for key in ("steps", "steps_per_s", "realtime_factor"):
        summary.pop(key, None)
    return summary


def make_summary(
    scenario: Scenario,
    seed: int,
    mode: str,
    result: RunResult,
    total_wall_s: float,
    load_s: float = 0.0,
) -> dict[str, Any]:
    """What summary.json records: inputs, final metrics, resilience, speed, counters.

    `realtime_factor` and `steps_per_s` count the simulation only (`wall_time_s`);
    `load_s` is the time spent loading (or compiling) the compiled loops before it.
    """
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
        "load_s": load_s,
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
