"""Threads for one run: how many the compiled loops may use, and the loops that use them.

A loop declared `@parallel_jit(min_items)` is compiled twice from one source: serially
(numba's `prange` is then `range`) and with `parallel=True`. Each of its iterations
writes only its own slots and sums nothing across iterations but integers, so the
two give the same bits for any number of threads; `set_threads` picks how many, and a
call with fewer than `min_items` items (or with one thread) takes the serial copy,
where starting threads costs more than it saves (measured per loop:
benchmarks/bench_threads.py).
"""

from __future__ import annotations

import itertools
import os
import time
import types
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import Any

import numba as nb

from cosim.core.jit import jit

#: rows a parallel loop over frames or vehicles gives one thread at a time (`prange`
#: over blocks: a block's scratch buffers are its own)
ROW_BLOCK = 256
_setting: int | None = None  # None: every CPU this process may use
_default: int | None = None  # `default_threads()`, once asked
_forced = False  # `every_call_parallel`: the warm-up compiles the parallel copies
_pool: ThreadPoolExecutor | None = None  # `in_chunks`' workers, made on first use


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def most_threads() -> int:
    """The largest thread count numba can run here (NUMBA_NUM_THREADS, read at import)."""
    return int(nb.config.NUMBA_NUM_THREADS)


def threadsafe_layer() -> bool:
    """Whether numba has a threading layer that several Python threads may launch
    parallel loops on at once (TBB or OpenMP; its own `workqueue` aborts the process).
    OpenMP needs libgomp, which most Linux systems have (Debian: libgomp1)."""
    import importlib

    for name in ("numba.np.ufunc.tbbpool", "numba.np.ufunc.omppool"):
        try:
            importlib.import_module(name)
        except ImportError:
            continue
        return True
    return False


def default_threads() -> int:
    """Every CPU this process may use, within what numba can run."""
    return max(1, min(available_cpus(), most_threads()))


