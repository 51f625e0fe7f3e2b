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

import numpy as np
from scipy.spatial import cKDTree

from cosim import jit

_FAR_M = jit.FAR_M  # position of the sentinel site that pads the candidate matrix


def pairs_within(y: np.ndarray, q: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """All (point, site) index pairs with planar distance ≤ radius_m, sorted by (point, site)."""
    if len(y) == 0 or len(q) == 0 or radius_m <= 0:
        return np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp)
    if not np.isfinite(radius_m):
        pt, site = np.divmod(np.arange(len(y) * len(q)), len(q))
        return pt, site
    recs = cKDTree(y).sparse_distance_matrix(cKDTree(q), radius_m, output_type="ndarray")
    pt = recs["i"].astype(np.intp)
    site = recs["j"].astype(np.intp)
    order = np.argsort(pt * len(q) + site, kind="stable")
    return pt[order], site[order]


def sq_norm(v: np.ndarray) -> np.ndarray:
    """Row-wise squared norm of an N×2 array (column arithmetic: cheaper than einsum)."""
    x, y = v[:, 0], v[:, 1]
    return x * x + y * y


class NearestTracker:
    """Nearest site within `radius_m` of every point, exact at every update."""

    def __init__(
        self,
        radius_m: float,
        skin_m: float = 4.0,
        radius_sq: float | None = None,
        compiled: bool = True,
    ) -> None:
        self.radius_m = radius_m
        #: evaluate with the compiled loop (`jit.nearest_refresh`), else the numpy reference
        self.compiled = compiled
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
            self._site_travel_m += jit.max_distance(q, self._q_prev)
        self._q_prev = q.copy()
        stale = self._stale(y, q)
        if stale:
            self._rebuild(y, q)
        if self.compiled:
            self.evaluations += jit.nearest_refresh(
                y, q, self._cand, self.nearest, self._margin, self._y_eval,
                self._travel_eval, self._site_travel_m, self.radius_m, self.radius_sq, stale,
            )  # fmt: skip
            return self.nearest
        if stale:
            self._evaluate(np.arange(len(y)), y, q)
            return self.nearest
        own = sq_norm(y - self._y_eval)
        budget = self._margin - (self._site_travel_m - self._travel_eval)
        redo = np.flatnonzero(own >= budget * np.abs(budget))  # budget ≤ 0 always redoes
        if len(redo):
            self._evaluate(redo, y, q)
        return self.nearest

    def _stale(self, y: np.ndarray, q: np.ndarray) -> bool:
        if self._y_ref is None or len(q) != len(self._q_ref) or len(y) != len(self._y_ref):
            return True
        if not np.isfinite(self.skin_m):
            return False
        moved = jit.max_distance(y, self._y_ref)
        return moved + self._site_travel_m > self.skin_m

    def _rebuild(self, y: np.ndarray, q: np.ndarray) -> None:
        """New Verlet list: candidate sites within radius + skin, as a padded matrix."""
        reach_m = self.radius_m + self.skin_m
        if np.isfinite(reach_m):  # a grid in one compiled pass (len(q) is the sentinel)
            self._cand, _ = jit.candidate_matrix(y, q, reach_m)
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

    def _evaluate(self, rows: np.ndarray, y: np.ndarray, q: np.ndarray) -> None:
        """Exact nearest candidate of the points in `rows`, and their new safety margins.

        The numpy reference of `jit.nearest_refresh` (used when not `compiled`).
        """
        sites = np.empty(len(q) + 1, dtype=np.complex128)
        sites[:-1] = as_complex(q)
        sites[-1] = _FAR_M
        cand = self._cand[rows]
        yr = y[rows]
        d = as_complex(yr)[:, None] - sites[cand]
        d2 = d.real * d.real + d.imag * d.imag
        first = np.argmin(d2, axis=1)  # candidates ascend by site index: ties → lowest
        idx = np.arange(len(rows))
        d1sq = d2[idx, first]
        d2[idx, first] = np.inf
        d1 = np.sqrt(d1sq)
        gap_second = 0.5 * (np.sqrt(d2.min(axis=1)) - d1)
        inside = d1sq < self.radius_sq
        self.nearest[rows] = np.where(inside, cand[idx, first], -1)
        # inside: keep nearest and stay inside; outside: stay outside (both ≥ 0 here)
        gap = np.where(inside, np.minimum(gap_second, self.radius_m - d1), d1 - self.radius_m)
        self._margin[rows] = gap - 1e-9 * (1.0 + d1)  # guard against rounding
        self._y_eval[rows] = yr
        self._travel_eval[rows] = self._site_travel_m
        self.evaluations += len(rows)


def as_complex(v: np.ndarray) -> np.ndarray:
    """View an N×2 float array as N complex numbers x + iy (copies only if needed)."""
    v = np.ascontiguousarray(v, dtype=np.float64).reshape(-1, 2)
    return v.view(np.complex128).ravel()
