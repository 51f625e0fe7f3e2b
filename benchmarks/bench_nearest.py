"""Time of the nearest tracker's updates inside a kernel run (scale-1000 by default).

    python benchmarks/bench_nearest.py [--scenario scale-1000] [--steps N]

Wraps `NearestTracker.update` with a perf_counter and reports, for the MAP tracker
(`refresh`) and the cluster-centre one (`refresh_few`) apart, the time in updates and
the points searched (`evaluations`), in the first 5 s of simulated time and after.
Run on an idle machine and compare runs made in the same conditions.
"""

from __future__ import annotations

import argparse
import time

import cosim.app  # noqa: F401  (single-threaded BLAS, as the CLI)
from cosim.app.warmup import warm_up
from cosim.scenarios import load
from cosim.sim.kernel import Kernel
from cosim.swarm.nearest import BRUTE_SITES, NearestTracker


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="scale-1000")
    ap.add_argument("--steps", type=int, default=0, help="0: the whole run")
    args = ap.parse_args()
    sc = load(args.scenario)
    params = sc.params
    if args.steps:
        params = params.model_copy(update={"duration_s": args.steps * params.ts})
    warm_up()
    calls: list[tuple[bool, int, float, int]] = []  # (many sites, step, seconds, searched)
    update = NearestTracker.update
    step = [0]

    def timed(self, y, q):
        t0, e0 = time.perf_counter(), self.evaluations
        out = update(self, y, q)
        calls.append((len(q) > BRUTE_SITES, step[0], time.perf_counter() - t0, 0))
        calls[-1] = (*calls[-1][:3], self.evaluations - e0)
        return out

    NearestTracker.update = timed
    kernel = Kernel(params, sc.seed)
    step_fn = kernel.mobility.step

    def counted(y):
        step[0] += 1
        return step_fn(y)

    kernel.mobility.step = counted
    t0 = time.perf_counter()
    kernel.run()
    wall = time.perf_counter() - t0
    n5 = round(5.0 / params.ts)
    print(f"{args.scenario}: kernel wall {wall:.2f} s, {step[0]} steps")
    for many, name in ((True, "refresh"), (False, "refresh_few")):
        mine = [c for c in calls if c[0] == many]
        for label, part in (("first 5 s", [c for c in mine if c[1] < n5]),
                            ("after", [c for c in mine if c[1] >= n5])):  # fmt: skip
            t, e = sum(c[2] for c in part), sum(c[3] for c in part)
            print(f"  {name:11s} {label:9s}: {t:7.3f} s in {len(part):5d} calls, {e} searched")


if __name__ == "__main__":
    main()
