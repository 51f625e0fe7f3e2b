"""Threads per run in a sweep: the CPUs shared among the workers, never oversubscribed.

A sweep runs `workers` runs at once, each with its own threads (`cosim.core.threads`).
Locally (a process pool or a LocalCluster) each run gets the CPUs divided among the
workers unless told (`--threads`); more workers × threads than CPUs is refused in one
line unless forced. On a remote dask scheduler each run follows its worker: the
worker's `threads` resource if it declares one (`dask worker --resources threads=4`),
else its host's CPUs divided among the worker's task slots (one thread per run when
the slots share one process and numba has no thread-safe layer).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cosim.core.errors import ScenarioError
from cosim.core.threads import (
    available_cpus,
    check_threads,
    most_threads,
    set_threads,
    threadsafe_layer,
)


def threads_per_run(workers: int, requested: int | None, *, force: bool = False) -> int:
    """Threads each of `workers` local runs at once gets: `requested`, or the CPUs
    divided among the workers (at least 1). Workers × threads above the CPUs is a
    `ScenarioError` unless `force` (the user asked for it)."""
    cpus = available_cpus()
    if requested is None:
        return max(1, cpus // max(workers, 1))
    try:
        check_threads(requested)
    except ValueError as exc:
        raise ScenarioError(f"--threads {str(exc).removeprefix('threads ')}") from None
    if workers * requested > cpus and not force:
        raise ScenarioError(
            f"--threads {requested} × --workers {workers} = {workers * requested} threads on "
            f"{cpus} CPUs: they would contend; lower either, or pass --force to run anyway"
        )
    return requested


def worker_threads() -> int:
    """Threads for a run on this dask worker: its `threads` resource, else its host's
    CPUs divided among its task slots; outside a worker, every CPU."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):
        return available_cpus()
    slots = max(worker.state.nthreads, 1)
    if slots > 1 and not threadsafe_layer():
        return 1  # runs side by side in one process: numba's workqueue cannot share
    declared = worker.state.total_resources.get("threads")
    share = int(declared) if declared else available_cpus() // slots
    return max(1, min(share, most_threads()))


class Threaded:
    """A task that sets its process's thread count before it runs (picklable: a
    module-level function and a number). `threads` None: the dask worker's own."""

    def __init__(self, fn: Callable[..., Any], threads: int | None) -> None:
        self.fn, self.threads = fn, threads
        self.__name__ = getattr(fn, "__name__", "task")

    def __call__(self, *args: Any) -> Any:
        set_threads(self.threads if self.threads is not None else worker_threads())
        return self.fn(*args)
