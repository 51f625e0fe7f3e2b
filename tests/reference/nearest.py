"""numpy reference of the nearest tracker's refresh: `NearestTracker`'s bit-for-bit oracle."""

from __future__ import annotations

import numpy as np

from cosim.swarm.grid import max_distance, sq_norm
from cosim.swarm.nearest import FAR_M, NearestTracker
from tests.reference.law import as_complex


class NumpyNearestTracker(NearestTracker):
    """The same tracker with the per-point refresh in numpy (the compiled one's reference)."""

    def update(self, y: np.ndarray, q: np.ndarray) -> np.ndarray:
        y = np.ascontiguousarray(y, dtype=np.float64)
        q = np.ascontiguousarray(q, dtype=np.float64)
        if self._y_ref is not None and len(q) == len(self._q_prev):
            self._site_travel_m += max_distance(q, self._q_prev)
        self._q_prev = q.copy()
        if self._stale(y, q):
            self._rebuild(y, q)
            self._evaluate(np.arange(len(y)), y, q)
            return self.nearest
        own = sq_norm(y - self._y_eval)
        budget = self._margin - (self._site_travel_m - self._travel_eval)
        redo = np.flatnonzero(own >= budget * np.abs(budget))  # budget ≤ 0 always redoes
        if len(redo):
            self._evaluate(redo, y, q)
        return self.nearest

    def _evaluate(self, rows: np.ndarray, y: np.ndarray, q: np.ndarray) -> None:
        """Exact nearest candidate of the points in `rows`, and their new safety margins."""
        sites = np.empty(len(q) + 1, dtype=np.complex128)
        sites[:-1] = as_complex(q)
        sites[-1] = FAR_M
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
        gap = np.where(inside, np.minimum(gap_second, self.radius_m - d1), d1 - self.radius_m)
        self._margin[rows] = gap - 1e-9 * (1.0 + d1)
        self._y_eval[rows] = yr
        self._travel_eval[rows] = self._site_travel_m
        self.evaluations += len(rows)
