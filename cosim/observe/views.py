"""What a picture of one sample shows: the MAP links and which MSDs are served.

Shared by the figures and the rerun recording (and the tlog replay's links).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from cosim.core.params import Params
from cosim.core.types import Snapshot
from cosim.swarm.grid import neighbor_pairs, sq_norm
from cosim.swarm.law import dense_adjacency, pair_strength
from cosim.swarm.matching import coverage_radius
from cosim.swarm.metrics import DENSE_EIG_MAX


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
        if len(over) == 0:
            return served
        d2 = np.zeros(len(y))  # needed only for the aspirants of overloaded MAPs
        is_over = np.zeros(len(q) + 1, dtype=bool)
        is_over[over] = True
        near = np.flatnonzero(is_over[j])  # j = −1 reads the last (False) entry
        diff = y[near] - q[j[near]]
        d2[near] = diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1]
    else:
        radius = coverage_radius(params)
        j, d2 = nearest_site(y, q)
        served = d2 < radius * radius
        if len(over) == 0:
            return served
    # an overloaded MAP serves only its N_max nearest aspirants
    is_over = np.zeros(len(q), dtype=bool)
    is_over[over] = True
    msd = np.flatnonzero(served & is_over[j])
    order = np.lexsort((msd, d2[msd], j[msd]))
    jm = j[msd][order]
    starts = np.flatnonzero(np.r_[True, jm[1:] != jm[:-1]])
    rank = np.arange(len(jm)) - np.repeat(starts, np.diff(np.r_[starts, len(jm)]))
    served[msd[order][rank >= params.n_max]] = False
    return served
