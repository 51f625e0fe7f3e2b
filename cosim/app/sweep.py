"""Seed sweeps: run one scenario over many seeds in parallel and summarise the finals.

    python -m cosim.sweep paper --seeds 0-9 [--set key=value …] [--mode kernel] [--workers 2]

Each seed is an independent process (the machine's cores in parallel); the table
reports per-seed final metrics, their medians and how many seeds end connected. The
mode is the co-simulation unless told (as for `cosim run` and a sweep file without
`mode`); the first line says the mode, seeds, runs and workers.

    cosim sweep SWEEP.toml [--workers N] [--scheduler ADDRESS | --local-cluster] [--out DIR]

runs a sweep file (`cosim.app.sweepfile`): grid × modes × seeds, one task per run on a
local process pool or a dask.distributed cluster, one result file per run
(DIR/runs/<hash>.json, so a restarted sweep skips finished runs), failures in
DIR/failures.json, and the tables DIR/samples.{parquet,csv} and DIR/runs.{parquet,csv}.

Before a sweep starts, the runs still to do are estimated as `cosim run` estimates one
(`cosim.app.resources.check_sweep_resources`): the largest run's memory × the runs at
once (the workers) is refused in one line when it exceeds the memory available (exit 2;
`--force` runs anyway), and a long computation is announced. On a remote `--scheduler`
the workers' memory is not this machine's, and nothing is checked.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import os
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import as_completed as pool_completed
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Any

from cosim.app.modes import MODES
from cosim.app.options import SWEEP_THREADS_HELP, add_mode, add_overrides, add_threads
from cosim.app.resources import check_sweep_resources
from cosim.app.run_threads import Threaded, threads_per_run
from cosim.app.sweepfile import DEFAULT_MODE, Run, SweepPlan, load_sweep
from cosim.core.errors import ScenarioError
from cosim.core.types import Sample, SampleColumns
from cosim.scenarios import load

log = logging.getLogger(__name__)

FINAL_KEYS = ("coverage", "info_penetration", "fiedler", "components", "alive_maps")


def parse_seeds(text: str) -> list[int]:
    """'0-9' or '1,4,7' or '3' → a list of seeds."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.partition("-")
        seeds += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    return seeds


def run_one(spec: str, overrides: tuple[str, ...], mode: str, seed: int) -> dict[str, Any]:
    """Final metrics and wall time of one seed (runs in a worker process)."""
    scenario = load(spec, overrides)
    result = MODES[mode](scenario.params, seed, []).run(None, None)
    final = asdict(result.samples[-1])
    out = {"seed": seed, "wall_s": result.wall_s, **{k: final[k] for k in FINAL_KEYS}}
    if "radio_pdr" in result.stats:
        out["radio_pdr"] = result.stats["radio_pdr"]
    return out


def process_pool(workers: int, task: Callable[..., Any]) -> ProcessPoolExecutor:
    """A local pool for `task`: forked workers (they start at once), or spawned ones when
    its runs use threads — GNU OpenMP aborts a forked child that uses it after its parent
    did (a `cosim.run` before a `cosim.run_sweep` in one process)."""
    threaded = isinstance(task, Threaded) and (task.threads or 1) > 1
    context = multiprocessing.get_context("spawn") if threaded else None
    return ProcessPoolExecutor(max_workers=workers, mp_context=context)


