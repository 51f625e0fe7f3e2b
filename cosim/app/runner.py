"""Run one scenario in a chosen mode and write its outputs (metrics.csv, summary.json).

The orchestration only: modes (`cosim.app.modes`), the resource estimate
(`cosim.app.resources`), observers (`cosim.app.observers`), signals
(`cosim.app.signals`) and summaries (`cosim.app.summary`) are their own modules. Before
anything is allocated the run's memory and time are estimated: a run that cannot fit is
refused in one line, a long one announced. summary.json says "running" from the start and
is replaced atomically by the end's ("complete", "interrupted", "failed").
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from cosim.app.modes import MODES, ModeFactory
from cosim.app.observers import Collector, CsvObserver, Observer, close_all
from cosim.app.resources import Estimate, check_resources
from cosim.app.signals import HeldSignals, signals_deferred
from cosim.app.summary import (
    add_tlog,
    final_summary,
    make_summary,
    partial_summary,
    run_info,
    start_summary,
    stop_status,
)
from cosim.app.warmup import warm_up
from cosim.core.errors import ScenarioError
from cosim.core.types import ProgressHook, Snapshot
from cosim.mavlink.messages import networks_for
from cosim.mavlink.tlog import TlogWriter
from cosim.observe.output import write_summary
from cosim.scenarios import Scenario

log = logging.getLogger(__name__)

__all__ = ["MODES", "check_resources", "make_summary", "run_scenario"]


def tlog_writer(tlog: Path | None, n_maps: int) -> TlogWriter | None:
    """The run's tlog writer (None without --tlog), flushed at every batch; told how many
    networks the run has, so that it spools the shared frames only while a network's
    file may still open (a run of ≤ 254 MAPs, every served one: never)."""
    if tlog is None:
        return None
    return TlogWriter(tlog, flush_every=1, networks=networks_for(n_maps))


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
    *,
    force: bool = False,
    resources: Estimate | None = None,
    rrd: Path | None = None,
    snapshots: Observer | None = None,
) -> dict[str, Any]:
    """Run and write outputs; returns the summary that summary.json holds.

    `snapshots`: the observer keeping the figures' snapshots (default: one saving
    out_dir/snapshots.npz when `figures`). `factory` builds the mode instead of
    `MODES[mode]` (e.g. `cosim serve`'s, which carries the edge's settings); `mode` then
    only names it in the summary.

    First the resources: `check_resources` refuses a run that cannot fit in memory
    (unless `force`); a caller that checked already passes its `resources`.

    With `out_dir`: summary.json at once with "status": "running" (what is known at
    the start, `rrd` the recording's path for `cosim repair`), metrics.csv (streamed,
    flushed once per simulated second), and unless `figures` is False snapshots.npz,
    metrics.png and snapshots.png. summary.json is replaced atomically at the end:
    "status": "complete"; or, if the run is interrupted (Ctrl-C, SIGTERM as
    KeyboardInterrupt) or fails, "interrupted" or "failed" with "interrupted": true,
    after every output is closed and before the exception propagates. A run killed
    outright keeps "running" (`cosim repair` marks it "killed").
    """
    params = scenario.params
    if tlog is not None and mode not in ("cosim", "serve"):
        raise ScenarioError("--tlog needs --mode cosim: the kernel sends no MAVLink frames")
    if resources is None:
        resources = check_resources(
            params, mode, recording=bool(observers), figures=figures and out_dir is not None,
            force=force, paced=factory is not None,
        )  # fmt: skip
    collector = Collector(params)
    obs: list[Observer] = [collector, *(observers or [])]
    writer: TlogWriter | None = None
    started = False
    t0 = time.perf_counter()
    load_s = 0.0
    sim = None
    info = run_info(resources, tlog, rrd)
    summary_path = out_dir / "summary.json" if out_dir is not None else None
    try:
        for path in (out_dir, tlog.parent if tlog is not None else None):
            if path is not None:
                path.mkdir(parents=True, exist_ok=True)
        if summary_path is not None:
            write_summary(summary_path, start_summary(scenario, seed, mode, info))
        load_s = warm_up()  # compiled code loaded before the clock starts
        writer = tlog_writer(tlog, params.L)
        taps = [lambda t_us, _link, b, owner: writer.write(t_us, b, owner)] if writer else []
        sim = (factory or MODES[mode])(params, seed, taps)
        if out_dir is not None:
            extra = tuple(getattr(sim, "extra_columns", ()))
            obs.insert(0, CsvObserver(out_dir / "metrics.csv", extra))
            if figures and snapshots is None:
                from cosim.observe.figures import SNAPSHOTS, SnapshotObserver

                snapshots = SnapshotObserver(out_dir / SNAPSHOTS, params)
        if snapshots is not None:
            obs.append(snapshots)

        held = HeldSignals()

        def on_sample(snap: Snapshot) -> None:
            for o in obs:  # signals are held: none lands inside an observer
                o.on_sample(snap)
            held.act()  # an interruption takes effect here, between samples

        def on_progress(fraction: float) -> None:
            if progress is not None:
                progress(fraction)
            held.act()

        t0 = time.perf_counter()
        started = True
        with held:
            result = sim.run(on_sample, on_progress, keep=collector.samples)
            held.act()
    except BaseException as exc:
        with signals_deferred(redeliver=False):
            close_all(obs, writer)
            if summary_path is not None:
                stats = sim.stats_so_far() if started and hasattr(sim, "stats_so_far") else {}
                summary = partial_summary(scenario, seed, mode, collector, t0, exc, load_s, stats)
                add_tlog(summary, writer, tlog)
                status = stop_status(exc)
                if status == "failed":
                    summary["error"] = f"{type(exc).__name__}: {exc}"
                write_summary(summary_path, final_summary(summary, info, status))
        raise
    with signals_deferred():
        close_all(obs, writer)
        summary = make_summary(scenario, seed, mode, result, time.perf_counter() - t0, load_s)
        add_tlog(summary, writer, tlog)
        summary = final_summary(summary, info, "complete")
        if summary_path is not None:
            write_summary(summary_path, summary)
    if out_dir is not None and figures:
        t_fig = time.perf_counter()
        from cosim.observe.figures import render

        render(out_dir)
        log.debug("figures in %.2f s", time.perf_counter() - t_fig)
    return summary
