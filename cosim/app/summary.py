"""What summary.json records: at the start ("running"), at the end ("complete"), and for
a run stopped early ("interrupted", "failed")."""

from __future__ import annotations

import math
import os
import socket
import time
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from cosim.app.observers import Collector
from cosim.app.resources import Estimate
from cosim.core.threads import threads
from cosim.core.types import RunResult
from cosim.mavlink.tlog import TlogWriter
from cosim.observe.output import recovery
from cosim.scenarios import Scenario


def stop_status(exc: BaseException) -> str:
    """summary.json's status of a run stopped by `exc`: a signal interrupts, else it failed."""
    return "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed"


def run_info(resources: Estimate, tlog: Path | None, rrd: Path | None) -> dict[str, Any]:
    """What summary.json says about the run itself: when, which process, estimate, files."""
    info: dict[str, Any] = {
        "started_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "estimate": {
            "memory_bytes": round(resources.memory_bytes),
            "work_s": resources.work_s,
            "memory_parts_bytes": {k: round(v) for k, v in resources.parts.items()},
        },
    }
    if tlog is not None:
        info["tlog"] = {"path": str(tlog)}
    if rrd is not None:
        info["rrd"] = {"path": str(rrd)}
    return info


def start_summary(scenario: Scenario, seed: int, mode: str, info: dict) -> dict[str, Any]:
    """summary.json while the run goes on: "status": "running" and what is known at the start."""
    return {
        "status": "running",
        "scenario": scenario.name,
        "description": scenario.description,
        "seed": seed,
        "mode": mode,
        "parameters": scenario.params.model_dump(mode="json"),
        **info,
    }


def final_summary(summary: dict[str, Any], info: dict, status: str) -> dict[str, Any]:
    """The end's summary with its status first and the run's info (tlog frames win)."""
    out = {"status": status, **summary}
    for key, value in info.items():
        out[key] = {**value, **out[key]} if isinstance(value, dict) and key in out else value
    out["ended_at"] = datetime.now(UTC).isoformat(timespec="seconds")
    out["peak_rss_bytes"] = peak_rss_bytes()
    return out


def peak_rss_bytes() -> int | None:
    """This process's peak resident memory since its exec (Linux VmHWM; None elsewhere).
    Not `ru_maxrss`: that also counts the parent's pages a forked child held before exec."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def add_tlog(summary: dict[str, Any], writer: TlogWriter | None, tlog: Path | None) -> None:
    if writer is not None:
        summary["tlog"] = {"path": str(tlog), "frames": writer.frames}


def partial_summary(
    scenario: Scenario,
    seed: int,
    mode: str,
    collector: Collector,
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
        "threads": threads(),
        "stats": result.stats,
        "events": result.events,
    }

    if params.failures and result.samples:
        t_fail = min(e.t_s for e in params.failures)
        summary["recovery"] = recovery(result.samples, t_fail, params.window_s)
    return summary