def sweep(
    spec: str,
    seeds: list[int],
    overrides: tuple[str, ...] = (),
    mode: str = DEFAULT_MODE,
    workers: int = 2,
    force: bool = False,
    announce: Callable[[str], None] | None = None,
    threads: int | None = None,
) -> dict[str, Any]:
    """Run every seed; return the rows and their summary (medians, connected count).
    The resources are checked first (`check_sweep_resources`; `force` as --force), then
    `announce` gets the sweep's first line (`header`) before any run starts."""
    if mode not in MODES:
        raise ScenarioError(f"mode {mode!r}: one of {', '.join(sorted(MODES))}")
    if workers < 1:
        raise ScenarioError(f"--workers {workers}: must be ≥ 1")
    params = load(spec, overrides).params  # fail fast, in this process, on a bad scenario
    check_sweep_resources([(params, mode, len(seeds))], workers, force=force, threads=threads)
    if announce is not None:
        announce(header(spec, [mode], seeds, len(seeds), workers))
    task = Threaded(run_one, threads_per_run(workers, threads, force=True))
    with process_pool(workers, task) as pool:
        rows = list(
            pool.map(task, *zip(*[(spec, overrides, mode, s) for s in seeds], strict=True))
        )
    return {
        "scenario": spec,
        "mode": mode,
        "overrides": list(overrides),
        "rows": rows,
        "median": summarise(rows),
    }


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians of the final metrics over the rows, how many end connected, how many rows."""
    summary = {k: statistics.median(r[k] for r in rows) for k in FINAL_KEYS if k != "components"}
    summary["connected_seeds"] = sum(r["components"] == 1 for r in rows)
    summary["seeds"] = len(rows)
    return summary


def seeds_text(seeds: list[int] | tuple[int, ...]) -> str:
    """Seeds as the flags write them: '0-9' for a run of consecutive seeds, else '1,4,7'."""
    s = list(seeds)
    if len(s) > 1 and s == list(range(s[0], s[0] + len(s))):
        return f"{s[0]}-{s[-1]}"
    return ",".join(str(x) for x in s)


def header(name: str, modes: list[str] | tuple[str, ...], seeds: list[int] | tuple[int, ...],
           runs: int, workers: int, extra: str = "") -> str:  # fmt: skip
    """A sweep's first line: what runs (mode, seeds, runs) and on how many workers."""
    word = "mode" if len(modes) == 1 else "modes"
    return (
        f"{name}: {word} {', '.join(modes)}, seeds {seeds_text(seeds)}, {runs} run"
        f"{'s' if runs != 1 else ''}{extra}, {workers} worker{'s' if workers != 1 else ''}"
    )


def build_parser() -> argparse.ArgumentParser:
    """`python -m cosim.sweep`'s arguments."""
    ap = argparse.ArgumentParser(prog="python -m cosim.sweep", description=__doc__.splitlines()[0])
    ap.add_argument("scenario", help="a scenario file (.toml) or a built-in name")
    ap.add_argument(
        "--seeds",
        default="0-9",
        help="seeds to run: a range 0-9, a list 1,4,7 or one seed (default 0-9)",
    )
    add_overrides(ap)
    add_mode(ap)
    ap.add_argument("--workers", type=int, default=2, help="parallel runs (default 2)")
    add_threads(ap, SWEEP_THREADS_HELP)
    ap.add_argument(
        "--force",
        action="store_true",
        help="run even if the memory estimate (per run × workers) exceeds the memory available",
    )
    ap.add_argument(
        "--json",
        action="store_true",
        help="print the result as JSON (the first line goes to stderr)",
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="cosim sweep: %(levelname)s: %(message)s")
    try:
        seeds = parse_seeds(args.seeds)
        stream = sys.stderr if args.json else sys.stdout  # JSON alone on stdout

        def announce(line: str) -> None:
            stream.write(line + "\n")
            stream.flush()

        res = sweep(args.scenario, seeds, tuple(args.overrides), args.mode, args.workers,
                    args.force, announce, args.threads)  # fmt: skip
    except (ScenarioError, ValueError) as exc:
        sys.stderr.write(f"cosim sweep: error: {exc}\n")
        return 2
    if args.json:
        sys.stdout.write(json.dumps(res, indent=1) + "\n")
        return 0
    for r in res["rows"]:
        sys.stdout.write(
            "  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items())
            + "\n"
        )
    m = res["median"]
    sys.stdout.write(
        f"median over {m['seeds']} seeds: coverage {m['coverage']:.4f}, info penetration "
        f"{m['info_penetration']:.4f}, Fiedler {m['fiedler']:.4f}; connected at the end: "
        f"{m['connected_seeds']}/{m['seeds']}\n"
    )
    return 0


# ---------------------------------------------------------------- sweep files


