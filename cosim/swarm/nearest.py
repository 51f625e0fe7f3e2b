"""Exact nearest-site queries kept up to date incrementally (the hot loop's matching).

Points (MSDs) each aspire to their nearest site (a MAP, or a cluster centre) strictly
within a radius; ties go to the lowest site index. A search finds a point's four nearest
sites (from a grid of the sites; exact within radius + skin, "the reach"). The point
then tracks the first three exactly and remembers how far the fourth was: every step
re-ranks the three at their current positions, and bounds every other site from below
by that distance minus the point's own displacement minus the travel of the sites near
the point since (per cell of a coarse grid of regions, so a fast site far away costs
nothing). While the bound keeps every other site behind the leader (and out of the
radius), the answer is exact without a search. `refresh` has the rule and why it is
exact. With few sites (`refresh_few`) a margin against the largest travel of any site
is tight enough, and a search is a scan of them all.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from cosim.core.jit import jit
from cosim.core.threads import parallel_jit
from cosim.swarm.grid import bin_points, candidate_matrix

TRACKED = 3  # sites a point tracks exactly; the fourth nearest is its next search's hint
HINT, CELL = TRACKED, TRACKED + 1  # columns of the per-point ints after the tracked sites
Y0X, Y0Y, HEAD = 0, 1, 2  # columns of the per-point floats: searched at, far budget
BRUTE_SITES = 4  # at most this many sites (cluster centres): `refresh_few`, scan them all
REGION_CELLS = 256  # most region cells along an axis
TRAVEL_LIMIT_M = 1.0e5  # accumulated travel beyond which every point is searched afresh
PARALLEL_POINTS = 10_000  # fewer points: `refresh` runs serially (bench_threads.py)


@jit
def _before(d2, s, e, t):
    """Whether (d2, s) comes before (e, t): nearer, or as near with a lower index."""
    return d2 < e or (d2 == e and s < t)


@jit
def _insert4(d2, s, top):
    """top = (d1², s1, …, d4², s4), the four nearest so far in (d², index) order, with
    site s at squared distance d2 offered (scalars in a tuple: arrays are slower)."""
    e1, s1, e2, s2, e3, s3, e4, s4 = top
    if _before(d2, s, e4, s4):
        if _before(d2, s, e3, s3):
            e4, s4 = e3, s3
            if _before(d2, s, e2, s2):
                e3, s3 = e2, s2
                if _before(d2, s, e1, s1):
                    e2, s2, e1, s1 = e1, s1, d2, s
                else:
                    e2, s2 = d2, s
            else:
                e3, s3 = d2, s
        else:
            e4, s4 = d2, s
    return e1, s1, e2, s2, e3, s3, e4, s4


@jit
def _scan_all(px, py, q):
    """The four nearest of all sites of (px, py), (d1², s1, …, d4², s4); (inf, len(q))
    where there are fewer."""
    n_sites = q.shape[0]
    top = (np.inf, n_sites, np.inf, n_sites, np.inf, n_sites, np.inf, n_sites)
    for s in range(n_sites):
        dx = px - q[s, 0]
        dy = py - q[s, 1]
        top = _insert4(dx * dx + dy * dy, s, top)
    return top


@jit
def _search(px, py, rho_m, reach_m, q, cq, order, start, grid):
    """The four nearest sites of (px, py) as (d1², s1, …, d4², s4): exact among all
    within rho_m if four are there, else among all within the reach (rho doubles until
    one holds); entries not found are (rho², len(q)). Each pass offers every site of a
    square block of grid cells, one contiguous run per column (cells are column-major)."""
    n_sites = q.shape[0]
    if not math.isfinite(reach_m):
        return _scan_all(px, py, q)
    x0, y0, inv_cell, nx, ny = grid[0], grid[1], 1.0 / grid[2], grid[3], grid[4]
    ny_i = int(ny)
    # a little wider than rho: rounding in the cell bounds may move a site by ulps
    pad_m = 1e-9 * grid[2] + 1e-12 * (abs(px) + abs(py) + abs(x0) + abs(y0))
    rho_m = min(rho_m, reach_m)
    while True:
        rho_sq = rho_m * rho_m  # a site beyond rho is turned away at the first comparison
        top = (rho_sq, n_sites, rho_sq, n_sites, rho_sq, n_sites, rho_sq, n_sites)
        wide_m = rho_m * (1.0 + 1e-9) + pad_m
        gx_lo = max(math.floor((px - wide_m - x0) * inv_cell), 0.0)
        gx_hi = min(math.floor((px + wide_m - x0) * inv_cell), nx - 1.0)
        gy_lo = max(math.floor((py - wide_m - y0) * inv_cell), 0.0)
        gy_hi = min(math.floor((py + wide_m - y0) * inv_cell), ny - 1.0)
        if gx_lo <= gx_hi and gy_lo <= gy_hi:
            lo, hi = int(gy_lo), int(gy_hi) + 1
            for gx in range(int(gx_lo), int(gx_hi) + 1):
                for k in range(start[gx * ny_i + lo], start[gx * ny_i + hi]):
                    dx = px - cq[k, 0]
                    dy = py - cq[k, 1]
                    top = _insert4(dx * dx + dy * dy, order[k], top)
        if top[7] < n_sites or rho_m >= reach_m:
            return top
        rho_m = min(2.0 * rho_m, reach_m)


@jit
def _hint_m(r, px, py, q, sites, fallback_m):
    """Distance now of the farthest of the four sites point r found last (they bound its
    fourth nearest from above), or fallback_m if it found fewer."""
    hint_sq = 0.0
    for k in range(TRACKED + 1):
        s = sites[r, k]
        if s < 0:
            return fallback_m
        dx, dy = px - q[s, 0], py - q[s, 1]
        hint_sq = max(hint_sq, dx * dx + dy * dy)
    return math.sqrt(hint_sq)


@jit
def _region_cell(px, py, x0, y0, inv_cell, nx, ny):
    """Region cell of (px, py), or the global entry nx·ny outside the regions' grid."""
    fx = math.floor((px - x0) * inv_cell)
    fy = math.floor((py - y0) * inv_cell)
    if 0.0 <= fx < nx and 0.0 <= fy < ny:
        return int(fx) * int(ny) + int(fy)
    return int(nx) * int(ny)


