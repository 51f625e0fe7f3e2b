"""The Python library: a scenario, a run, a sweep and a replay in a few lines.

    import cosim
    run = cosim.run(cosim.scenario("paper", L=40, radio_model="gilbert-elliott"), seed=3)
    run.metrics.plot(x="t_s", y="coverage")

`scenario` validates overrides given as Python values exactly as the CLI validates its
`--set`s; `run` is the run `cosim run` makes (the CLI calls it), writing files only where
asked, and returns a `Run` whose `metrics` is the metrics.csv table as a pandas
DataFrame. `run_sweep` (not `sweep`: `python -m cosim.sweep` is a module of that name)
runs grid × modes × seeds locally or on Dask and returns its tables; `replay` rebuilds a
tlog's topology timeline. The live swarm (`serve`) is in `cosim.app.serving`.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cosim.app.modes import MODES
from cosim.app.progress import Progress
from cosim.app.recording import rerun_observer
from cosim.app.recording import rrd_period_s as checked_period_s
from cosim.app.resources import check_resources
from cosim.core.errors import ScenarioError
from cosim.core.toml_text import toml_literal
from cosim.scenarios import Scenario, load

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "Replay", "Run", "ScenarioError", "Sweep", "replay", "run", "run_sweep", "scenario",
    "set_threads",
]  # fmt: skip

#: what `Run.stats` (summary.json's "stats") may hold: a co-simulation's counters, the
#: kernel's (its trackers'), and a served run's (its UDP edge and PX4 layer)
STATS_KEYS = {
    "mavlink_frames": "frames sent per link kind (vehicle, radio, radio-report, ground, udp)",
    "vehicle": "the vehicle endpoints' counters (telemetry, setpoints accepted/refused, …)",
    "radio": "D2D radio totals: sent, delivered, dropped, corrupted (copies per link)",
    "radio_pdr": "delivered / sent over the whole run (None if nothing was sent)",
    "heartbeats_received": "HEARTBEATs the MAP controllers received from their vehicles",
    "matching_rebuilds": "times the MSD–MAP matching tracker was rebuilt from scratch",
    "rejected": "frames each receiver refused, by receiver and reason",
    "fuzz_injected": "with fuzz_fraction > 0: damage injected, by receiver and kind",
    "matching_evaluations": "kernel: MSD–MAP distance evaluations of the matching tracker",
    "pair_rebuilds": "kernel: rebuilds of the MAP pair (Verlet) lists",
    "udp": "serve: the vehicle ports' datagram counters (in, out, dropped by reason)",
    "px4": "serve: the PX4 layer's counters (commands, mode changes, offboard losses, …)",
    "modes": "serve: vehicles per PX4 mode at the end",
    "radio_ports": "serve: the radio ports' counters, per port and per radio link",
    "external_vehicles": "serve: each outside vehicle link's counters",
}


def scenario(name_or_path: str | Path | Scenario, **overrides: Any) -> Scenario:
    """A validated scenario: a built-in name, a .toml path, or a scenario to override
    further; keyword overrides are Python values (`L=40`, `failures=[{"t_s": 10,
    "fraction": 0.2}]`). A bad key or value raises `ScenarioError` naming it."""
    if isinstance(name_or_path, Scenario):
        base, earlier = name_or_path.source, dict(name_or_path.overrides)
    else:
        base, earlier = name_or_path, {}
    return load(base, values={**earlier, **overrides})


def set_threads(n: int | None) -> int:
    """How many threads this process's runs use from now on (None: every CPU it may
    use, the default; 1: serial); the count in force. Outputs are the same bytes for
    any count. A bad count raises `ScenarioError`."""
    from cosim.core.threads import set_threads as set_count

    try:
        return set_count(n)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None


def _set_threads(n: int | None) -> None:
    """`set_threads(n)` unless n is None (leave the process's setting)."""
    if n is not None:
        set_threads(n)


def _as_scenario(value: str | Path | Scenario) -> Scenario:
    return value if isinstance(value, Scenario) else scenario(value)


@dataclass
class Run:
    """One finished run: its summary (what summary.json holds), the metrics table, the
    snapshots the figures draw (a dict each: t_s, coverage, and arrays q and alive of the
    MAPs, y and served of the MSDs, over, centers, link_i, link_j, strength), and where
    its files went (None: nowhere)."""

    scenario: Scenario
    seed: int
    mode: str
    summary: dict[str, Any]
    snapshots: list[dict[str, Any]] = field(repr=False)
    out: Path | None = None
    _metrics: pd.DataFrame | None = field(default=None, repr=False)

    @property
    def metrics(self) -> pd.DataFrame:
        """metrics.csv as a DataFrame: a row per sample, the file's columns (read from the
        run's directory the first time it is asked for, when the run wrote one; without
        one, built from the compact columns the run kept, unless `keep_metrics` was
        False: then `ScenarioError`)."""
        if self._metrics is None:
            if self.out is None:
                raise ScenarioError("Run.metrics: not kept (keep_metrics=False, no out)")
            self._metrics = read_metrics_table(self.out / "metrics.csv")
        return self._metrics

    @property
    def final(self) -> dict[str, Any]:
        """The last sample's metrics (summary.json's "final")."""
        return self.summary["final"]

    @property
    def events(self) -> list[dict[str, Any]]:
        """Failures, jamming, partitions, refused commands, … in time order."""
        return self.summary["events"]

    @property
    def stats(self) -> dict[str, Any]:
        """The run's counters (keys: `STATS_KEYS`)."""
        return self.summary["stats"]


def run(
    scenario: str | Path | Scenario,
    *,
    seed: int | None = None,
    mode: str = "cosim",
    out: str | Path | None = None,
    tlog: str | Path | None = None,
    rrd: str | Path | None = None,
    observers: Sequence[Any] = (),
    progress: bool | Callable[[float], None] = False,
    figures: bool = False,
    spawn: bool = False,
    rings: bool = False,
    rrd_msds: int | None = None,
    force: bool = False,
    keep_snapshots: bool = True,
    rrd_period_s: float | None = None,
    keep_metrics: bool = True,
    threads: int | None = None,
) -> Run:
    """Run a scenario as `cosim run` does and return the `Run`.

    `seed`: default the scenario's own, else 0. `mode`: "cosim" (MAVLink vehicles, radio,
    controllers) or "kernel" (the paper's bare loop). Files only where asked: `out` (a
    directory: metrics.csv, summary.json, and the figures if `figures`), `tlog`, `rrd`
    (`spawn` shows it in a viewer; `rings`, `rrd_msds`, `rrd_period_s` as the CLI's
    flags). `observers`:
    objects with `on_sample(snapshot)` and `close()`. `progress`: True for a progress
    line on stderr, or a callable taking the fraction done. A run whose memory estimate
    exceeds what is available raises `ScenarioError` unless `force`. `keep_snapshots`
    False leaves `Run.snapshots` empty (nothing kept at the figures' times; the CLI).
    `Run.metrics` is read from `out`'s metrics.csv; without `out` it is kept in memory
    as compact columns (`MetricsTable`, ~8 B a cell) unless `keep_metrics` is False:
    a long run then holds no per-sample data at all. `threads`: for this process's
    compiled loops from now on, as `set_threads` (None: leave the setting; by default
    every CPU). The outputs do not depend on it."""
    from cosim.app.runner import run_scenario  # the engine's imports only when running

    scn = _as_scenario(scenario)
    seed = _seed(seed, scn)
    _set_threads(threads)
    if mode not in MODES:
        raise ScenarioError(f"mode {mode!r}: one of {', '.join(sorted(MODES))}")
    out_dir, tlog_path, rrd_path = (None if p is None else Path(p) for p in (out, tlog, rrd))
    rrd_period_s = checked_period_s(rrd_period_s)
    if rrd_path is not None and rrd_path.is_dir():
        raise ScenarioError(f"--rrd {rrd_path}: is a directory; give a file name")
    resources = check_resources(  # before any output is opened
        scn.params, mode, recording=rrd_path is not None or spawn,
        figures=figures and out_dir is not None, force=force,
    )  # fmt: skip
    with ExitStack() as stack:
        scratch = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="cosim-run-")))
        shown = figures and out_dir is not None  # run_scenario draws the figures from `keep`
        keeping = shown or keep_snapshots
        keep = _snapshot_keeper(out_dir if shown else scratch, scn) if keeping else None
        recording = rerun_observer(rrd_path, scn, seed, mode, spawn=spawn, rings=rings,
                                   msds=rrd_msds, period_s=rrd_period_s)  # fmt: skip
        bar = _progress(progress, scn, seed)
        table = _metrics_table() if keep_metrics and out_dir is None else None
        kept_table = [table] if table is not None else []
        try:
            summary = run_scenario(
                scn, seed, out_dir or scratch, mode,
                observers=[*recording, *kept_table, *observers],
                progress=bar, tlog=tlog_path, figures=shown, resources=resources,
                rrd=rrd_path, snapshots=keep,
            )  # fmt: skip
        finally:
            if isinstance(bar, Progress):
                bar.done()
            for o in recording:  # closed by run_scenario unless it never started
                o.close()
        metrics = table.frame() if table is not None else None
    kept = _plain(keep.kept) if keep is not None else []
    return Run(scn, seed, mode, summary, kept, out_dir, metrics)


