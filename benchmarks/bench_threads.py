"""Where threads pay: each parallel loop, serial against parallel, on the arguments real
runs give it.

    python benchmarks/bench_threads.py [--sizes 80,200,400,1000,3000] [--threads 2]
                                       [--repeat 15] [--out benchmarks/threads.md]

For each size L (the paper's world scaled by √(L/80), as `bench_scale.py`), a 1 s
co-simulation runs with every `parallel_jit` loop and the MSD walk recorded: the
arguments of each loop's largest call are kept (copied). Each is then timed serially
and on --threads threads, best of --repeat, each call on a fresh copy (the loops
update their arguments in place). The loops' `min_items` thresholds are chosen from
this table: the smallest size at which the parallel copy is faster.
"""

from __future__ import annotations

import argparse
import copy
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_scale import MSDS, scaled_overrides

from cosim.core import threads
from cosim.scenarios import load
from cosim.sim.engine import CoSimulation
from cosim.swarm import underlay


def _msds(L: int) -> int:
    """MSDs at L: bench_scale's where it has L, else interpolated in L."""
    if L in MSDS:
        return MSDS[L]
    known = sorted(MSDS)
    return int(np.interp(L, known, [MSDS[k] for k in known]))


def capture(L: int) -> dict[str, tuple[Any, tuple]]:
    """The largest call's (loop, copied arguments) of every parallel loop in a 1 s run at L."""
    seen: dict[str, tuple[int, Any, tuple]] = {}
    original = threads.ParallelLoop.__call__

    def recording(self, *args):
        n = args[self.size_arg].shape[0]
        if n >= seen.get(self.__name__, (-1,))[0]:
            seen[self.__name__] = (n, self, copy.deepcopy(args))
        return self.serial(*args)

    walk_args: list[tuple] = []
    walk_original = underlay.RandomWalk.step

    def walk_recording(self, y):
        walk_args[:] = [(copy.deepcopy(self), np.array(y))]
        return walk_original(self, y)

    threads.ParallelLoop.__call__ = recording
    underlay.RandomWalk.step = walk_recording
    try:
        sets = scaled_overrides(L, _msds(L), 1.0)
        CoSimulation(load("paper", sets).params, 0).run()
    finally:
        threads.ParallelLoop.__call__ = original
        underlay.RandomWalk.step = walk_original
    out = {name: (loop, args) for name, (_, loop, args) in seen.items()}
    if walk_args:
        out["RandomWalk.step"] = ("walk", walk_args[0])
    return out


def best_s(call, args: tuple, repeat: int) -> float:
    """Best wall time of call(*fresh copy of args) over repeat calls."""
    best = float("inf")
    for _ in range(repeat):
        fresh = copy.deepcopy(args)
        t0 = time.perf_counter()
        call(*fresh)
        best = min(best, time.perf_counter() - t0)
    return best


def time_loop(loop: Any, args: tuple, n_threads: int, repeat: int) -> tuple[int, float, float]:
    """(items, serial s, parallel s) of one loop on its captured arguments."""
    if loop == "walk":
        walk, y = args
        with threads.threads_set(1):
            serial = best_s(lambda w, yy: w.step(yy), (walk, y), repeat)
        with threads.threads_set(n_threads), threads.every_call_parallel():
            parallel = best_s(lambda w, yy: w.step(yy), (walk, y), repeat)
        return len(y), serial, parallel
    with threads.threads_set(n_threads):
        serial = best_s(loop.serial, args, repeat)
        parallel = best_s(loop.parallel, args, repeat)
    return args[loop.size_arg].shape[0], serial, parallel


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="80,200,400,1000,3000")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args()
    from cosim.app.warmup import warm_up

    warm_up(announce=False)
    rows = []
    for L in (int(x) for x in args.sizes.split(",")):
        for name, (loop, call_args) in sorted(capture(L).items()):
            items, serial, parallel = time_loop(loop, call_args, args.threads, args.repeat)
            rows.append((name, L, items, serial, parallel))
            print(f"L={L} {name}: {items} items, serial {serial * 1e6:.0f} µs, "
                  f"parallel {parallel * 1e6:.0f} µs", file=sys.stderr, flush=True)  # fmt: skip
    head = (f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, "
            f"{args.threads} threads, best of {args.repeat}\n\n"
            "| loop | L | items | serial [µs] | parallel [µs] | speed-up |\n"
            "|---|---|---|---|---|---|")  # fmt: skip
    lines = [head] + [f"| {n} | {L} | {i} | {s * 1e6:.0f} | {p * 1e6:.0f} | {s / p:.2f} |"
                      for n, L, i, s, p in rows]  # fmt: skip
    text = "\n".join(lines) + "\n"
    sys.stdout.write(text)
    if args.out:
        args.out.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
