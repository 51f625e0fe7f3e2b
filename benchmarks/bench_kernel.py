"""Kernel speed: the paper scenario, and per-step cost as the swarm grows.

    python benchmarks/bench_kernel.py [--repeat 3] [--steps 500] [--sizes 80 320 1280]

Reports wall time and steps per second of the full paper run (M = 2000, L = 80, 2500
steps, metrics every 0.1 s), then the per-step cost for L MAPs and M = 25·L MSDs. The
larger worlds are scaled by √(L/80) in every length (mixture means and spreads,
initial box) so densities — and so neighbour counts — stay the paper's: otherwise
1280 MAPs in the paper's 200 m box would be a different physical problem.
Run on an idle machine; the figures are single-core.
"""

from __future__ import annotations

import argparse
import math
import platform
import time

import cosim.app  # noqa: F401  (single-threaded BLAS, as the CLI)
from cosim.app.warmup import warm_up
from cosim.core.params import Params
from cosim.sim.kernel import Kernel


def scaled_params(n_maps: int, duration_s: float) -> Params:
    """Paper parameters with L MAPs, M = 25·L MSDs, world lengths scaled by √(L/80)."""
    base = Params()
    f = math.sqrt(n_maps / base.L)
    return Params(
        L=n_maps,
        M=25 * n_maps,
        duration_s=duration_s,
        msd_means_m=tuple((f * x, f * y) for x, y in base.msd_means_m),
        msd_vars_m2=tuple((f * f * vx, f * f * vy) for vx, vy in base.msd_vars_m2),
        init_pos_box_m=(f * base.init_pos_box_m[0], f * base.init_pos_box_m[1]),
    )


def time_run(params: Params, seed: int = 0) -> float:
    """Wall time of one kernel run (construction excluded, sampling included)."""
    kernel = Kernel(params, seed)
    t0 = time.perf_counter()
    kernel.run()
    return time.perf_counter() - t0


def steady_per_step_us(params: Params, tail: float = 0.2, seed: int = 0) -> float:
    """µs per step over the last `tail` of a run (after the swarm has formed)."""
    marks: list[tuple[float, float]] = []
    kernel = Kernel(params, seed)
    kernel.run(progress=lambda frac: marks.append((frac, time.perf_counter())))
    end = time.perf_counter()
    frac0, t0 = next((f, t) for f, t in marks if f >= 1.0 - tail)
    return (end - t0) / ((1.0 - frac0) * params.n_steps) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure (best is reported)")
    ap.add_argument("--steps", type=int, default=500, help="steps per scaling run")
    ap.add_argument("--sizes", type=int, nargs="+", default=[80, 320, 1280])
    ap.add_argument(
        "--steady",
        type=int,
        default=0,
        metavar="STEPS",
        help="also time the last 20%% of runs of STEPS steps (the formed swarm)",
    )
    args = ap.parse_args()
    warm_up()  # compiled loops loaded before any timing
    print(
        f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}"
    )
    paper = Params()
    best = min(time_run(paper) for _ in range(args.repeat))
    print(
        f"paper scenario (M={paper.M}, L={paper.L}, {paper.n_steps} steps): "
        f"{best:.3f} s, {paper.n_steps / best:.0f} steps/s (best of {args.repeat})"
    )
    print(f"{'L':>6} {'M':>7} {'steps':>6} {'wall s':>8} {'us/step':>9} {'us/step/(M+L)':>14}")
    for n in args.sizes:
        prm = scaled_params(n, args.steps * Params().ts)
        wall = min(time_run(prm) for _ in range(max(1, args.repeat if n <= 320 else 1)))
        per_step = wall / prm.n_steps * 1e6
        print(
            f"{n:>6} {prm.M:>7} {prm.n_steps:>6} {wall:>8.3f} {per_step:>9.0f} "
            f"{per_step / (prm.M + n):>14.4f}"
        )
    if args.steady:
        print(f"steady state: last 20 % of {args.steady} steps")
        print(f"{'L':>6} {'M':>7} {'us/step':>9} {'us/step/(M+L)':>14}")
        for n in args.sizes:
            prm = scaled_params(n, args.steady * Params().ts)
            per_step = steady_per_step_us(prm)
            print(f"{n:>6} {prm.M:>7} {per_step:>9.0f} {per_step / (prm.M + n):>14.4f}")


if __name__ == "__main__":
    main()