def _plain(snapshots: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The kept snapshots with numpy scalars as Python numbers (arrays stay arrays)."""
    import numpy as np

    return [{k: v.item() if isinstance(v, np.generic) else v for k, v in s.items()}
            for s in snapshots]  # fmt: skip


def _seed(seed: int | None, scn: Scenario) -> int:
    """The seed given, else the scenario's own, else 0 (negative: ScenarioError)."""
    seed = seed if seed is not None else (scn.seed or 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ScenarioError(f"--seed {seed}: must be an int ≥ 0")
    return seed


def _progress(progress: bool | Callable[[float], None], scn: Scenario, seed: int):
    if callable(progress):
        return progress
    return Progress(f"{scn.name} seed {seed}", bool(progress))


def _metrics_table():
    """The observer keeping `Run.metrics` as compact columns (no file read back)."""
    from cosim.observe.output import MetricsTable

    return MetricsTable()


def _snapshot_keeper(folder: Path, scn: Scenario):
    """An observer keeping the world at the figures' snapshot times (`Run.snapshots`),
    saved as folder/snapshots.npz (what `cosim plot` redraws the figures from)."""
    from cosim.observe.figures import SNAPSHOTS, SnapshotObserver

    return SnapshotObserver(folder / SNAPSHOTS, scn.params)


def read_metrics_table(path: Path) -> pd.DataFrame:
    """metrics.csv as a DataFrame (empty cells, i.e. NaN, as NaN)."""
    import pandas as pd

    return pd.read_csv(path)


# ---------------------------------------------------------------------------- sweeps


@dataclass
class Sweep:
    """A finished sweep: one row per run (`runs`: its final metrics, wall time) and one
    per run and sample (`samples`), the runs that failed, and where its files are."""

    runs: pd.DataFrame
    samples: pd.DataFrame
    failed: list[dict[str, Any]]
    out: Path | None


def run_sweep(
    scenario: str | Path | Scenario,
    *,
    seeds: Sequence[int] | str = "0-4",
    grid: Mapping[str, Sequence[Any]] | None = None,
    modes: Sequence[str] = ("cosim",),
    out: str | Path | None = None,
    workers: int = 2,
    scheduler: str | None = None,
    local_cluster: bool = False,
    progress: bool = False,
    threads: int | None = None,
    force: bool = False,
) -> Sweep:
    """Run grid × modes × seeds of a scenario in parallel, as `cosim sweep` runs a sweep
    file: locally on `workers` processes, on a Dask `scheduler` address, or on a
    LocalCluster. `grid` maps scenario keys to the values to run (it overrides the
    scenario's own value of a key). With `out` the run files stay there (a second call
    resumes); without, they go to a temporary directory. `threads` per run: default the
    CPUs divided among the workers; more workers × threads than CPUs raises
    `ScenarioError` unless `force`."""
    import pandas as pd

    from cosim.app.sweep import run_sweep as run_plan
    from cosim.app.sweepfile import plan_from_table

    scn = _as_scenario(scenario)
    grid = {k: list(v) for k, v in (grid or {}).items()}
    fixed = {k: v for k, v in scn.overrides if k not in grid}  # the grid varies its keys
    table = {"scenario": scn.source, "modes": list(modes), "seeds": _seed_list(seeds),
             "grid": grid, "set": fixed}  # fmt: skip
    plan = plan_from_table(table, scn.name, Path(scn.source), "cosim.run_sweep")
    with ExitStack() as stack:
        where = Path(out) if out is not None else Path(
            stack.enter_context(tempfile.TemporaryDirectory(prefix="cosim-sweep-")))  # fmt: skip
        rep = run_plan(plan, where, workers, scheduler, local_cluster, quiet=not progress,
                       force=force, threads=threads)  # fmt: skip
        runs, samples = (pd.read_parquet(where / f"{n}.parquet") for n in ("runs", "samples"))
    return Sweep(runs, samples, rep["failed"], Path(out) if out is not None else None)


def _seed_list(seeds: Sequence[int] | str) -> list[int] | str:
    return seeds if isinstance(seeds, str) else [int(s) for s in seeds]


# ---------------------------------------------------------------------------- replay


@dataclass
class Replay:
    """What a replay rebuilt from a tlog: MAPs, samples, duration, MAVLink networks."""

    maps: int
    samples: int
    duration_s: float
    networks: int
    rrd: Path | None
    stats: dict[str, Any] = field(repr=False)


def replay(
    tlog: str | Path | Sequence[str | Path],
    *,
    rrd: str | Path | None = None,
    spawn: bool = False,
    sample_period_s: float = 0.1,
    **link_params: Any,
) -> Replay:
    """Rebuild a tlog's MAP topology timeline (positions, links, per-link delivery) as a
    rerun recording `rrd` (and/or a viewer, `spawn`); `link_params` are the scenario
    keys links are drawn with (r, d, eps, gamma, n_max, h …)."""
    from cosim.observe.recorder import RecordingError
    from cosim.observe.replay import ReplayError
    from cosim.observe.replay import replay as rebuild

    paths = [Path(tlog)] if isinstance(tlog, str | Path) else [Path(p) for p in tlog]
    if not sample_period_s > 0:
        raise ScenarioError(f"sample_period_s {sample_period_s}: must be > 0")
    overrides = [f"{k}={toml_literal(v)}" for k, v in link_params.items()]
    out = None if rrd is None else Path(rrd)
    try:
        stats = rebuild(paths, out, spawn, sample_period_s, overrides)
    except (ReplayError, RecordingError) as exc:
        raise ScenarioError(str(exc)) from None
    return Replay(stats["maps"], stats["samples"], stats["duration_s"], stats["networks"],
                  out, stats)  # fmt: skip
