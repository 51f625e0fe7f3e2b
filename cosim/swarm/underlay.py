"""The MSD population (ground devices): Gaussian-mixture placement and mobility (method.md §7–8)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from cosim.core import threads
from cosim.core.jit import jit
from cosim.core.params import Params

PARALLEL_MSDS = 50_000  # fewer MSDs: the walk is drawn on one thread (bench_threads.py)


@jit
def walk_step(y: np.ndarray, u: np.ndarray, s_m: float) -> np.ndarray:
    """y + s·ξ with ξ = −1 + 2u, exactly `rng.uniform(−1, 1)` from the doubles u."""
    out = np.empty_like(y)
    for k in range(y.shape[0]):
        for c in range(y.shape[1]):
            out[k, c] = y[k, c] + s_m * (-1.0 + 2.0 * u[k, c])
    return out


def generate_msds(params: Params, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """M positions from the equal-weight Gaussian mixture, and each MSD's component."""
    means = np.asarray(params.msd_means_m, dtype=float)
    stds = np.sqrt(np.asarray(params.msd_vars_m2, dtype=float))
    group = rng.integers(len(means), size=params.M)
    y = means[group] + stds[group] * rng.standard_normal((params.M, 2))
    return y, group


class Mobility(Protocol):
    """One step of MSD motion: positions in, positions out (never in place)."""

    def step(self, y: np.ndarray) -> np.ndarray: ...


@dataclass
class StaticMobility:
    """MSDs do not move."""

    def step(self, y: np.ndarray) -> np.ndarray:
        return y


@jit
def walk_into(y: np.ndarray, u: np.ndarray, s_m: float, out: np.ndarray) -> None:
    """`walk_step` written into out (rows of a chunk)."""
    for k in range(y.shape[0]):
        for c in range(y.shape[1]):
            out[k, c] = y[k, c] + s_m * (-1.0 + 2.0 * u[k, c])


@dataclass
class RandomWalk:
    """The paper's walk: y⁺ = y + s·ξ, ξ ~ U([−1, 1]²) per MSD and step.

    On several threads each takes a chunk of the MSDs and draws its part of the one
    stream itself: a copy of the generator advanced past the draws of the rows before
    (PCG64 jumps ahead in O(log n)), so the draws are those of one `rng.random` call,
    bit for bit, for any number of threads.
    """

    s_m: float
    rng: np.random.Generator
    _copies: list[np.random.Generator] = field(default_factory=list, repr=False)
    _chooser: threads.Chooser = field(default_factory=threads.Chooser, repr=False)
    _draws: np.ndarray = field(default_factory=lambda: np.empty((0, 2)), repr=False)

    def step(self, y: np.ndarray) -> np.ndarray:
        # rng.uniform(-1, 1) is −1 + 2·(a double of rng.random); fused with the update
        y = np.ascontiguousarray(y, dtype=np.float64)
        if self._draws.shape != y.shape:  # kept: a fresh 2·M doubles each step costs
            self._draws = np.empty_like(y)  # the page faults of a new allocation
        if not threads.wants_parallel(len(y), PARALLEL_MSDS):
            return walk_step(y, self.rng.random(out=self._draws), self.s_m)
        out = np.empty_like(y)
        start = self.rng.bit_generator.state
        width = y.shape[1]

        def chunk(k: int, a: int, b: int) -> None:
            while len(self._copies) <= k:  # one per chunk, reused: building one seeds it
                self._copies.append(np.random.Generator(np.random.PCG64(0)))
            gen = self._copies[k]
            gen.bit_generator.state = start
            gen.bit_generator.advance(a * width)
            u = gen.random(out=self._draws[a:b])
            walk_into(y[a:b], u, self.s_m, out[a:b])

        threads.in_chunks(chunk, len(y), PARALLEL_MSDS, self._chooser)
        self.rng.bit_generator.advance(y.size)  # past every draw, as one call would be
        return out


@dataclass
class GroupDrift:
    """Each mixture component drifts toward its goal at a speed; members keep the walk."""

    group: np.ndarray
    goals_m: np.ndarray
    step_m: float
    walk: RandomWalk

    def step(self, y: np.ndarray) -> np.ndarray:
        centroid = _group_means(y, self.group, len(self.goals_m))
        to_goal = self.goals_m - centroid
        dist = np.linalg.norm(to_goal, axis=1, keepdims=True)
        move = to_goal * np.minimum(1.0, self.step_m / np.maximum(dist, 1e-12))
        return self.walk.step(y) + move[self.group]


def _group_means(y: np.ndarray, group: np.ndarray, k: int) -> np.ndarray:
    """Mean position of each group (K×2); an empty group sits at the origin."""
    counts = np.maximum(np.bincount(group, minlength=k), 1)
    return np.stack(
        [np.bincount(group, weights=y[:, c], minlength=k) / counts for c in range(2)], axis=1
    )


def make_mobility(params: Params, group: np.ndarray, rng: np.random.Generator) -> Mobility:
    """The mobility model the params name, drawing from its own generator."""
    walk = RandomWalk(params.s, rng)
    if params.mobility == "static":
        return StaticMobility()
    if params.mobility == "group-drift":
        goals = np.asarray(params.group_goals_m, dtype=float)
        return GroupDrift(group, goals, params.group_speed_mps * params.ts, walk)
    return walk
