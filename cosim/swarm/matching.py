"""MSD–MAP matching (method.md §3): nearest in-range MAP, capacity N_max, optional fallback.

All rules work on *candidate pairs* (MSD, MAP, squared distance) sorted by MSD, so the
pure `match` (candidates from a KD-tree) and the kernel's `CoverageTracker` (exact
nearest answers kept up to date incrementally; candidates from one grid pass) agree.
Ties in distance go to the lowest MAP index.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cosim.core.jit import jit
from cosim.core.params import Params
from cosim.swarm.grid import pairs_within
from cosim.swarm.nearest import NearestTracker, count_assigned  # noqa: F401 (re-exported)


@dataclass(frozen=True)
class Candidates:
    """In-range (MSD, MAP) pairs sorted by MSD index, with squared planar distances."""

    msd: np.ndarray
    map: np.ndarray
    d2: np.ndarray
    n_msds: int
    n_maps: int


def coverage_radius_sq(params: Params) -> float:
    """Squared planar radius within which an MSD attaches: r², or r² − h² for slant range
    (kept squared: the rule is d² < this, with no rounding from a square root)."""
    if params.coverage_distance == "planar":
        return params.r * params.r
    return max(params.r * params.r - params.h * params.h, 0.0)


def coverage_radius(params: Params) -> float:
    """Planar radius within which an MSD can attach: r, or √(r² − h²) for slant range."""
    return float(np.sqrt(coverage_radius_sq(params)))


def candidates_in_range(
    y: np.ndarray, q: np.ndarray, msd: np.ndarray, mp: np.ndarray, radius_sq: float
) -> Candidates:
    """Keep the pairs strictly inside the coverage radius: d² < radius_sq."""
    diff = y[msd] - q[mp]
    d2 = diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1]
    keep = d2 < radius_sq
    return Candidates(msd[keep], mp[keep], d2[keep], len(y), len(q))


def nearest_map(c: Candidates) -> np.ndarray:
    """The MAP each MSD aspires to (nearest in range, lowest index on ties), or −1."""
    out = np.full(c.n_msds, -1, dtype=np.intp)
    if len(c.msd) == 0:
        return out
    starts = np.flatnonzero(np.r_[True, c.msd[1:] != c.msd[:-1]])
    mins = np.minimum.reduceat(c.d2, starts)
    counts = np.diff(np.r_[starts, len(c.msd)])
    is_min = c.d2 == np.repeat(mins, counts)
    masked = np.where(is_min, c.map, c.n_maps)
    out[c.msd[starts]] = np.minimum.reduceat(masked, starts)
    return out


def rank_within_map(map_idx: np.ndarray, d2: np.ndarray, msd_idx: np.ndarray) -> np.ndarray:
    """Rank of each (MSD, MAP) pair among the pairs of its MAP by distance (0 = nearest)."""
    order = np.lexsort((msd_idx, d2, map_idx))
    sorted_map = map_idx[order]
    starts = np.flatnonzero(np.r_[True, sorted_map[1:] != sorted_map[:-1]])
    counts = np.diff(np.r_[starts, len(order)])
    ranks = np.empty(len(order), dtype=np.intp)
    ranks[order] = np.arange(len(order)) - np.repeat(starts, counts)
    return ranks


def serve_nearest(c: Candidates, aspire: np.ndarray, n_max: int) -> np.ndarray:
    """Each MAP serves its N_max nearest aspirants; the rest stay unserved (−1)."""
    msd = np.flatnonzero(aspire >= 0)
    mp = aspire[msd]
    keep = keep_nearest(mp, _pair_d2(c, msd, mp), c.n_maps, n_max)
    assignment = np.full(c.n_msds, -1, dtype=np.intp)
    assignment[msd[keep]] = mp[keep]
    return assignment


@jit
def keep_nearest(site, d2, n_sites, n_max):
    """Which of the (point, site) pairs, listed by ascending point index, their sites keep:
    each site its n_max nearest by squared distance d2, ties to the lower point index.

    The capped nearest rule, written once: the matching's `serve_nearest` and the served
    MSDs a picture shows use it. Pairs are bucketed by site in list order; a full bucket
    keeps those nearer than its n_max-th smallest distance (a selection, not a sort) and,
    of those at it, the first listed.
    """
    keep = np.ones(site.shape[0], dtype=np.bool_)
    if n_max <= 0:
        keep[:] = False
        return keep
    start = np.zeros(n_sites + 1, dtype=np.int64)
    for p in range(site.shape[0]):
        start[site[p] + 1] += 1
    for s in range(n_sites):
        start[s + 1] += start[s]
    fill = start[:-1].copy()
    members = np.empty(site.shape[0], dtype=np.int64)
    for p in range(site.shape[0]):
        members[fill[site[p]]] = p
        fill[site[p]] += 1
    for s in range(n_sites):
        lo, hi = start[s], start[s + 1]
        if hi - lo > n_max:
            _keep_bucket(members[lo:hi], d2, n_max, keep)
    return keep


@jit
def _keep_bucket(members, d2, n_max, keep):
    """Unkeep all but the n_max nearest of one site's pairs (`members`, ascending)."""
    dist = d2[members]
    cut = np.partition(dist, n_max - 1)[n_max - 1]
    room = n_max  # what the bucket still serves: the nearer ones, then ties in order
    for k in range(dist.shape[0]):
        room -= dist[k] < cut
    for k in range(dist.shape[0]):  # members ascend by index: ties go to the lower ones
        if dist[k] > cut or (dist[k] == cut and room <= 0):
            keep[members[k]] = False
        elif dist[k] == cut:
            room -= 1