@jit
def _search_cell_m(q):
    """Cell size of the sites' search grid: about one site per cell of their box."""
    x0, y0 = x1, y1 = q[0, 0], q[0, 1]
    for s in range(q.shape[0]):
        x0, x1 = min(x0, q[s, 0]), max(x1, q[s, 0])
        y0, y1 = min(y0, q[s, 1]), max(y1, q[s, 1])
    spread = max(x1 - x0, y1 - y0)
    area = (x1 - x0) * (y1 - y0)
    return max(math.sqrt(area / q.shape[0]), spread / (2.0 * math.sqrt(q.shape[0])), 1e-6)


@jit
def _assign(r, answer, nearest, counts):
    """Set point r's answer, keeping the count of points per site."""
    old = nearest[r]
    if old != answer:
        nearest[r] = answer
        if old >= 0:
            counts[old] -= 1
        if answer >= 0:
            counts[answer] += 1


@parallel_jit(min_items=PARALLEL_POINTS)
def refresh(y, q, q_prev, nearest, counts, state, sites, travel, region, consts, full):
    """Bring every point's nearest site up to date (more than BRUTE_SITES sites); the
    number of points searched.

    Why it is exact. A search at time t0 finds point p's nearest sites; p tracks three
    and knows every other site was at least `far` (the fourth distance, at most the
    reach) from y(t0). Let δ = ‖y − y(t0)‖ and T the travel since t0 of p's region (the
    region cell of y(t0) grown by the reach): the sum over steps of the largest step of
    any site that ended that step within reach of the cell. Every untracked site is now
    farther than far − δ − T: if it stayed in the region since t0 it moved at most T, and
    if it entered later it came from farther than the reach ≥ far. The leader is the
    tracked site first in (d², index) order now (exact squared distances). If it is
    inside the radius and d_leader + δ + T < far, it is the answer; if it is outside and
    radius + δ + T < far, no site is inside; else p is searched again. The test reads
    δ² < (head − travel − d_leader)², head = far + travel(t0) − ε/2, ε covering rounding.

    Points are independent: each writes its own rows (`parallel_jit`); the counts per
    site follow from the answers that changed, afterwards.
    """
    radius_m, radius_sq, reach_m = consts[0], consts[1], consts[2]
    if not full:
        _region_travel(q, q_prev, region, reach_m, travel)
    grid = np.empty(5)
    cq, order, start = bin_points(q, _search_cell_m(q), grid)
    rx0, ry0, r_inv, rnx, rny = region[0], region[1], 1.0 / region[2], region[3], region[4]
    reach_sq, n_sites, guess_m = reach_m * reach_m, q.shape[0], 2.0 * grid[2]
    searched = 0
    before = nearest.copy()
    for r in prange(y.shape[0]):  # all written out: a call per point costs more than it
        px, py = y[r, 0], y[r, 1]
        if not full:  # the check: the leader of the tracked sites now, and the far test
            lead_d, lead = np.inf, -1
            for k in range(TRACKED):
                s = sites[r, k]
                if s >= 0:
                    dx, dy = px - q[s, 0], py - q[s, 1]
                    d2 = dx * dx + dy * dy
                    if lead < 0 or _before(d2, s, lead_d, lead):
                        lead_d, lead = d2, s
            inside = lead_d < radius_sq
            w = state[r, HEAD]
            ok = w == np.inf
            if not ok:
                w -= travel[sites[r, CELL]] + (math.sqrt(lead_d) if inside else radius_m)
                dx, dy = px - state[r, Y0X], py - state[r, Y0Y]
                ok = w > 0.0 and dx * dx + dy * dy < w * w
            if ok:
                nearest[r] = lead if inside else -1
                continue
        rho_m = guess_m if full else _hint_m(r, px, py, q, sites, guess_m)
        e1, s1, e2, s2, e3, s3, e4, s4 = _search(px, py, rho_m, reach_m, q, cq, order, start,
                                                 grid)  # fmt: skip
        # tracked: found within the reach, so certainly the nearest ones, in order
        t1 = s1 < n_sites and e1 <= reach_sq
        t2 = t1 and s2 < n_sites and e2 <= reach_sq
        t3 = t2 and s3 < n_sites and e3 <= reach_sq
        sites[r, 0] = s1 if t1 else -1
        sites[r, 1] = s2 if t2 else -1
        sites[r, 2] = s3 if t3 else -1
        sites[r, HINT] = s4 if t3 and s4 < n_sites else -1
        nearest[r] = s1 if t1 and e1 < radius_sq else -1
        cell = _region_cell(px, py, rx0, ry0, r_inv, rnx, rny)
        sites[r, CELL] = cell
        state[r, Y0X], state[r, Y0Y] = px, py
        far = math.sqrt(min(e4 if t3 else (e3 if t2 else (e2 if t1 else e1)), reach_sq))
        state[r, HEAD] = far - 0.5e-9 * (1.0 + far) + travel[cell] if far < np.inf else np.inf
        searched += 1
    _recount(before, nearest, counts)
    return searched


