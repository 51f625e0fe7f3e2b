"""numpy reference of the nearest tracker's refresh: `NearestTracker`'s bit-for-bit oracle.

The same rule in array form: the checks vectorised over points, and each search an
argsort of every site (the compiled search scans grid cells; its answers must agree).
"""

from __future__ import annotations

import numpy as np

from cosim.swarm.nearest import BRUTE_SITES, CELL, HEAD, HINT, TRACKED, Y0X, Y0Y, NearestTracker


class NumpyNearestTracker(NearestTracker):
    """The same tracker with the per-point refresh in numpy (the compiled one's reference)."""

    def update(self, y: np.ndarray, q: np.ndarray) -> np.ndarray:
        y = np.ascontiguousarray(y, dtype=np.float64)
        q = np.ascontiguousarray(q, dtype=np.float64)
        full = self._full(y, q)
        if full:
            self._restart(y, q)
        else:
            self._add_travel(q, self._q_prev, len(q) > BRUTE_SITES)
        redo = np.arange(len(y)) if full else self._check(y, q)
        if len(redo):
            self._search(redo, y, q)
        self.counts = np.bincount(self.nearest[self.nearest >= 0], minlength=len(q))
        self.evaluations += len(redo)
        self._q_prev = q.copy()
        return self.nearest

    def _add_travel(self, q: np.ndarray, q_prev: np.ndarray, regional: bool) -> None:
        """Each region's travel += the largest step of a site ending it within reach."""
        x0, y0, cell_m, nx, ny = self._region
        nx, ny = int(nx), int(ny)
        d = q - q_prev
        step_m = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
        step = np.zeros(nx * ny + 1)
        step[-1] = step_m.max(initial=0.0)
        if regional and nx * ny:
            pad_m = self.reach_m + 1e-6 * cell_m
            gx0 = np.maximum(np.floor((q[:, 0] - pad_m - x0) / cell_m), 0.0).astype(int)
            gx1 = np.minimum(np.floor((q[:, 0] + pad_m - x0) / cell_m), nx - 1.0).astype(int)
            gy0 = np.maximum(np.floor((q[:, 1] - pad_m - y0) / cell_m), 0.0).astype(int)
            gy1 = np.minimum(np.floor((q[:, 1] + pad_m - y0) / cell_m), ny - 1.0).astype(int)
            for s in np.flatnonzero(step_m > 0.0):
                block = step[:-1].reshape(nx, ny)[gx0[s] : gx1[s] + 1, gy0[s] : gy1[s] + 1]
                np.maximum(block, step_m[s], out=block)
        grow = step > 0.0
        self._travel[grow] = (self._travel[grow] + step[grow]) * (1.0 + 1e-15)

    def _check(self, y: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Points whose answer the checks cannot prove (the others get it); their rows."""
        own = self._margin[:, [Y0X, Y0Y]]
        if len(q) <= BRUTE_SITES:  # the margin against the global travel
            w = self._margin[:, HEAD] - self._travel[0]
            dy = y - own
            return np.flatnonzero(
                ~((w > 0.0) & (dy[:, 0] * dy[:, 0] + dy[:, 1] * dy[:, 1] < w * w))
            )
        lead_d = np.full(len(y), np.inf)
        lead = np.full(len(y), -1)
        for k in range(TRACKED):
            s = self._sites[:, k].astype(np.intp)
            dq = y - q[np.maximum(s, 0)]
            d2 = np.where(s >= 0, dq[:, 0] * dq[:, 0] + dq[:, 1] * dq[:, 1], np.inf)
            better = (s >= 0) & ((lead < 0) | (d2 < lead_d) | ((d2 == lead_d) & (s < lead)))
            lead_d, lead = np.where(better, d2, lead_d), np.where(better, s, lead)
        inside = lead_d < self.radius_sq
        head = self._margin[:, HEAD]
        z = np.where(inside, np.sqrt(lead_d), self.radius_m)
        w = head - (self._travel[self._sites[:, CELL]] + z)
        dy = y - own
        ok = (head == np.inf) | ((w > 0.0) & (dy[:, 0] * dy[:, 0] + dy[:, 1] * dy[:, 1] < w * w))
        self.nearest[ok] = np.where(inside, lead, -1)[ok]
        return np.flatnonzero(~ok)

    def _search(self, rows: np.ndarray, y: np.ndarray, q: np.ndarray) -> None:
        """The four nearest of every site (argsort by (d², index)) and the new state."""
        yr = y[rows]
        dq = yr[:, None, :] - q[None, :, :]
        d2 = dq[..., 0] * dq[..., 0] + dq[..., 1] * dq[..., 1]
        order = np.argsort(d2, axis=1, kind="stable")[:, :4]  # stable: ties → lower index
        e = np.take_along_axis(d2, order, axis=1)
        e = np.concatenate([e, np.full((len(rows), 4 - e.shape[1]), np.inf)], axis=1)
        order = np.concatenate([order, np.full((len(rows), 4 - order.shape[1]), -1)], axis=1)
        self._margin[rows, Y0X], self._margin[rows, Y0Y] = yr[:, 0], yr[:, 1]
        if len(q) <= BRUTE_SITES:
            self._search_few(rows, e, order)
            return
        reach_sq = self.reach_m * self.reach_m
        tracked = np.cumprod(e[:, :TRACKED] <= reach_sq, axis=1).astype(bool)
        self._sites[rows, :TRACKED] = np.where(tracked, order[:, :TRACKED], -1)
        hint = tracked[:, -1] & (e[:, TRACKED] <= reach_sq)
        self._sites[rows, HINT] = np.where(hint, order[:, TRACKED], -1)
        self.nearest[rows] = np.where(tracked[:, 0] & (e[:, 0] < self.radius_sq), order[:, 0], -1)
        x0, y0, cell_m, nx, ny = self._region
        fx = np.floor((yr[:, 0] - x0) * (1.0 / cell_m))
        fy = np.floor((yr[:, 1] - y0) * (1.0 / cell_m))
        within = (fx >= 0) & (fx < nx) & (fy >= 0) & (fy < ny)
        cell = np.where(within, fx * ny + fy, nx * ny).astype(int)
        self._sites[rows, CELL] = cell
        n_tracked = tracked.sum(axis=1)
        far = np.sqrt(np.minimum(e[np.arange(len(rows)), n_tracked], reach_sq))
        head = far - 0.5e-9 * (1.0 + far) + self._travel[cell]
        self._margin[rows, HEAD] = np.where(far < np.inf, head, np.inf)

    def _search_few(self, rows: np.ndarray, e: np.ndarray, order: np.ndarray) -> None:
        """New answers and margins of few sites: nearest, and half its gap to the next."""
        d1, d2 = np.sqrt(e[:, 0]), np.sqrt(e[:, 1])
        inside = e[:, 0] < self.radius_sq
        self.nearest[rows] = np.where(inside, order[:, 0], -1)
        with np.errstate(invalid="ignore"):
            margin = np.where(
                inside, np.minimum(self.radius_m - d1, 0.5 * (d2 - d1)), d1 - self.radius_m
            )
            head = margin - 1e-9 * (1.0 + d1) + self._travel[0]
        self._margin[rows, HEAD] = np.where(margin < np.inf, head, np.inf)
