"""Benchmark: what `--rrd` adds to a co-simulated paper run (budget: ≤ 20 % of its wall time).

Run as ``.venv/bin/python benchmarks/bench_rerun.py [--repeat N] [--scenario NAME]``.
Each repeat runs the scenario once without and once with the rerun observer (order
alternates) and also times the observer's own calls (on_sample + close, which include
the columnar sends and the file flush), the less noisy figure on a shared machine.
Prints one line per repeat and the medians; the import of rerun is reported apart.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cosim.app  # noqa: F401  (single-threaded BLAS, as the CLI)
from cosim.app.runner import run_scenario
from cosim.scenarios import load


class Timed:
    """Wraps an observer and sums the wall time spent in its calls."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.seconds = 0.0

    def on_sample(self, snap) -> None:
        t0 = time.perf_counter()
        self.inner.on_sample(snap)
        self.seconds += time.perf_counter() - t0

    def close(self) -> None:
        t0 = time.perf_counter()
        self.inner.close()
        self.seconds += time.perf_counter() - t0


def one_run(name: str, rrd: Path | None) -> tuple[float, float]:
    """(run wall time, time inside the rerun observer) of one co-simulated run."""
    scenario = load(name)
    observers = []
    if rrd is not None:
        from cosim.observe.observer import RerunObserver

        observers.append(Timed(RerunObserver(rrd, scenario.params, title=name)))
    t0 = time.perf_counter()
    run_scenario(scenario, 0, None, "cosim", observers=observers, figures=False)
    wall = time.perf_counter() - t0
    return wall, observers[0].seconds if observers else 0.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scenario", default="paper")
    args = ap.parse_args()
    t0 = time.perf_counter()
    import rerun  # noqa: F401 - timed on purpose

    sys.stdout.write(f"import rerun: {time.perf_counter() - t0:.2f} s (once per process)\n")
    base, with_rrd, inside = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeat):
            rrd = Path(tmp) / f"run{k}.rrd"
            order = (None, rrd) if k % 2 == 0 else (rrd, None)
            for target in order:
                wall, obs = one_run(args.scenario, target)
                (with_rrd if target else base).append(wall)
                if target:
                    inside.append(obs)
                    size = target.stat().st_size / 1e6
            sys.stdout.write(
                f"repeat {k}: without {base[-1]:.2f} s, with --rrd {with_rrd[-1]:.2f} s, "
                f"inside the observer {inside[-1]:.2f} s, file {size:.1f} MB\n"
            )
    b, w, i = (statistics.median(x) for x in (base, with_rrd, inside))
    sys.stdout.write(
        f"median: without {b:.2f} s, with {w:.2f} s (+{100 * (w - b) / b:.0f} %), "
        f"observer {i:.2f} s = {100 * i / b:.0f} % of the run without it\n"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
