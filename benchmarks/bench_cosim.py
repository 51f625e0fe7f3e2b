"""Co-simulation speed against the kernel, in one run, with a profile of the hot path.

    python benchmarks/bench_cosim.py [--repeat 3] [--profile 15]

Times (best of --repeat, construction excluded): the kernel on `paper`; the
co-simulation of `paper-ideal` (ideal vehicles and radio, every message every tick);
the co-simulation of `paper` (autopilot vehicles, 100 Hz control and setpoints,
100 Hz telemetry, 10 Hz beacons, bump radio). Targets: paper co-simulation ≥ 20×
real time and ≤ 2× the kernel. Then a cProfile of one co-simulated paper run, sorted
by own time. Run on an idle machine; the figures are single-core.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import platform
import pstats
import time

import cosim.app  # noqa: F401  (single-threaded BLAS, as the CLI)
from cosim.app.warmup import warm_up
from cosim.scenarios import load
from cosim.sim.engine import CoSimulation
from cosim.sim.kernel import Kernel


def best_wall(factory, repeat: int) -> float:
    """Best wall time of `repeat` fresh runs."""
    walls = []
    for _ in range(repeat):
        sim = factory()
        t0 = time.perf_counter()
        sim.run()
        walls.append(time.perf_counter() - t0)
    return min(walls)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--profile", type=int, default=15, help="profile rows to show (0: none)")
    args = ap.parse_args()
    warm_up()  # compiled loops loaded before any timing
    print(
        f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}"
    )
    paper, ideal = load("paper").params, load("paper-ideal").params
    kernel = best_wall(lambda: Kernel(paper, 0), args.repeat)
    co_ideal = best_wall(lambda: CoSimulation(ideal, 0), args.repeat)
    co_paper = best_wall(lambda: CoSimulation(paper, 0), args.repeat)
    dur = paper.duration_s
    print(f"kernel, paper          {kernel:7.3f} s  {dur / kernel:6.1f}x real time")
    print(
        f"cosim, paper-ideal     {co_ideal:7.3f} s  {dur / co_ideal:6.1f}x real time  "
        f"{co_ideal / kernel:5.2f}x kernel"
    )
    print(
        f"cosim, paper           {co_paper:7.3f} s  {dur / co_paper:6.1f}x real time  "
        f"{co_paper / kernel:5.2f}x kernel   (targets: >= 20x real time, <= 2x kernel)"
    )
    if args.profile:
        prof = cProfile.Profile()
        sim = CoSimulation(paper, 0)
        prof.runcall(sim.run)
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(args.profile)
        print(out.getvalue())


if __name__ == "__main__":
    main()
