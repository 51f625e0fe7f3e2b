"""What a picture of one sample shows: the MAP links and which MSDs are served.

Shared by the figures and the rerun recording (and the tlog replay's links).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from cosim.core.jit import jit
from cosim.core.params import Params
from cosim.core.types import Snapshot
from cosim.swarm.grid import neighbor_pairs, sq_norm
from cosim.swarm.law import dense_adjacency, pair_strength
from cosim.swarm.matching import coverage_radius
from cosim.swarm.metrics import DENSE_EIG_MAX

#: MSDs a recording draws at most (a fixed 1-in-k subset; the metrics count them all)
MSD_DISPLAY_MAX = 20_000


def link_pairs(q: np.ndarray, alive: np.ndarray, params: Params):
    """Undirected pairs (i < j) of alive MAPs with a_ij > 0 and their strengths."""
    idx = np.flatnonzero(alive)
    if len(idx) < 2:
        empty = np.empty(0, dtype=np.intp)
        return empty, empty, np.empty(0)
    if len(idx) <= DENSE_EIG_MAX:  # the metrics' own adjacency: one compiled pass
        A = dense_adjacency(np.ascontiguousarray(q[idx], dtype=np.float64), params.law_record)
        i, j = np.nonzero(np.triu(A, 1))  # row-major: sorted by (i, j)
        return idx[i], idx[j], A[i, j]
    i, j = neighbor_pairs(q[idx], params.r, sort=False)
    keep = i < j
    i, j = idx[i[keep]], idx[j[keep]]
    a = pair_strength(np.sqrt(sq_norm(q[j] - q[i])), params)
    pos = a > 0
    order = np.lexsort((j[pos], i[pos]))
    return i[pos][order], j[pos][order], a[pos][order]


BRUTE_MAX_SITES = 256  # up to this many alive MAPs one M×L product beats a KD-tree
BRUTE_ROWS = 8192  # MSDs per block of that product (bounded temporaries)


def nearest_site(y: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index of the nearest row of q, exact squared distance to it) for each row of y.

    argmin_j ‖y − q_j‖² = argmin_j (‖q_j‖² − 2 y·q_j): one matrix product per block.
    """
    if len(q) > BRUTE_MAX_SITES:
        d, j = cKDTree(q).query(y)
        return j, d * d
    qq = q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1]
    m2q = -2.0 * q.T
    j = np.empty(len(y), dtype=np.intp)
    for start in range(0, len(y), BRUTE_ROWS):
        g = y[start : start + BRUTE_ROWS] @ m2q
        g += qq
        j[start : start + BRUTE_ROWS] = g.argmin(axis=1)
    diff = y - q[j]
    return j, diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1]


def served_mask(snap: Snapshot, params: Params) -> np.ndarray:
    """Which MSDs are served: the nearest rule by one nearest-MAP scan, else the assignment."""
    y = snap.world.y
    if params.matching != "nearest":
        return snap.assignment(params) >= 0
    q = snap.world.q[snap.alive_idx]
    if len(q) == 0:
        return np.zeros(len(y), dtype=bool)
    over = np.flatnonzero(snap.n_users > params.n_max)
    aspirations = getattr(snap, "aspirations", None)
    if aspirations is not None:  # the matching tracker's exact answer: no scan at all
        j = aspirations()
        served = j >= 0
    else:
        radius = coverage_radius(params)
        j, d2 = nearest_site(y, q)
        served = d2 < radius * radius
    if len(over) == 0:
        return served
    # an overloaded MAP serves only its N_max nearest aspirants
    is_over = np.zeros(len(q), dtype=bool)
    is_over[over] = True
    y = np.ascontiguousarray(y, dtype=np.float64)
    q = np.ascontiguousarray(q, dtype=np.float64)
    cap_served(served, np.asarray(j, dtype=np.int64), y, q, is_over, int(params.n_max))
    return served


@jit
def cap_served(served, j, y, q, is_over, n_max):
    """Unserve, at each overloaded site, all but its n_max nearest served points (squared
    distance as `nearest_site` computes it; ties: lower index). Points are bucketed by
    site in index order; a full bucket keeps those nearer than its n_max-th smallest
    distance (a selection, not a sort) and, of those at it, the lowest indices."""
    n_sites = is_over.shape[0]
    count = np.zeros(n_sites + 1, dtype=np.int64)
    for m in range(j.shape[0]):
        if served[m] and is_over[j[m]]:
            count[j[m] + 1] += 1
    for s in range(n_sites):
        count[s + 1] += count[s]
    fill = count[:-1].copy()
    members = np.empty(count[-1], dtype=np.int64)
    for m in range(j.shape[0]):
        if served[m] and is_over[j[m]]:
            members[fill[j[m]]] = m
            fill[j[m]] += 1
    d2 = np.empty(count[-1])
    for s in range(n_sites):
        lo, hi = count[s], count[s + 1]
        if hi - lo <= n_max:
            continue
        for k in range(lo, hi):
            dx, dy = y[members[k], 0] - q[s, 0], y[members[k], 1] - q[s, 1]
            d2[k] = dx * dx + dy * dy
        cut = np.partition(d2[lo:hi], n_max - 1)[n_max - 1]
        room = n_max  # what the bucket still serves: the nearer ones, then ties in order
        for k in range(lo, hi):
            room -= d2[k] < cut
        for k in range(lo, hi):  # members ascend by index: ties go to the lower ones
            if d2[k] > cut or (d2[k] == cut and room <= 0):
                served[members[k]] = False
            elif d2[k] == cut:
                room -= 1


@jit
def _row_starts(keys, n):
    """CSR row pointers of sorted link keys sender · n + receiver: row s is
    keys[starts[s]:starts[s + 1]]."""
    starts = np.zeros(n + 1, dtype=np.int64)
    for k in range(keys.shape[0]):
        starts[keys[k] // n + 1] += 1
    for s in range(n):
        starts[s + 1] += starts[s]
    return starts


@jit
def _count_at(keys, starts, values, i, j, n):
    """values of link (i, j) in the sorted keys (row i scanned: a MAP's few links), 0 if
    it carried nothing."""
    key = i * n + j
    for k in range(starts[i], starts[i + 1]):
        if keys[k] >= key:
            return values[k] if keys[k] == key else 0
    return 0


@jit
def window_ratio(keys, sent, delivered, k0, s0, d0, i, j, n):
    """Per pair (i, j): delivered / sent over both directions between two cumulative
    sparse counts (now: keys, sent, delivered; then: k0, s0, d0); NaN where none sent."""
    r1, r0 = _row_starts(keys, n), _row_starts(k0, n)
    out = np.empty(i.shape[0])
    for p in range(i.shape[0]):
        a, b = i[p], j[p]
        ns = _count_at(keys, r1, sent, a, b, n) - _count_at(k0, r0, s0, a, b, n)
        ns += _count_at(keys, r1, sent, b, a, n) - _count_at(k0, r0, s0, b, a, n)
        nd = _count_at(keys, r1, delivered, a, b, n) - _count_at(k0, r0, d0, a, b, n)
        nd += _count_at(keys, r1, delivered, b, a, n) - _count_at(k0, r0, d0, b, a, n)
        out[p] = nd / ns if ns > 0 else np.nan
    return out
