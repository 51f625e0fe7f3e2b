"""Exact nearest-site queries kept up to date incrementally (the hot loop's matching).

Points (MSDs) each aspire to their nearest site (a MAP, or a cluster centre) within a
radius. A Verlet list holds each point's sites within radius + skin as a padded
matrix, rebuilt only after points and sites together moved more than the skin. On
top, each point keeps a safety margin from its last exact evaluation: half the gap
between its nearest and second-nearest candidate, or its gap to the radius. By the
triangle inequality its answer cannot change until its own displacement plus the
largest site travel since then exceeds that margin, so each step re-evaluates only
the points that used up their margin. Ties go to the lowest site index.
"""

from __future__ import annotations

import math

import numpy as np

from cosim.core.jit import jit
from cosim.swarm.grid import candidate_matrix, max_distance, pairs_within

FAR_M = 1.0e12  # x of the sentinel site that pads candidate matrices


@jit
def _evaluate_row(r, y, q, cand, nearest, margin, y_eval, travel_eval, travel, radius, radius_sq):
    """Exact nearest candidate of point r and its safety margin (`NearestTracker` doc)."""
    n_sites = q.shape[0]
    width = cand.shape[1]
    d1sq = d2sq = np.inf
    first = 0
    for c in range(width):  # candidates ascend by site index: ties go to the lowest
        s = cand[r, c]
        if s < n_sites:
            dx = y[r, 0] - q[s, 0]
            dy = y[r, 1] - q[s, 1]
        else:
            dx = y[r, 0] - FAR_M
            dy = y[r, 1] - 0.0
        d2 = dx * dx + dy * dy
        if d2 < d1sq:
            d1sq, d2sq, first = d2, d1sq, c
        elif d2 < d2sq:
            d2sq = d2
        if s >= n_sites:  # the padding: every further entry is this same sentinel
            break
    d1 = math.sqrt(d1sq)
    gap_second = 0.5 * (math.sqrt(d2sq) - d1)
    if d1sq < radius_sq:
        nearest[r] = cand[r, first]
        gap = min(gap_second, radius - d1)
    else:
        nearest[r] = -1
        gap = d1 - radius
    margin[r] = gap - 1e-9 * (1.0 + d1)
    y_eval[r, 0] = y[r, 0]
    y_eval[r, 1] = y[r, 1]
    travel_eval[r] = travel


@jit
def nearest_refresh(
    y, q, cand, nearest, margin, y_eval, travel_eval, travel, radius, radius_sq, every
):
    """Re-evaluate the points whose margin is used up (all of them if `every`); their count."""
    evaluated = 0
    for r in range(y.shape[0]):
        if not every:
            dx = y[r, 0] - y_eval[r, 0]
            dy = y[r, 1] - y_eval[r, 1]
            own = dx * dx + dy * dy
            budget = margin[r] - (travel - travel_eval[r])
            if own < budget * abs(budget):  # budget ≤ 0 always redoes
                continue
        _evaluate_row(
            r, y, q, cand, nearest, margin, y_eval, travel_eval, travel, radius, radius_sq
        )
        evaluated += 1
    return evaluated


@jit
def count_assigned(nearest: np.ndarray, n_sites: int) -> np.ndarray:
    """Points per site (−1 entries skipped): `np.bincount(nearest[nearest >= 0])`."""
    out = np.zeros(n_sites, dtype=np.int64)
    for s in nearest:
        if s >= 0:
            out[s] += 1
    return out


class NearestTracker:
    """Nearest site within `radius_m` of every point, exact at every update."""

    def __init__(
        self,
        radius_m: float,
        skin_m: float = 4.0,
        radius_sq: float | None = None,
    ) -> None:
        self.radius_m = radius_m
        #: the rule itself: inside when d² < radius_sq (exact, no square root involved)
        self.radius_sq = radius_m * radius_m if radius_sq is None else radius_sq
        self.skin_m = skin_m if np.isfinite(radius_m) else np.inf
        self.rebuilds = 0
        self.evaluations = 0
        self._y_ref: np.ndarray | None = None
        self._q_ref = np.empty((0, 2))
        self._q_prev = np.empty((0, 2))
        self._site_travel_m = 0.0  # upper bound of any site's travel since the rebuild
        self._pairs: tuple[np.ndarray, np.ndarray] | None = None
        self._cand = np.empty((0, 2), dtype=np.intp)
        self.nearest = np.empty(0, dtype=np.intp)
        self._y_eval = np.empty((0, 2))
        self._travel_eval = np.empty(0)
        self._margin = np.empty(0)

    @property
    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """The Verlet list as (point, site) index pairs, sorted by (point, site)."""
        if self._pairs is None:
            real = self._cand < len(self._q_ref)
            self._pairs = (np.nonzero(real)[0], self._cand[real])
        return self._pairs

    def reset(self) -> None:
        """Force a rebuild at the next update (e.g. after sites disappeared)."""
        self._y_ref = None

    def update(self, y: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Index of the nearest site strictly within the radius for each point, or −1."""
        y = np.ascontiguousarray(y, dtype=np.float64)
        q = np.ascontiguousarray(q, dtype=np.float64)
        if self._y_ref is not None and len(q) == len(self._q_prev):
            self._site_travel_m += max_distance(q, self._q_prev)
        self._q_prev = q.copy()
        stale = self._stale(y, q)
        if stale:
            self._rebuild(y, q)
        self.evaluations += nearest_refresh(
            y, q, self._cand, self.nearest, self._margin, self._y_eval,
            self._travel_eval, self._site_travel_m, self.radius_m, self.radius_sq, stale,
        )  # fmt: skip
        return self.nearest

    def _stale(self, y: np.ndarray, q: np.ndarray) -> bool:
        if self._y_ref is None or len(q) != len(self._q_ref) or len(y) != len(self._y_ref):
            return True
        if not np.isfinite(self.skin_m):
            return False
        moved = max_distance(y, self._y_ref)
        return moved + self._site_travel_m > self.skin_m

    def _rebuild(self, y: np.ndarray, q: np.ndarray) -> None:
        """New Verlet list: candidate sites within radius + skin, as a padded matrix."""
        reach_m = self.radius_m + self.skin_m
        if np.isfinite(reach_m):  # a grid in one compiled pass (len(q) is the sentinel)
            self._cand, _ = candidate_matrix(y, q, reach_m)
            self._pairs = None
        else:
            pt, site = pairs_within(y, q, reach_m)
            self._pairs = (pt, site)
            counts = np.bincount(pt, minlength=len(y))
            width = max(2, int(counts.max(initial=0)))
            cand = np.full((len(y), width), len(q), dtype=np.intp)
            starts = np.r_[0, np.cumsum(counts)[:-1]]
            cand[pt, np.arange(len(pt)) - np.repeat(starts, counts)] = site
            self._cand = cand
        self._y_ref, self._q_ref = y.copy(), q.copy()
        self._y_eval = y.copy()
        self._travel_eval = np.zeros(len(y))
        self._site_travel_m = 0.0
        self.nearest = np.full(len(y), -1, dtype=np.intp)
        self._margin = np.zeros(len(y))
        self.rebuilds += 1