@jit
def _recount(before, nearest, counts):
    """Keep the count of points per site as the answers changed from `before`."""
    for r in range(nearest.shape[0]):
        if before[r] != nearest[r]:
            if before[r] >= 0:
                counts[before[r]] -= 1
            if nearest[r] >= 0:
                counts[nearest[r]] += 1


@jit
def refresh_few(y, q, q_prev, nearest, counts, state, travel, consts, full):
    """`refresh` for at most BRUTE_SITES sites; the number of points scanned.

    Each point keeps a margin from its last scan: half the gap from its nearest site to
    the next, or its gap to the radius. Its own displacement plus the largest travel of
    any site since must stay below it (triangle inequality), else all sites are scanned.
    """
    radius_m, radius_sq = consts[0], consts[1]
    if not full:
        _region_travel(q, q_prev, np.zeros(5), 0.0, travel)
    scanned = 0
    for r in range(y.shape[0]):
        px, py = y[r, 0], y[r, 1]
        if not full:
            w = state[r, HEAD] - travel[0]
            dx, dy = px - state[r, Y0X], py - state[r, Y0Y]
            if w > 0.0 and dx * dx + dy * dy < w * w:
                continue
        e1, s1, e2, _, _, _, _, _ = _scan_all(px, py, q)
        d1, d2 = math.sqrt(e1), math.sqrt(e2)
        inside = e1 < radius_sq
        _assign(r, s1 if inside else -1, nearest, counts)
        margin = min(radius_m - d1, 0.5 * (d2 - d1)) if inside else d1 - radius_m
        state[r, Y0X], state[r, Y0Y] = px, py
        state[r, HEAD] = margin - 1e-9 * (1.0 + d1) + travel[0] if margin < np.inf else np.inf
        scanned += 1
    return scanned