def _pair_d2(c: Candidates, msd: np.ndarray, mp: np.ndarray) -> np.ndarray:
    """Look up the candidate d² of given (MSD, MAP) pairs (they must be candidates)."""
    key_all = c.msd.astype(np.int64) * c.n_maps + c.map
    key = msd.astype(np.int64) * c.n_maps + mp
    return c.d2[np.searchsorted(key_all, key)]


def serve_capacitated(c: Candidates, n_max: int) -> np.ndarray:
    """Greedy nearest-first matching with capacity: the unique stable matching when
    both sides prefer shorter distances. Proposal rounds, vectorised per round."""
    assignment = np.full(c.n_msds, -1, dtype=np.intp)
    if len(c.msd) == 0:
        return assignment
    order = np.lexsort((c.map, c.d2, c.msd))  # per MSD: nearest first
    msd, mp, d2 = c.msd[order], c.map[order], c.d2[order]
    starts = np.flatnonzero(np.r_[True, msd[1:] != msd[:-1]])
    ends = np.r_[starts[1:], len(msd)]
    pointer = starts.copy()  # next candidate each MSD proposes to
    held = np.zeros(len(msd), dtype=bool)
    while True:
        active = (pointer < ends) & ~_holds_any(held, starts, ends)
        if not active.any():
            break
        held[pointer[active]] = True
        cand = np.flatnonzero(held)
        ranks = rank_within_map(mp[cand], d2[cand], msd[cand])
        rejected = cand[ranks >= n_max]
        held[rejected] = False
        pointer[active] += 1
    cand = np.flatnonzero(held)
    assignment[msd[cand]] = mp[cand]
    return assignment


def _holds_any(held: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Per MSD group: does it currently hold a tentative acceptance?"""
    csum = np.r_[0, np.cumsum(held)]
    return csum[ends] > csum[starts]


def assign(c: Candidates, params: Params) -> tuple[np.ndarray, np.ndarray, int]:
    """(assignment, n_users, served) from in-range candidates under the params' rule."""
    aspire = nearest_map(c)
    n_users = np.bincount(aspire[aspire >= 0], minlength=c.n_maps)
    if params.matching == "capacitated":
        assignment = serve_capacitated(c, params.n_max)
    else:
        assignment = serve_nearest(c, aspire, params.n_max)
    return assignment, n_users, int(np.count_nonzero(assignment >= 0))


def match(y: np.ndarray, q: np.ndarray, params: Params) -> tuple[np.ndarray, np.ndarray, int]:
    """Match MSDs at y (M×2) to MAPs at q (L×2): (assignment, n_users, served).

    `assignment[i]` is the MAP serving MSD i or −1; `n_users[j]` counts all MSDs
    aspiring to MAP j (may exceed N_max); `served` is the number of served MSDs.
    """
    y = np.asarray(y, dtype=float).reshape(-1, 2)
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    msd, mp = pairs_within(y, q, coverage_radius(params) * (1 + 1e-12) + 1e-12)
    return assign(candidates_in_range(y, q, msd, mp, coverage_radius_sq(params)), params)


class CoverageTracker(NearestTracker):
    """Incremental exact matching for the kernel: aspirations, user counts, candidates."""

    def __init__(self, params: Params, skin_m: float = 12.0) -> None:
        super().__init__(coverage_radius(params), skin_m, coverage_radius_sq(params))

    def n_users(self, y: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Aspirant count per MAP: the load term's N_u^j (kept by the tracker as it goes)."""
        self.update(y, q)
        return self.counts.copy()

    def candidates(self, y: np.ndarray, q: np.ndarray) -> Candidates:
        """In-range candidates for the current positions (for coverage and assignment)."""
        self.update(y, q)
        pt, site = self.pairs(y, q)
        return candidates_in_range(y, q, pt, site, self.radius_sq)
