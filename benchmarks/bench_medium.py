"""Cost of one D2D broadcast round against the swarm's size (issue 12).

    python benchmarks/bench_medium.py [--sizes 80,1000,10000] [--repeat 5] [--model bump]

A formed-swarm-like triangular lattice of L MAPs, d = 20 m spacing, r = 24 m (six
neighbours in reach each), every MAP sending one beacon-sized frame to every MAP.
Two costs per round, best of --repeat after one warm-up round: the medium alone
(links, draws, bit errors, counters; the scheduled deliveries dropped) and the
round with its deliveries run (the callback's dense frames × receivers mask, the
parse). Peak RSS of the process is printed at the end (run one size per process to
read it per size).
"""

from __future__ import annotations

import argparse
import math
import resource
import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.core.params import Params
from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.messages import DEBUG_ARRAY
from cosim.radio.medium import Medium
from cosim.radio.models import make_loss_model

SPACING_M, RANGE_M = 20.0, 24.0


def lattice(n_maps: int, spacing_m: float = SPACING_M) -> np.ndarray:
    """n_maps points of a triangular lattice (rows offset by half a spacing), L×2 metres."""
    side = math.ceil(math.sqrt(n_maps))
    k = np.arange(n_maps)
    row, col = np.divmod(k, side)
    x = (col + 0.5 * (row % 2)) * spacing_m
    y = row * spacing_m * math.sqrt(3.0) / 2.0
    return np.stack([x, y], axis=1)


def beacon_batch(n: int) -> FrameBatch:
    """n copies of one DEBUG_FLOAT_ARRAY beacon (its content does not matter here)."""
    link = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    data = [1.0, -1.0, 0.5, 0.25, 3.0] + [0.0] * 53
    frame = link.debug_float_array_encode(123, b"BEACON", 1, data).pack(link)
    return FrameBatch.from_frames([frame] * n)


def round_cost_s(n_maps: int, model: str, repeat: int, deliver: bool) -> float:
    """Best wall time of one all-send broadcast round (seconds)."""
    prm = Params(L=n_maps, r=RANGE_M, d=SPACING_M, radio_model=model)
    queue: list = []
    medium = Medium(
        prm, make_loss_model(prm), DEBUG_ARRAY, np.random.default_rng(0),
        lambda delay, cb: queue.append(cb),
    )  # fmt: skip
    pos, ids, batch = lattice(n_maps), np.arange(n_maps), beacon_batch(n_maps)
    best = math.inf
    for k in range(repeat + 1):
        t0 = time.perf_counter()
        medium.broadcast(0.1 * k, batch, ids, ids, pos, lambda *a: None)
        if deliver:
            for cb in queue:
                cb()
        best = best if k == 0 else min(best, time.perf_counter() - t0)
        queue.clear()
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="80,1000,10000")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--model", default="bump")
    args = ap.parse_args()
    print(f"model {args.model}, lattice d = {SPACING_M} m, r = {RANGE_M} m, best of {args.repeat}")
    print("| L | medium round (ms) | round with deliveries (ms) |")
    print("|---:|---:|---:|")
    for n in (int(s) for s in args.sizes.split(",")):
        alone = round_cost_s(n, args.model, args.repeat, deliver=False)
        full = round_cost_s(n, args.model, args.repeat, deliver=True)
        print(f"| {n} | {1e3 * alone:.3f} | {1e3 * full:.3f} |", flush=True)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {peak_mb:.0f} MB")


if __name__ == "__main__":
    main()