def check_threads(n: object, what: str = "threads") -> int:
    """n as a thread count, or ValueError naming `what` and the limit."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"{what} {n!r}: must be a whole number ≥ 1")
    if n > most_threads():
        raise ValueError(
            f"{what} {n}: at most {most_threads()} here (numba's thread pool; set "
            f"NUMBA_NUM_THREADS={n} before starting to run more threads than CPUs)"
        )
    return n


def set_threads(n: int | None) -> int:
    """Let one run's compiled loops use n threads (None: every CPU this process may
    use; 1: everything serial); the count now in force. Outputs do not depend on it."""
    global _setting
    _setting = None if n is None else check_threads(n)
    count = threads()
    nb.set_num_threads(count)
    return count


def threads() -> int:
    """The thread count the compiled loops use now (asked before every parallel loop:
    the default is looked up once)."""
    global _default
    if _setting is not None:
        return _setting
    if _default is None:
        _default = default_threads()
    return _default


@contextmanager
def threads_set(n: int | None):
    """`set_threads(n)` for a block, the previous setting restored after."""
    before = _setting
    set_threads(n)
    try:
        yield
    finally:
        set_threads(before)


@contextmanager
def every_call_parallel():
    """Every `parallel_jit` loop takes its parallel copy whatever its size (the warm-up
    compiles both copies with the argument types a run uses)."""
    global _forced
    before, _forced = _forced, True
    try:
        yield
    finally:
        _forced = before


class Chooser:
    """Serial or parallel for one loop, by what each has cost per item lately.

    A parallel call waits for its slowest thread: on a machine whose other cores are
    busy, a thread may wait a whole time slice of another process (measured here:
    ~8 ms per call against 3 µs idle), and the serial path wins. So the faster path
    (running mean of seconds per item) is taken and the other tried now and then:
    after PROBE_EVERY calls, twice as long after each try it loses (up to PROBE_MAX),
    so a busy machine pays little for the tries. Both paths give the same bits: this
    changes the speed only, never the outputs.
    """

    PROBE_EVERY = 32
    PROBE_MAX = 2048
    WEIGHT = 0.25  # of the newest call in the running mean

    def __init__(self) -> None:
        self.cost = [0.0, 0.0]  # serial, parallel: seconds per item (0: not yet known)
        self.warm = [False, False]  # a path's first call (a pool starting) is not counted
        self.calls = 0
        self.interval = self.PROBE_EVERY  # calls between two tries of the slower path
        self.next_probe = self.PROBE_EVERY
        self.probing = False

    def pick_parallel(self) -> bool:
        """Whether the next call should take the parallel path."""
        self.calls += 1
        serial, parallel = self.cost
        if not parallel or not serial:
            return not parallel  # each path first: parallel, then serial
        faster = parallel <= serial
        self.probing = self.calls >= self.next_probe
        return not faster if self.probing else faster

    def record(self, parallel: bool, seconds: float, items: int) -> None:
        """Fold one call's time into its path's running mean; after a try of the slower
        path, set when to try it next."""
        k = int(parallel)
        if not self.warm[k]:
            self.warm[k] = True
            return
        per_item = max(seconds, 1e-9) / max(items, 1)
        self.cost[k] = per_item if not self.cost[k] else (
            (1 - self.WEIGHT) * self.cost[k] + self.WEIGHT * per_item
        )  # fmt: skip
        if self.probing:
            self.probing = False
            lost = self.cost[k] > self.cost[1 - k]
            self.interval = min(2 * self.interval, self.PROBE_MAX) if lost else self.PROBE_EVERY
            self.next_probe = self.calls + self.interval

    def run(self, items: int, serial: Callable[[], Any], parallel: Callable[[], Any]) -> Any:
        """serial() or parallel(), whichever this chooser picks, timed."""
        use = _forced or self.pick_parallel()
        t0 = time.perf_counter()
        out = parallel() if use else serial()
        self.record(use, time.perf_counter() - t0, items)
        return out


class ParallelLoop:
    """A loop compiled twice (`serial`, `parallel`); calling it picks one by the items of
    its `size_arg`-th argument (its first axis), the thread count and, above
    `min_items`, which has been faster lately (`Chooser`)."""

    def __init__(
        self, fn: Callable, min_items: int, size_arg: int, serial: Callable | None = None
    ) -> None:
        self.serial = serial if serial is not None else jit(fn)
        self.parallel = jit(_renamed(fn, "_parallel"), parallel=True)
        self.min_items, self.size_arg = min_items, size_arg
        self.chooser = Chooser()
        self.__name__, self.__doc__ = fn.__name__, fn.__doc__
        self.__wrapped__ = fn

    def __call__(self, *args: Any) -> Any:
        items = args[self.size_arg].shape[0]
        if not wants_parallel(items, self.min_items):
            return self.serial(*args)
        n = threads()
        if nb.get_num_threads() != n:  # numba's count is per calling thread
            nb.set_num_threads(n)
        return self.chooser.run(items, lambda: self.serial(*args), lambda: self.parallel(*args))


def wants_parallel(n_items: int, min_items: int) -> bool:
    """Whether a loop over n_items should take its parallel path now."""
    return _forced or (threads() > 1 and n_items >= min_items)


def parallel_jit(
    min_items: int, size_arg: int = 0, serial: Callable | None = None
) -> Callable[[Callable], ParallelLoop]:
    """Declare a loop over independent items (`prange`) compiled serially and in
    parallel; below min_items items of argument `size_arg` it runs serially. `serial`:
    a compiled serial body of its own, where the parallel one's layout (blocks, a call
    per row) costs the single thread more; the tests hold the two to the same bits."""

    def declare(fn: Callable) -> ParallelLoop:
        return ParallelLoop(fn, min_items, size_arg, serial)

    return declare


def _renamed(fn: Callable, suffix: str) -> Callable:
    """A copy of fn under another name: numba's disk cache is keyed by the function's
    qualified name, so the parallel copy gets cache files of its own."""
    copy = types.FunctionType(
        fn.__code__, fn.__globals__, fn.__name__ + suffix, fn.__defaults__, fn.__closure__
    )
    copy.__qualname__ = fn.__qualname__ + suffix
    copy.__module__ = fn.__module__
    copy.__doc__ = fn.__doc__
    return copy


def chunk_bounds(n_items: int, parts: int) -> list[tuple[int, int]]:
    """[start, end) of `parts` near-equal consecutive chunks of n_items."""
    edges = [n_items * k // parts for k in range(parts + 1)]
    return list(itertools.pairwise(edges))


def in_chunks(
    fn: Callable[[int, int, int], None], n_items: int, min_items: int,
    chooser: Chooser | None = None,
) -> None:  # fmt: skip
    """fn(chunk, start, end) over consecutive chunks of n_items, one per thread (the
    calling thread takes the first), or fn(0, 0, n_items) alone below min_items, with
    one thread, or when `chooser` finds one thread faster lately. fn must release the
    GIL to gain (numpy's generators and `@jit` loops do) and write only its own rows,
    so the result is the same for any split."""
    n = threads()
    if n == 1 or not wants_parallel(n_items, min_items):
        fn(0, 0, n_items)
        return

    def split() -> None:
        global _pool
        if _pool is None or _pool._max_workers < n - 1:
            _pool = ThreadPoolExecutor(max_workers=max(n - 1, 1), thread_name_prefix="cosim")
        (a0, b0), *rest = chunk_bounds(n_items, n)
        futures = [_pool.submit(fn, k + 1, a, b) for k, (a, b) in enumerate(rest)]
        fn(0, a0, b0)
        for f in futures:
            f.result()

    if chooser is None:
        split()
    else:
        chooser.run(n_items, lambda: fn(0, 0, n_items), split)
