"""The paper's comparison placements (method.md §12): p-median and circle packing.

Pure functions over numpy arrays of planar positions in metres (shape (n, 2)):

- `p_median` places L MAPs to minimise Σ_i min_j ‖y_i − q_j‖ (the p-median objective,
  `p_median_cost`) by k-medians: k-means++ seeds, then alternating nearest-centre
  assignment and a Weiszfeld step towards each cluster's geometric median, best of
  several restarts. A heuristic: `p_median_milp` is its exact check on small instances.
- `enclosing_circle` is the exact minimal circle enclosing the MSDs (Welzl).
- `circle_packing` places L MAPs on a hexagonal lattice inside that circle, with the
  largest spacing for which L non-overlapping equal circles fit.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.spatial import cKDTree

from cosim.swarm.clustering import kmeans_pp

# --------------------------------------------------------------------------- p-median


def _distances_m(y_m: np.ndarray, q_m: np.ndarray) -> np.ndarray:
    """(n, L) Euclidean distances between points and centres [m]."""
    return np.hypot(y_m[:, 0, None] - q_m[None, :, 0], y_m[:, 1, None] - q_m[None, :, 1])


def p_median_cost(y: np.ndarray, q: np.ndarray) -> float:
    """The p-median objective Σ_i min_j ‖y_i − q_j‖ [m] of centres `q` (L, 2) for `y` (n, 2)."""
    y = np.asarray(y, dtype=np.float64).reshape(-1, 2)
    q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
    if len(y) == 0:
        return 0.0
    return float(_distances_m(y, q).min(axis=1).sum())


def _weiszfeld_step(y_m: np.ndarray, label: np.ndarray, q_m: np.ndarray) -> np.ndarray:
    """One Weiszfeld step of every cluster's centre towards its geometric median.

    Uses the Vardi–Zhang form so a centre sitting on a data point is handled exactly
    rather than by clipping the distance: with η points coinciding with the centre q,
    T̃ the Weiszfeld average over the others and R = Σ_{others} (y_i − q)/‖y_i − q‖,
    q ← (1 − γ)·T̃ + γ·q with γ = min(1, η/‖R‖). η = 0 gives the plain step; a centre
    on a point that is the cluster's median (‖R‖ ≤ η) stays. An empty cluster keeps
    its centre (the caller reseats it). Each step never increases a cluster's cost.
    """
    L = q_m.shape[0]
    diff = y_m - q_m[label]
    d = np.hypot(diff[:, 0], diff[:, 1])
    scale = max(1.0, float(np.abs(y_m).max(initial=0.0)))
    coincide = d <= 1e-12 * scale
    w = np.where(coincide, 0.0, 1.0 / np.where(coincide, 1.0, d))
    den = np.bincount(label, weights=w, minlength=L)
    eta = np.bincount(label, weights=coincide.astype(np.float64), minlength=L)
    tx = np.bincount(label, weights=w * y_m[:, 0], minlength=L)
    ty = np.bincount(label, weights=w * y_m[:, 1], minlength=L)
    rx = np.bincount(label, weights=w * diff[:, 0], minlength=L)
    ry = np.bincount(label, weights=w * diff[:, 1], minlength=L)
    out = q_m.copy()
    has = den > 0  # some point of the cluster away from its centre
    t = np.stack([tx[has] / den[has], ty[has] / den[has]], axis=1)
    r = np.hypot(rx[has], ry[has])
    gamma = np.where(r > 0, np.minimum(1.0, eta[has] / np.where(r > 0, r, 1.0)), 1.0)
    out[has] = (1.0 - gamma)[:, None] * t + gamma[:, None] * q_m[has]
    return out


def _nearest(y_m: np.ndarray, q_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(distance to the nearest centre [m], its index) of every point, by a KD-tree over
    the centres: O(n log L), where the dense n × L matrix was the k-medians' cost."""
    return cKDTree(q_m).query(y_m)


def _k_medians(y_m: np.ndarray, q_m: np.ndarray, iters: int) -> tuple[np.ndarray, float]:
    """Alternate nearest-centre assignment and one Weiszfeld step from centres `q_m`.

    An empty cluster is reseated on the point farthest from its centre (it can only
    lower the cost). Stops early when the cost no longer falls by a relative 1e-12.
    One nearest-centre search per round gives both the assignment and the cost of the
    centres. Returns the best centres seen and their cost.
    """
    q_m = q_m.copy()
    d_own, label = _nearest(y_m, q_m)
    best_q, best_cost = q_m.copy(), float(d_own.sum())
    for _ in range(iters):
        counts = np.bincount(label, minlength=len(q_m))
        if (counts == 0).any():
            for j in np.flatnonzero(counts == 0):
                far = int(np.argmax(d_own))
                q_m[j] = y_m[far]
                d_own[far] = 0.0
            d_own, label = _nearest(y_m, q_m)
        q_m = _weiszfeld_step(y_m, label, q_m)
        d_own, label = _nearest(y_m, q_m)
        cost = float(d_own.sum())
        improved = cost < best_cost * (1.0 - 1e-12)
        if cost < best_cost:
            best_q, best_cost = q_m.copy(), cost
        if not improved:
            break
    return best_q, best_cost


