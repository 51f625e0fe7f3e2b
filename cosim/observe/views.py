"""What a picture of one sample shows: the MAP links and which MSDs are served.

Shared by the figures and the rerun recording (and the tlog replay's links). The served
rule is the matching's own (`cosim.swarm.matching.keep_nearest`), fed from one nearest-MAP
scan or the matching tracker's answers instead of the candidate pairs.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from cosim.core.params import Params
from cosim.core.types import Snapshot
from cosim.swarm.grid import neighbor_pairs, sq_norm
from cosim.swarm.law import dense_adjacency, pair_strength
from cosim.swarm.matching import coverage_radius, keep_nearest
from cosim.swarm.metrics import DENSE_EIG_MAX

#: MSDs a recording draws at most (a fixed 1-in-k subset; the metrics count them all)
MSD_DISPLAY_MAX = 20_000
#: held centres this close to the true ones [m] are the truth (the wire's float32
#: rounding of a ground broadcast is ~1e-6 m): not drawn again over it
HELD_SAME_M = 1e-3


def link_pairs(
    q: np.ndarray, alive: np.ndarray, params: Params
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def held_centers(
    held: np.ndarray, alive: np.ndarray, truth: np.ndarray, same_m: float = HELD_SAME_M
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n×2 positions, cluster label, MAP id) of the centres the alive MAPs hold.

    `held` is (L, k, 2) with NaN where a MAP holds none; those and the failed MAPs are
    left out. If every centre left lies within `same_m` of the true one of its label
    (the ground station's centres, as the MAPs heard them), none is returned: L crosses
    stacked under each true centre would say nothing it does not, at L·k strokes a
    sample. Otherwise all are (also those on the truth: the spread is the point).
    """
    keep = alive[:, None] & np.isfinite(held).all(axis=2)  # (L, k)
    maps, label = np.nonzero(keep)
    xy = held[maps, label]
    truth = np.asarray(truth, dtype=float)
    if truth.shape == held.shape[1:]:
        off = xy - truth[label]
        if np.all(off[:, 0] * off[:, 0] + off[:, 1] * off[:, 1] <= same_m * same_m):
            maps, label, xy = maps[:0], label[:0], xy[:0]
    return xy, label, maps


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


def cap_served(
    served: np.ndarray,
    site: np.ndarray,
    y: np.ndarray,
    q: np.ndarray,
    is_over: np.ndarray,
    n_max: int,
) -> None:
    """Unserve, at each overloaded site, all but its n_max nearest served points (squared
    distance as `nearest_site` computes it; ties: lower index), in place: the matching's
    capped nearest rule (`keep_nearest`) on the served points of those sites."""
    at_over = np.flatnonzero(served & is_over[site])
    diff = y[at_over] - q[site[at_over]]
    d2 = diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1]
    keep = keep_nearest(site[at_over], d2, len(q), n_max)
    served[at_over[~keep]] = False
