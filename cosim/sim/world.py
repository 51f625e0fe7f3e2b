"""The ground truth of one run, shared by the kernel and the co-simulation.

Initial MSDs, MAP states and cluster centres come from the run's seed through the
per-component generators, so both modes start from the same world.
"""

from __future__ import annotations

import numpy as np

from cosim.core.params import FailureEvent, Params
from cosim.core.rng import stream
from cosim.core.types import World
from cosim.swarm.clustering import kmeans
from cosim.swarm.grid import neighbor_pairs
from cosim.swarm.underlay import Mobility, generate_msds, make_mobility


def initial_world(params: Params, seed: int) -> World:
    """MSDs from the mixture, MAPs uniform on the boxes, centres by k-means++ to convergence."""
    y, group = generate_msds(params, stream(seed, "msds"))
    # one row of 4 uniforms per MAP (x, y, vx, vy): adding a MAP never shifts another's
    u = stream(seed, "map_init").random((params.L, 4))
    lo, hi = params.init_pos_box_m
    vlo, vhi = params.init_vel_box_mps
    q = lo + (hi - lo) * u[:, :2]
    p = vlo + (vhi - vlo) * u[:, 2:]
    centers = kmeans(y, params.k, stream(seed, "clustering"))
    return World(
        y=y,
        group=group,
        q=q,
        p=p,
        alive=np.ones(params.L, dtype=bool),
        centers=centers,
        fail_time_s=np.full(params.L, np.nan),
    )


def world_mobility(params: Params, world: World, seed: int) -> Mobility:
    """The MSD mobility model of this run, on its own generator."""
    return make_mobility(params, world.group, stream(seed, "mobility"))


def choose_failures(
    event: FailureEvent, q: np.ndarray, alive: np.ndarray, r_m: float, rng: np.random.Generator
) -> np.ndarray:
    """Indices of the MAPs that fail in `event`: random, or highest degree first."""
    alive_idx = np.flatnonzero(alive)
    n_fail = int(np.floor(event.fraction * len(alive_idx) + 0.5))
    if n_fail == 0:
        return np.empty(0, dtype=np.intp)
    if event.kind == "random":
        return np.sort(rng.choice(alive_idx, size=n_fail, replace=False))
    i, _ = neighbor_pairs(q[alive_idx], r_m)
    degree = np.bincount(i, minlength=len(alive_idx))
    order = np.lexsort((alive_idx, -degree))  # highest degree, then lowest index
    return np.sort(alive_idx[order[:n_fail]])


def failure_steps(params: Params) -> list[tuple[int, FailureEvent]]:
    """(step index, event) of each failure, in time order: first step with t ≥ t_s."""
    events = sorted(params.failures, key=lambda e: e.t_s)
    return [(int(np.ceil(e.t_s / params.ts - 1e-9)), e) for e in events]