@jit
def _region_travel(q, q_prev, region, reach_m, travel):
    """Add to each region's travel the largest step of the sites that ended it within
    reach of the region's cell (the last entry: of all sites), rounded up."""
    x0, y0, cell_m = region[0], region[1], region[2]
    nx, ny = int(region[3]), int(region[4])
    n_cells = nx * ny
    step = np.zeros(n_cells + 1)
    pad_m = reach_m + 1e-6 * cell_m  # wider than the reach: rounding in the cell bounds
    for s in range(q.shape[0]):
        dx, dy = q[s, 0] - q_prev[s, 0], q[s, 1] - q_prev[s, 1]
        d = math.sqrt(dx * dx + dy * dy)
        step[n_cells] = max(step[n_cells], d)
        if d == 0.0 or n_cells == 0:
            continue
        gx0 = max(math.floor((q[s, 0] - pad_m - x0) / cell_m), 0.0)
        gx1 = min(math.floor((q[s, 0] + pad_m - x0) / cell_m), nx - 1.0)
        gy0 = max(math.floor((q[s, 1] - pad_m - y0) / cell_m), 0.0)
        gy1 = min(math.floor((q[s, 1] + pad_m - y0) / cell_m), ny - 1.0)
        for gx in range(int(gx0), int(gx1) + 1):
            for c in range(gx * ny + int(gy0), gx * ny + int(gy1) + 1):
                step[c] = max(step[c], d)
    for c in range(n_cells + 1):
        if step[c] > 0.0:  # rounded up: the sum never falls below the true travel
            travel[c] = (travel[c] + step[c]) * (1.0 + 1e-15)


@jit
def count_assigned(nearest: np.ndarray, n_sites: int) -> np.ndarray:
    """Points per site (−1 entries skipped): `np.bincount(nearest[nearest >= 0])`."""
    out = np.zeros(n_sites, dtype=np.int64)
    for s in nearest:
        if s >= 0:
            out[s] += 1
    return out