def run_task(scenario: str, overrides: tuple[str, ...], mode: str, seed: int) -> dict[str, Any]:
    """One run of a sweep file (in a worker): final metrics, every sample, parameters."""
    sc = load(scenario, overrides)
    result = MODES[mode](sc.params, seed, []).run(None, None)
    samples = result.samples  # every sample, as columns (`SampleColumns`)
    return {
        "params": sc.params.model_dump(mode="json"),
        "wall_s": result.wall_s,
        "steps": result.steps,
        "final": asdict(samples[-1]) if len(samples) else {},
        "stats": {k: v for k, v in result.stats.items() if isinstance(v, int | float)},
        "samples": sample_lists(samples),
    }


def sample_lists(samples) -> dict[str, list]:
    """{column: values} of a run's samples: read off `SampleColumns` directly, built
    from the `Sample`s of any other sequence."""
    if isinstance(samples, SampleColumns):
        return {c: col.tolist() for c, col in samples.columns().items()}
    rows = [asdict(x) for x in samples]
    return {c: [r[c] for r in rows] for c in Sample.columns()}


Task = Callable[[str, tuple[str, ...], str, int], dict[str, Any]]


def _write_json(path: Path, data: Any) -> None:
    """Atomically: a temporary file in the same directory, then a rename over `path`."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=True) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _record(run: Run, out: dict[str, Any]) -> dict[str, Any]:
    return {
        "run": run.hash, "scenario": run.scenario, "mode": run.mode, "seed": run.seed,
        "grid": run.grid, "overrides": list(run.overrides), "finished_unix": time.time(),
        **out,
    }  # fmt: skip


def _error_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or "(no message)"
    return f"{type(exc).__name__}: {text}"


def _describe(run: Run) -> str:
    grid = " ".join(f"{k}={json.dumps(v)}" for k, v in run.grid.items())
    return f"run {run.hash} mode={run.mode} seed={run.seed}" + (f" {grid}" if grid else "")


def pool_map(fn: Callable[..., Any], calls: list[tuple], workers: int) -> Iterator[tuple[int, Any]]:
    """(index, result or exception) of fn(*calls[index]) as each finishes, on a local pool."""
    pool = process_pool(workers, fn)
    try:
        futures = {pool.submit(fn, *args): k for k, args in enumerate(calls)}
        for fut in pool_completed(futures):
            exc = fut.exception()
            yield futures[fut], exc if exc is not None else fut.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


@contextmanager
def dask_client(scheduler: str | None, workers: int) -> Iterator[Any]:
    """A dask.distributed client: of the scheduler at `scheduler`, or of a LocalCluster of
    `workers` one-thread processes started here (None); a one-line error if unreachable."""
    from distributed import Client, LocalCluster

    quiet_logs = logging.getLogger("distributed")
    level = quiet_logs.level
    quiet_logs.setLevel(max(logging.WARNING, logging.getLogger().getEffectiveLevel()))
    cluster = None
    try:
        try:
            if scheduler is None:
                cluster = LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True,
                    scheduler_kwargs={"dashboard": False}, silence_logs=logging.WARNING,
                )  # fmt: skip
                client = Client(cluster)
            else:
                client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise ScenarioError(
                f"--scheduler {scheduler}: cannot connect: {_error_line(exc)}"
            ) from None
        try:
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()
        quiet_logs.setLevel(level)


def dask_map(
    fn: Callable[..., Any], calls: list[tuple], keys: list[str], scheduler: str | None,
    workers: int,
) -> Iterator[tuple[int, Any]]:  # fmt: skip
    """The same as `pool_map` on dask.distributed (`dask_client`), task keys `keys`."""
    from distributed import as_completed

    with dask_client(scheduler, workers) as client:
        futures = {}
        for k, (args, key) in enumerate(zip(calls, keys, strict=True)):
            fut = client.submit(fn, *args, key=key, pure=False)
            futures[fut.key] = (fut, k)
        for fut in as_completed([f for f, _ in futures.values()]):
            try:
                res: Any = fut.result()
            except Exception as exc:  # the task's own error, or a lost worker's
                res = exc
            yield futures[fut.key][1], res


def map_tasks(
    fn: Callable[..., Any], calls: list[tuple], keys: list[str], workers: int = 2,
    scheduler: str | None = None, local_cluster: bool = False, threads: int | None = None,
) -> Iterator[tuple[int, Any]]:  # fmt: skip
    """(index, result or exception) of every call, on the pool or on dask as asked; each
    run on `threads` threads (None: locally the CPUs divided among the workers, on a
    remote scheduler the worker's share: `cosim.app.run_threads`)."""
    if not calls:
        return iter(())
    per_run = threads if scheduler is not None else threads_per_run(workers, threads, force=True)
    task = Threaded(fn, per_run)
    if scheduler is not None or local_cluster:
        return dask_map(task, calls, keys, scheduler, workers)
    return pool_map(task, calls, workers)


def _progress(total: int, initial: int, quiet: bool):
    from tqdm import tqdm

    return tqdm(
        total=total, initial=initial, unit="run", desc="sweep", file=sys.stderr,
        disable=quiet or not sys.stderr.isatty(),
    )  # fmt: skip


def run_sweep(
    plan: SweepPlan,
    out: Path,
    workers: int = 2,
    scheduler: str | None = None,
    local_cluster: bool = False,
    quiet: bool = True,
    task: Task = run_task,
    force: bool = False,
    check: bool = True,
    threads: int | None = None,
) -> dict[str, Any]:
    """Run every unfinished run of the plan, then write the tables; returns a report.
    Unless told not to (`check`, e.g. a caller that checked already) or on a remote
    `scheduler`, the runs to do are checked first (`check_sweep_resources`, `force`).
    `threads`: per run (`map_tasks`)."""
    if workers < 1:
        raise ScenarioError(f"--workers {workers}: must be ≥ 1")
    runs_dir = out / "runs"
    todo = [r for r in plan.runs if not (runs_dir / f"{r.hash}.json").is_file()]
    if check and scheduler is None:
        check_sweep_resources(distinct_runs(todo), workers, force=force, threads=threads)
    runs_dir.mkdir(parents=True, exist_ok=True)
    skipped = len(plan.runs) - len(todo)
    failures: list[dict[str, Any]] = []
    bar = _progress(len(plan.runs), skipped, quiet)
    bar.set_postfix(failed=0)
    t0 = time.perf_counter()
    try:
        calls = [(r.scenario, r.overrides, r.mode, r.seed) for r in todo]
        keys = [f"cosim-run-{r.hash}" for r in todo]
        for k, res in map_tasks(task, calls, keys, workers, scheduler, local_cluster, threads):
            run = todo[k]
            if isinstance(res, BaseException):
                failures.append({"run": run.hash, "mode": run.mode, "seed": run.seed,
                                 "grid": run.grid, "overrides": list(run.overrides),
                                 "error": _error_line(res)})  # fmt: skip
                bar.set_postfix(failed=len(failures))
            else:
                _write_json(runs_dir / f"{run.hash}.json", _record(run, res))
            bar.update(1)
    finally:
        bar.close()
        failures.sort(key=lambda f: f["run"])
        _write_json(out / "failures.json", failures)
    records = []
    for r in plan.runs:
        path = runs_dir / f"{r.hash}.json"
        if path.is_file():
            records.append(json.loads(path.read_text(encoding="utf-8")))
    tables = write_tables(plan, records, out)
    return {
        "runs": len(plan.runs), "skipped": skipped, "ran": len(todo) - len(failures),
        "failed": failures, "wall_s": time.perf_counter() - t0, "tables": tables,
    }  # fmt: skip


def distinct_runs(runs: list[Run] | tuple[Run, ...]) -> list[tuple[Any, str, int]]:
    """(parameters, mode, how many) of each distinct scenario and mode among the runs:
    what `check_sweep_resources` estimates (the seeds share an estimate)."""
    count: dict[tuple[str, tuple[str, ...], str], int] = {}
    for r in runs:
        key = (r.scenario, r.overrides, r.mode)
        count[key] = count.get(key, 0) + 1
    return [(load(sc, ov).params, mode, n) for (sc, ov, mode), n in count.items()]


def _cell(value: Any) -> Any:
    """A grid value as a table cell: scalars as they are, lists and tables as JSON text."""
    return value if isinstance(value, bool | int | float | str) else json.dumps(value)


def _order(value: Any) -> tuple:
    """Sort key of a grid value: numbers, then strings, then anything else by its JSON."""
    if isinstance(value, bool | int | float):
        return (0, float(value), "")
    if isinstance(value, str):
        return (1, 0.0, value)
    return (2, 0.0, json.dumps(value, sort_keys=True))


def write_tables(plan: SweepPlan, records: list[dict[str, Any]], out: Path) -> list[Path]:
    """samples.{parquet,csv} (a row per run and sample) and runs.{parquet,csv} (a row per run),
    sorted by grid values, mode, seed; grid keys as columns after the run hash."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    keys = list(plan.grid)
    records = sorted(records, key=lambda r: (
        tuple(_order(r["grid"][k]) for k in keys), r["mode"], r["seed"]))  # fmt: skip
    metrics = Sample.columns()
    head = ["run", *keys, "mode", "seed"]
    samples: dict[str, list] = {c: [] for c in [*head, *metrics]}
    finals: dict[str, list] = {c: [] for c in [*head, *metrics, "wall_s"]}
    for rec in records:
        n = len(rec["samples"]["t_s"])
        ident = {"run": rec["run"], "mode": rec["mode"], "seed": rec["seed"],
                 **{k: _cell(rec["grid"][k]) for k in keys}}  # fmt: skip
        for c in head:
            samples[c] += [ident[c]] * n
            finals[c].append(ident[c])
        for c in metrics:
            samples[c] += rec["samples"][c]
            finals[c].append(rec["final"].get(c))
        finals["wall_s"].append(rec["wall_s"])
    written = []
    for name, cols in (("samples", samples), ("runs", finals)):
        table = pa.table({c: pa.array(v) for c, v in cols.items()})
        for suffix, write in ((".parquet", pq.write_table), (".csv", pacsv.write_csv)):
            path = out / f"{name}{suffix}"
            tmp = path.with_name(f".{path.name}.tmp")
            write(table, str(tmp))
            os.replace(tmp, path)
            written.append(path)
    return written


def default_out(plan: SweepPlan) -> Path:
    return Path("out") / f"sweep-{plan.name}"


def sweep_file_main(
    path: Path,
    out: Path | None = None,
    workers: int = 2,
    scheduler: str | None = None,
    local_cluster: bool = False,
    quiet: bool = False,
    task: Task = run_task,
    force: bool = False,
    threads: int | None = None,
) -> int:
    """`cosim sweep`: run a sweep file, print its first line (mode, seeds, runs, workers),
    failures and a summary; 1 if any run failed."""
    plan = load_sweep(path)
    out = out if out is not None else default_out(plan)
    if workers < 1:
        raise ScenarioError(f"--workers {workers}: must be ≥ 1")
    todo = [r for r in plan.runs if not (out / "runs" / f"{r.hash}.json").is_file()]
    if scheduler is None:  # before the first line: a refusal is one line, as cosim run's
        check_sweep_resources(distinct_runs(todo), workers, force=force, threads=threads)
    if not quiet:
        done = len(plan.runs) - len(todo)
        extra = f" ({done} already done)" if done else ""
        where = f" on {scheduler}" if scheduler is not None else ""
        first = header(plan.name, plan.modes, plan.seeds, len(plan.runs), workers, extra)
        sys.stdout.write(first + where + "\n")
        sys.stdout.flush()
    rep = run_sweep(plan, out, workers, scheduler, local_cluster, quiet, task, check=False,
                    threads=threads)  # fmt: skip
    by_hash = {r.hash: r for r in plan.runs}
    for f in rep["failed"]:
        sys.stderr.write(f"cosim sweep: failed: {_describe(by_hash[f['run']])}: {f['error']}\n")
    if not quiet:
        sys.stdout.write(
            f"{plan.name}: {rep['runs']} runs ({rep['skipped']} already done, {rep['ran']} run, "
            f"{len(rep['failed'])} failed) in {rep['wall_s']:.1f} s; tables in {out}/\n"
        )
    return 1 if rep["failed"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