def p_median(
    y: np.ndarray, L: int, rng: np.random.Generator, restarts: int = 8, iters: int = 100
) -> np.ndarray:
    """L MAP positions (L, 2) [m] minimising Σ_i min_j ‖y_i − q_j‖ over MSDs `y` (n, 2).

    Heuristic k-medians (method.md §12): each restart seeds by k-means++
    (`clustering.kmeans_pp`) and runs up to `iters` rounds of nearest-centre
    assignment plus a Weiszfeld step of each cluster's geometric median; the restart
    with the lowest `p_median_cost` wins. The centres are continuous (anywhere in
    the plane), so the result can beat the discrete optimum of `p_median_milp`.
    With L ≥ n every point gets its own centre (cost 0; extra centres repeat points).
    """
    y_m = np.asarray(y, dtype=np.float64).reshape(-1, 2)
    if L < 1 or len(y_m) == 0:
        raise ValueError(f"p_median needs L ≥ 1 and at least one point (L={L}, n={len(y_m)})")
    if len(y_m) <= L:
        return y_m[np.arange(L) % len(y_m)].copy()
    best_q, best_cost = None, np.inf
    for _ in range(max(1, restarts)):
        q, cost = _k_medians(y_m, kmeans_pp(y_m, L, rng), iters)
        if cost < best_cost:
            best_q, best_cost = q, cost
    return best_q