def region_grid(y: np.ndarray, q: np.ndarray, reach_m: float) -> np.ndarray:
    """[x0, y0, cell, nx, ny] of square region cells (at least half the reach) over the
    points and sites; no cells for an infinite reach (then one global region)."""
    if not np.isfinite(reach_m) or len(y) == 0:
        return np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    both = np.concatenate([y, q]) if len(q) else y
    lo, hi = both.min(axis=0), both.max(axis=0)
    cell_m = max(0.5 * reach_m, float((hi - lo).max()) / REGION_CELLS, 1e-6)
    nx, ny = (np.floor((hi - lo) / cell_m) + 1).astype(int)
    return np.array([lo[0], lo[1], cell_m, nx, ny], dtype=np.float64)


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
        #: searches are exact within the reach; farther sites are only bounded
        self.reach_m = radius_m + skin_m if np.isfinite(radius_m) else np.inf
        self.rebuilds = 0  # updates that searched every point (first, reset, new sizes)
        self.evaluations = 0  # point searches
        self._q_prev: np.ndarray | None = None
        self.nearest = np.empty(0, dtype=np.intp)
        #: points per site: `count_assigned(nearest, len(q))`, kept as answers change
        self.counts = np.zeros(0, dtype=np.int64)
        self._margin = np.empty((0, HEAD + 1))  # per point: searched at, far budget
        self._sites = np.empty((0, CELL + 1), dtype=np.int32)  # tracked, hint, region
        self._travel = np.zeros(1)
        self._region = region_grid(np.empty((0, 2)), np.empty((0, 2)), np.inf)

    def reset(self) -> None:
        """Search every point afresh at the next update (e.g. after sites disappeared)."""
        self._q_prev = None

    def update(self, y: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Index of the nearest site strictly within the radius for each point, or −1."""
        y = np.ascontiguousarray(y, dtype=np.float64)
        q = np.ascontiguousarray(q, dtype=np.float64)
        full = self._full(y, q)
        if full:
            self._restart(y, q)
        consts = np.array([self.radius_m, self.radius_sq, self.reach_m])
        if len(q) <= BRUTE_SITES:
            self.evaluations += refresh_few(
                y, q, self._q_prev, self.nearest, self.counts, self._margin, self._travel,
                consts, full,
            )  # fmt: skip
        else:
            self.evaluations += refresh(
                y, q, self._q_prev, self.nearest, self.counts, self._margin, self._sites,
                self._travel, self._region, consts, full,
            )  # fmt: skip
        if full:  # counted afresh (the refresh keeps them as answers change)
            self.counts = count_assigned(self.nearest, len(q))
        self._q_prev = q.copy()
        return self.nearest

    def pairs(self, y: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(point, site) pairs with d² ≤ a hair over radius_sq (every pair inside, perhaps
        a few on the rim: filter by d² < radius_sq), sorted by (point, site)."""
        cand, _ = candidate_matrix(y, q, math.sqrt(self.radius_sq) * (1 + 1e-12) + 1e-12)
        real = cand < len(q)
        return np.nonzero(real)[0], cand[real]

    def _full(self, y: np.ndarray, q: np.ndarray) -> bool:
        """Whether every point must be searched afresh (first call, reset, new sizes, or
        travel so long that its rounding could matter)."""
        if self._q_prev is None or len(q) != len(self._q_prev) or len(y) != len(self.nearest):
            return True
        return bool(self._travel[-1] > TRAVEL_LIMIT_M)  # the global entry bounds them all

    def _restart(self, y: np.ndarray, q: np.ndarray) -> None:
        """Fresh per-point state and regions; the next refresh searches every point."""
        local = len(q) > BRUTE_SITES  # else `refresh_few`: no sites tracked, no regions
        self._region = region_grid(y, q, self.reach_m if local else np.inf)
        self._travel = np.zeros(int(self._region[3] * self._region[4]) + 1)
        self.nearest = np.full(len(y), -1, dtype=np.intp)
        self.counts = np.zeros(len(q), dtype=np.int64)
        self._margin = np.zeros((len(y), HEAD + 1))
        self._sites = np.full((len(y) if local else 0, CELL + 1), -1, dtype=np.int32)
        self._q_prev = q
        self.rebuilds += 1
