"""Neighbour search without an L² scan: a uniform grid, KD-tree pairs, MAP pair lists.

`bin_points` sorts sites into the cells of a uniform grid (the nearest tracker searches
it). `candidate_matrix` bins sites into cells no smaller than the search radius, so each
point scans only the 3×3 block of cells around it (one compiled pass). `PairTracker`
keeps a Verlet list of MAP pairs within r + skin from it, rebuilt only after some MAP
travelled more than skin/2.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from cosim.core.jit import jit


@jit
def max_distance(a: np.ndarray, b: np.ndarray) -> float:
    """max_k ‖a_k − b_k‖ over rows of two N×2 arrays (0 when empty)."""
    best = 0.0
    for k in range(a.shape[0]):
        dx = a[k, 0] - b[k, 0]
        dy = a[k, 1] - b[k, 1]
        sq = dx * dx + dy * dy
        if sq > best:
            best = sq
    return math.sqrt(best)


@jit
def bin_points(q, cell_m, grid):
    """Sites in square cells of cell_m (at most 4096 along an axis; column-major: cell
    gx·ny + gy), ascending index within a cell: (their coordinates in cell order, the
    site of each, where each cell starts). `grid` receives [x0, y0, cell_m, nx, ny]."""
    n_sites = q.shape[0]
    x0 = x1 = q[0, 0] if n_sites else 0.0
    y0 = y1 = q[0, 1] if n_sites else 0.0
    for s in range(n_sites):
        x0, x1 = min(x0, q[s, 0]), max(x1, q[s, 0])
        y0, y1 = min(y0, q[s, 1]), max(y1, q[s, 1])
    cell_m = max(cell_m, (x1 - x0) / 4096.0, (y1 - y0) / 4096.0)
    nx = int((x1 - x0) / cell_m) + 1
    ny = int((y1 - y0) / cell_m) + 1
    grid[0], grid[1], grid[2], grid[3], grid[4] = x0, y0, cell_m, nx, ny
    cell = np.empty(n_sites, dtype=np.int64)
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    for s in range(n_sites):
        cx = min(int((q[s, 0] - x0) / cell_m), nx - 1)
        cy = min(int((q[s, 1] - y0) / cell_m), ny - 1)
        cell[s] = cx * ny + cy
        start[cell[s] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    order = np.empty(n_sites, dtype=np.int64)
    cell_q = np.empty((n_sites, 2))
    fill = start[:-1].copy()
    for s in range(n_sites):  # ascending site index within each cell
        k = fill[cell[s]]
        order[k] = s
        cell_q[k, 0], cell_q[k, 1] = q[s, 0], q[s, 1]
        fill[cell[s]] += 1
    return cell_q, order, start


@jit
def _grid(q, radius_m):
    """Sites binned into square cells no smaller than radius_m (so a 3×3 block of cells
    holds every site within radius_m of a point), at most ~4 cells per site."""
    x0, y0 = q[0, 0], q[0, 1]
    x1, y1 = x0, y0
    for s in range(q.shape[0]):
        x0, x1 = min(x0, q[s, 0]), max(x1, q[s, 0])
        y0, y1 = min(y0, q[s, 1]), max(y1, q[s, 1])
    cell_m = max(radius_m * (1.0 + 1e-9), math.sqrt((x1 - x0) * (y1 - y0) / (4.0 * q.shape[0])))
    grid = np.empty(5)
    cell_q, order, start = bin_points(q, cell_m, grid)
    return grid[0], grid[1], grid[2], int(grid[3]), int(grid[4]), start, order, cell_q


@jit
def candidate_matrix(y, q, radius_m):
    """Sites within radius_m of each point as a padded (M, W ≥ 2) matrix, ascending per
    row, padded with len(q); and the count per row.

    A uniform grid of cells ≥ radius_m: each point scans the 3×3 block around its cell,
    one contiguous run of cell-ordered sites per column of the block (no M×L scan).
    Two passes (count, then fill); the loop is written out once for both, as calls to a
    helper taking the grid would cost more than the scan.
    """
    m, n_sites = y.shape[0], q.shape[0]
    counts = np.zeros(m, dtype=np.int64)
    if n_sites == 0 or radius_m <= 0.0:
        return np.full((m, 2), n_sites, dtype=np.intp), counts
    radius_sq = radius_m * radius_m
    x0, y0, cell_m, nx, ny, start, order, cell_q = _grid(q, radius_m)
    row = np.empty(n_sites, dtype=np.intp)
    cand = np.empty((0, 0), dtype=np.intp)
    for fill in range(2):
        for r in range(m):
            px, py = y[r, 0], y[r, 1]
            cx = math.floor((px - x0) / cell_m)
            cy = math.floor((py - y0) / cell_m)
            n = 0
            for gx in range(max(cx - 1, 0), min(cx + 2, nx)):
                lo, hi = gx * ny + max(cy - 1, 0), gx * ny + min(cy + 2, ny)
                if hi <= lo:
                    continue
                for k in range(start[lo], start[hi]):
                    dx, dy = px - cell_q[k, 0], py - cell_q[k, 1]
                    if dx * dx + dy * dy <= radius_sq:
                        if fill:  # insertion keeps the row ascending (a handful of sites)
                            s, j = order[k], n
                            while j > 0 and row[j - 1] > s:
                                row[j] = row[j - 1]
                                j -= 1
                            row[j] = s
                        n += 1
            if fill:
                cand[r, :n] = row[:n]
            else:
                counts[r] = n
        if not fill:
            width = 2
            for r in range(m):
                width = max(width, counts[r])
            cand = np.full((m, width), n_sites, dtype=np.intp)
    return cand, counts


def sq_norm(v: np.ndarray) -> np.ndarray:
    """Row-wise squared norm of an N×2 array (column arithmetic: cheaper than einsum)."""
    x, y = v[:, 0], v[:, 1]
    return x * x + y * y


def neighbor_pairs(q: np.ndarray, r: float, sort: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Directed pairs (i, j), i ≠ j, with ‖q_i − q_j‖ ≤ r (KD-tree, no L² scan).

    Sorted by (i, j) unless `sort=False`.
    """
    und = cKDTree(q).query_pairs(r, output_type="ndarray")
    i = np.concatenate([und[:, 0], und[:, 1]])
    j = np.concatenate([und[:, 1], und[:, 0]])
    if not sort:
        return i, j
    order = np.lexsort((j, i))
    return i[order], j[order]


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