def p_median_milp(y: np.ndarray, candidates: np.ndarray, L: int) -> tuple[np.ndarray, float]:
    """Exact discrete p-median: the L of `candidates` (m, 2) that minimise the cost [m].

    The textbook MILP, solved by `scipy.optimize.milp` (HiGHS): open_j ∈ {0, 1},
    assign_ij ∈ [0, 1]; Σ_j assign_ij = 1 for every point, assign_ij ≤ open_j,
    Σ_j open_j = L; minimise Σ_ij ‖y_i − c_j‖·assign_ij. With the open set fixed the
    best assignment is integral (nearest open candidate), so relaxing assign_ij is
    exact. It has n·m + m variables and n·m + n + 1 rows: meant as a check on small
    instances (about ≤ 60 points × 40 candidates solve in well under a second), not
    for the paper's populations. Returns the chosen candidates (L, 2), in candidate
    order, and their cost recomputed by `p_median_cost`.
    """
    y_m = np.asarray(y, dtype=np.float64).reshape(-1, 2)
    c_m = np.asarray(candidates, dtype=np.float64).reshape(-1, 2)
    n, m = len(y_m), len(c_m)
    if not 1 <= L <= m or n == 0:
        raise ValueError(f"p_median_milp needs 1 ≤ L ≤ #candidates and points (L={L}, m={m})")
    d = _distances_m(y_m, c_m)  # (n, m); assign_ij is variable m + i*m + j
    cost = np.concatenate([np.zeros(m), d.ravel()])
    nv = m + n * m
    ij = np.arange(n * m)
    rows_sum = sparse.csr_array(
        (np.ones(n * m), (ij // m, m + ij)), shape=(n, nv)
    )  # Σ_j assign_ij = 1
    rows_open = sparse.csr_array((np.ones(m), (np.zeros(m, int), np.arange(m))), shape=(1, nv))
    rows_link = sparse.csr_array(
        (
            np.concatenate([np.ones(n * m), -np.ones(n * m)]),
            (np.concatenate([ij, ij]), np.concatenate([m + ij, ij % m])),
        ),
        shape=(n * m, nv),
    )  # assign_ij − open_j ≤ 0
    constraints = [
        LinearConstraint(rows_sum, 1.0, 1.0),
        LinearConstraint(rows_open, L, L),
        LinearConstraint(rows_link, -np.inf, 0.0),
    ]
    integrality = np.concatenate([np.ones(m), np.zeros(n * m)])
    res = milp(cost, constraints=constraints, integrality=integrality, bounds=Bounds(0.0, 1.0))
    if res.x is None:
        raise RuntimeError(f"p_median_milp: solver failed ({res.message})")
    chosen = np.flatnonzero(res.x[:m] > 0.5)
    q = c_m[chosen]
    return q, p_median_cost(y_m, q)


# -------------------------------------------------------------------- enclosing circle


def _circle_two(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """The circle with segment ab as its diameter."""
    c = 0.5 * (a + b)
    return c, 0.5 * float(np.hypot(*(a - b)))


def _circle_three(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, float]:
    """The circumcircle of abc; for (nearly) collinear points the circle on the farthest pair.

    In Welzl's algorithm the three boundary points of a needed circle are never
    collinear in exact arithmetic (that circle would exceed the set's diameter), so the
    fallback only absorbs rounding; the final containment pass covers the rest.
    """
    b0, c0 = b - a, c - a
    det = 2.0 * (b0[0] * c0[1] - b0[1] * c0[0])
    bb, cc = b0 @ b0, c0 @ c0
    if abs(det) <= 1e-14 * max(bb, cc, np.finfo(float).tiny):
        pairs = [(a, b), (a, c), (b, c)]
        return max((_circle_two(p, q) for p, q in pairs), key=lambda cr: cr[1])
    ux = (c0[1] * bb - b0[1] * cc) / det
    uy = (b0[0] * cc - c0[0] * bb) / det
    return a + np.array([ux, uy]), float(np.hypot(ux, uy))


def enclosing_circle(points: np.ndarray) -> tuple[np.ndarray, float]:
    """The minimal circle enclosing `points` (n, 2): its centre (2,) and radius [m].

    Welzl's randomised incremental algorithm in its iterative three-loop form, on a
    shuffle with a fixed seed (deterministic output, expected O(n) distance checks).
    Each loop finds its next violating point with one vectorised scan — the circle
    only changes at a violation, so this is the sequential algorithm exactly.
    A point counts as inside within 1e-12 of the set's extent (rounding); a final
    pass raises the radius to the farthest point, so every point is inside to
    float precision. Duplicates and collinear sets need no special case (collinear:
    the circle on the two extreme points). One point: radius 0.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(p) == 0:
        raise ValueError("enclosing_circle of no points")
    p = p[np.random.default_rng(0x5EED).permutation(len(p))]
    tol = 1e-12 * max(1.0, float(np.ptp(p, axis=0).max()))

    def first_outside(c: np.ndarray, r: float, upto: int, start: int = 0) -> int:
        d = np.hypot(p[start:upto, 0] - c[0], p[start:upto, 1] - c[1])
        out = np.flatnonzero(d > r + tol)
        return start + int(out[0]) if len(out) else -1

    c, r = p[0].copy(), 0.0
    i = first_outside(c, r, len(p), 1)
    while i >= 0:
        c, r = p[i].copy(), 0.0
        j = first_outside(c, r, i)
        while j >= 0:
            c, r = _circle_two(p[i], p[j])
            k = first_outside(c, r, j)
            while k >= 0:
                c, r = _circle_three(p[i], p[j], p[k])
                k = first_outside(c, r, j, k + 1)
            j = first_outside(c, r, i, j + 1)
        i = first_outside(c, r, len(p), i + 1)
    r = max(r, float(np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]).max()))
    return c, r


# ---------------------------------------------------------------------- circle packing

#: the unit hexagonal lattice's basis: points a·E1 + b·E2 for integers a, b
HEX_E1 = np.array([1.0, 0.0])
HEX_E2 = np.array([0.5, np.sqrt(3.0) / 2.0])


def hex_lattice(L: int) -> np.ndarray:
    """The L points of the unit-spacing hexagonal lattice nearest the origin (L, 2).

    Sorted by distance, ties (points of one hexagonal shell) by angle from +x in
    [0, 2π), then by a lattice index, so the choice is deterministic. The origin is a
    lattice point.
    """
    k = 1
    while 3 * k * (k + 1) + 1 < 4 * L:  # the hexagon of radius k holds 3k(k+1)+1 points
        k += 1
    a, b = np.meshgrid(np.arange(-2 * k, 2 * k + 1), np.arange(-2 * k, 2 * k + 1))
    a, b = a.ravel(), b.ravel()
    pts = a[:, None] * HEX_E1 + b[:, None] * HEX_E2
    rho = np.round(np.hypot(pts[:, 0], pts[:, 1]), 12)
    ang = np.round(np.mod(np.arctan2(pts[:, 1], pts[:, 0]), 2 * np.pi), 12)
    order = np.lexsort((b, a, ang, rho))
    return pts[order[:L]]


def circle_packing(y: np.ndarray, L: int, r_m: float = 0.0) -> tuple[np.ndarray, float]:
    """L MAP positions (L, 2) [m] on a hexagonal lattice in the MSDs' enclosing circle.

    The paper's "L circles tightly packed inside a circular region covering the MSDs"
    (method.md §12): the region is the minimal circle enclosing `y` (`enclosing_circle`,
    centre c, radius R), enlarged by the margin `r_m` [m] (default 0). The lattice has
    a point at c and spacing s; its L points nearest c are the MAPs, each the centre
    of a circle of radius s/2 (circles touch, never overlap).

    Containment rule: every such circle lies inside the region, i.e. a centre is at
    most R + r_m − s/2 from c. A lattice point at unit-lattice norm ρ meets it iff
    s ≤ (R + r_m)/(ρ + 1/2), so the largest spacing that fits L centres is exact, no
    bisection needed: s = (R + r_m)/(ρ_L + 1/2) with ρ_L the L-th smallest norm. At s
    the L-th point's circle touches the region's boundary; any larger s leaves fewer
    than L lattice points inside. Returns (positions, s [m]). All MSDs at one point
    (R + r_m = 0) give s = 0 and every MAP there.
    """
    if L < 1:
        raise ValueError(f"circle_packing needs L ≥ 1 (L={L})")
    c, R = enclosing_circle(y)
    region_m = R + float(r_m)
    if region_m < 0:
        raise ValueError(f"circle_packing: negative region radius {region_m}")
    unit = hex_lattice(L)
    rho_L = float(np.hypot(*unit[-1]))
    spacing_m = region_m / (rho_L + 0.5)
    return c + spacing_m * unit, spacing_m