@jit
def pair_mates(i, j, n):
    """For each directed pair k = (i[k], j[k]) (sorted by (i, j)) the index of (j[k], i[k])
    in the same list, or −1 if it is not there: a binary search in row j[k] only."""
    starts = np.zeros(n + 1, dtype=np.int64)
    for k in range(i.shape[0]):
        starts[i[k] + 1] += 1
    for a in range(n):
        starts[a + 1] += starts[a]
    mate = np.full(i.shape[0], -1, dtype=np.int64)
    for k in range(i.shape[0]):
        a, b = i[k], j[k]
        lo, hi = starts[b], starts[b + 1]
        while lo < hi:  # first entry of row b whose column is ≥ a
            mid = (lo + hi) // 2
            if j[mid] < a:
                lo = mid + 1
            else:
                hi = mid
        if lo < starts[b + 1] and j[lo] == a:
            mate[k] = lo
    return mate


class PairTracker:
    """Directed MAP pairs within r + skin, re-queried (from the grid) only after some MAP
    travelled more than skin/2: always a superset of the neighbour pairs."""

    def __init__(self, r_m: float, skin_m: float = 6.0) -> None:
        self.r_m = r_m
        self.skin_m = skin_m
        self.rebuilds = 0
        self._q_ref: np.ndarray | None = None
        self._pairs = (np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp))
        self._mates: np.ndarray | None = None

    def pairs(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(i, j, neighbour mask ‖q_i − q_j‖ ≤ r) for the current positions."""
        i, j = self.candidates(q)
        return i, j, sq_norm(q[j] - q[i]) <= self.r_m * self.r_m

    def candidates(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(i, j) of every pair within r + skin and maybe some beyond, sorted by (i, j)."""
        if self._stale(q):
            # sorted by (i, j): sums then run in the order the co-simulation's tables use
            q = np.ascontiguousarray(q, dtype=np.float64)
            cand, _ = candidate_matrix(q, q, self.r_m + self.skin_m)
            real = (cand < len(q)) & (cand != np.arange(len(q))[:, None])
            self._pairs = (np.nonzero(real)[0], cand[real])
            self._mates = None
            self._q_ref = q.copy()
            self.rebuilds += 1
        return self._pairs

    def mates(self, n: int) -> np.ndarray:
        """`pair_mates` of the current candidates (n MAPs), kept until they change."""
        if self._mates is None:
            self._mates = pair_mates(*self._pairs, n)
        return self._mates

    def _stale(self, q: np.ndarray) -> bool:
        if self._q_ref is None or len(q) != len(self._q_ref):
            return True
        return max_distance(q, self._q_ref) > 0.5 * self.skin_m
