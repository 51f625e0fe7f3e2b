"""The method.md §12 baselines against independent oracles.

Enclosing circle: closed-form cases and a brute force over all 2- and 3-point circles.
p-median: the heuristic against the exact MILP (candidates = the points), and the MILP
on a hand case. Circle packing: spacing, containment, lattice shape, and that no
larger spacing fits L lattice points (counted here from a separately built lattice).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from cosim.swarm.baselines import (
    circle_packing,
    enclosing_circle,
    p_median,
    p_median_cost,
    p_median_milp,
)

# ------------------------------------------------------------------ enclosing circle


def assert_contains(points, c, r, tol=1e-9):
    d = np.hypot(points[:, 0] - c[0], points[:, 1] - c[1])
    assert (d <= r + tol).all(), float((d - r).max())


def brute_force_circle(p):
    """Smallest among all circles on 2 points (diameter) or 3 points (circumcircle)
    that contain every point: the minimal enclosing circle is one of them."""
    cands = [
        ((p[i] + p[j]) / 2, np.hypot(*(p[i] - p[j])) / 2)
        for i, j in itertools.combinations(range(len(p)), 2)
    ]
    for i, j, k in itertools.combinations(range(len(p)), 3):
        a, b, c = p[i], p[j], p[k]
        # solve 2(b−a)·x = |b|²−|a|², 2(c−a)·x = |c|²−|a|²
        A = 2 * np.array([b - a, c - a])
        if abs(np.linalg.det(A)) < 1e-9:
            continue
        x = np.linalg.solve(A, [b @ b - a @ a, c @ c - a @ a])
        cands.append((x, np.hypot(*(a - x))))
    best = np.inf
    for x, r in cands:
        if (np.hypot(p[:, 0] - x[0], p[:, 1] - x[1]) <= r + 1e-9).all():
            best = min(best, r)
    return best


def test_one_point_and_duplicates():
    c, r = enclosing_circle(np.array([[3.0, -2.0]]))
    assert r == 0.0 and np.allclose(c, [3.0, -2.0])
    c, r = enclosing_circle(np.array([[1.0, 1.0]] * 7))
    assert r == 0.0 and np.allclose(c, [1.0, 1.0])
    p = np.array([[0.0, 0.0], [0.0, 0.0], [4.0, 0.0], [4.0, 0.0], [4.0, 0.0]])
    c, r = enclosing_circle(p)
    assert np.allclose(c, [2.0, 0.0]) and r == pytest.approx(2.0)


def test_acute_triangle_gives_its_circumcircle():
    p = np.array([[0.0, 0.0], [4.0, 0.0], [1.5, 3.0]])
    c, r = enclosing_circle(p)
    # circumcentre: equidistant from all three
    d = np.hypot(*(p - c).T)
    assert np.allclose(d, r, atol=1e-12)
    # by hand: x = 2 (on the perpendicular bisector of the base); |c| = |c − (1.5, 3)|
    # gives 4 + y² = 0.25 + (3 − y)², so y = 5.25 / 6
    yc = 5.25 / 6
    assert np.allclose(c, [2.0, yc])


def test_obtuse_triangle_gives_the_longest_side():
    p = np.array([[0.0, 0.0], [10.0, 0.0], [4.0, 1.0]])
    c, r = enclosing_circle(p)
    assert np.allclose(c, [5.0, 0.0]) and r == pytest.approx(5.0)


def test_collinear_points_give_the_extremes():
    t = np.array([0.3, -2.0, 5.0, 1.0, 4.9, -2.0, 0.0])
    p = np.stack([1.0 + 3 * t, 2.0 - 4 * t], axis=1)  # on a line, direction (3, −4)/5
    c, r = enclosing_circle(p)
    assert r == pytest.approx(5 * 7 / 2)
    assert np.allclose(c, [1.0 + 3 * 1.5, 2.0 - 4 * 1.5])
    assert_contains(p, c, r)


@pytest.mark.parametrize("k", [3, 4, 5, 7, 12, 40])
def test_regular_polygon_gives_its_circumcircle(k):
    ang = 0.1 + 2 * np.pi * np.arange(k) / k
    p = np.stack([-7 + 2.5 * np.cos(ang), 11 + 2.5 * np.sin(ang)], axis=1)
    p = np.concatenate([p, [[-7, 11], [-6.0, 11.5]]])  # interior points change nothing
    c, r = enclosing_circle(p)
    assert np.allclose(c, [-7, 11], atol=1e-9) and r == pytest.approx(2.5, abs=1e-9)


@pytest.mark.parametrize("seed", range(30))
def test_random_sets_match_the_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 13))
    p = rng.normal(size=(n, 2)) * rng.uniform(0.5, 50)
    if seed % 3 == 0:
        p = np.round(p)  # lattice points: duplicates, collinear and cocircular triples
    c, r = enclosing_circle(p)
    assert_contains(p, c, r, tol=1e-9 * max(1, r))
    assert r == pytest.approx(brute_force_circle(p), rel=1e-9, abs=1e-9)


def test_large_set_is_contained_and_deterministic():
    rng = np.random.default_rng(5)
    p = rng.uniform(-300, 300, size=(20000, 2))
    c, r = enclosing_circle(p)
    assert_contains(p, c, r, tol=0.0)
    c2, r2 = enclosing_circle(p)
    assert np.array_equal(c, c2) and r == r2
    # at least two points on the boundary (a minimal circle is pinned)
    d = np.hypot(*(p - c).T)
    assert (d >= r - 1e-9).sum() >= 2


# ------------------------------------------------------------------------- p-median

#: heuristic cost ≤ MILP cost × (1 + GAP). Measured heuristic/MILP ratios: clustered
#: instances below 0.980–0.992 (default 8 restarts); uniform instances (40 seeds, n 20–60,
#: L 2–10) at most 1.064 with 8 restarts, 1.021 with 32 — k-medians' local minima
GAP = 0.05


def test_p_median_cost_by_hand():
    y = np.array([[0.0, 0.0], [3.0, 4.0], [10.0, 0.0]])
    q = np.array([[0.0, 0.0], [10.0, 1.0]])
    assert p_median_cost(y, q) == pytest.approx(0 + 5 + 1)


def test_milp_two_far_clusters():
    y = np.array([[0, 0], [1, 0], [0, 1], [100, 100], [101, 100], [100, 99.0]])
    q, cost = p_median_milp(y, y, 2)
    assert len(q) == 2
    assert {tuple(x) for x in q} == {(0.0, 0.0), (100.0, 100.0)}
    assert cost == pytest.approx(4.0)


def test_milp_is_the_optimum_over_candidates():
    """On a tiny instance the MILP equals enumeration over all L-subsets."""
    rng = np.random.default_rng(11)
    y = rng.uniform(0, 100, size=(14, 2))
    cand = rng.uniform(0, 100, size=(9, 2))
    best = min(p_median_cost(y, cand[list(s)]) for s in itertools.combinations(range(9), 3))
    _, cost = p_median_milp(y, cand, 3)
    assert cost == pytest.approx(best, rel=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_heuristic_is_near_the_milp(seed):
    rng = np.random.default_rng(100 + seed)
    n, L = 40, int(rng.integers(2, 7))
    centres = rng.uniform(0, 500, size=(L + 1, 2))
    y = centres[rng.integers(L + 1, size=n)] + rng.normal(scale=40, size=(n, 2))
    _, opt = p_median_milp(y, y, L)  # discrete optimum ≥ the continuous one
    q = p_median(y, L, np.random.default_rng(seed))
    assert q.shape == (L, 2)
    assert p_median_cost(y, q) <= opt * (1 + GAP)


@pytest.mark.parametrize("seed", range(0, 40, 4))
def test_heuristic_is_near_the_milp_on_uniform_points(seed):
    rng = np.random.default_rng(seed)
    n, L = int(rng.integers(20, 61)), int(rng.integers(2, 11))
    y = rng.uniform(0, 300, size=(n, 2))
    _, opt = p_median_milp(y, y, L)
    q = p_median(y, L, np.random.default_rng(seed), restarts=32)
    assert p_median_cost(y, q) <= opt * (1 + GAP)


def test_heuristic_is_deterministic_and_handles_coincident_points():
    y = np.array([[0.0, 0.0]] * 5 + [[10.0, 0.0]] * 5 + [[0.0, 10.0]])
    q1 = p_median(y, 2, np.random.default_rng(3))
    q2 = p_median(y, 2, np.random.default_rng(3))
    assert np.array_equal(q1, q2) and np.isfinite(q1).all()
    # optimum: one centre on each 5-stack; the lone point costs 10
    assert p_median_cost(y, q1) == pytest.approx(10.0)
    q = p_median(y, 12, np.random.default_rng(0))
    assert q.shape == (12, 2) and p_median_cost(y, q) == 0.0


# -------------------------------------------------------------------- circle packing


def lattice_norms(spacing, reach):
    """Sorted distances from the origin of the hexagonal lattice points (one at the
    origin, spacing `spacing`) up to `reach`, built from basis (1, 0), (1/2, √3/2)."""
    k = int(np.ceil(2 * reach / spacing)) + 2
    i, j = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1))
    r = np.hypot(spacing * (i + 0.5 * j), spacing * (np.sqrt(3) / 2 * j)).ravel()
    return np.sort(r[r <= reach])


def lattice_count(spacing, radius):
    """Lattice points whose radius-spacing/2 circle lies inside the radius-`radius` one."""
    lim = radius - spacing / 2
    return 0 if lim < 0 else len(lattice_norms(spacing, lim + 1e-12 * radius))


@pytest.mark.parametrize("L", [1, 2, 3, 7, 10, 19, 20, 40, 100, 140])
def test_circle_packing(L):
    rng = np.random.default_rng(L)
    y = rng.uniform(-400, 400, size=(300, 2))
    c, R = enclosing_circle(y)
    q, s = circle_packing(y, L, 0.0)
    assert q.shape == (L, 2) and s > 0
    # pairwise at least the spacing apart
    d = np.hypot(q[:, None, 0] - q[None, :, 0], q[:, None, 1] - q[None, :, 1])
    np.fill_diagonal(d, np.inf)
    assert d.min() >= s - 1e-9
    # containment rule: every radius-s/2 circle inside the enclosing circle
    rad = np.hypot(*(q - c).T)
    assert (rad <= R - s / 2 + 1e-9).all()
    # hexagonal: every nearest-neighbour distance is the spacing, one centre at c
    if L > 1:
        assert np.allclose(d.min(axis=1), s, rtol=1e-12)
    assert np.hypot(*(q[0] - c)) < 1e-9
    # the L nearest lattice points: any lattice point nearer c than the farthest chosen
    assert lattice_count(s, R) >= L
    assert np.allclose(np.sort(rad), lattice_norms(s, R)[:L], atol=1e-9)
    # optimality: a larger spacing leaves fewer than L lattice points inside
    assert lattice_count(s * (1 + 1e-9), R) < L


def test_circle_packing_margin_and_one_point():
    y = np.array([[0.0, 0.0], [10.0, 0.0]])
    q, s = circle_packing(y, 1, 0.0)
    assert np.allclose(q, [[5.0, 0.0]]) and s == pytest.approx(10.0)  # one circle fills it
    q, s = circle_packing(y, 7, 3.0)  # centre + first shell: s·(1 + 1/2) = 8
    assert s == pytest.approx(8 / 1.5)
    q, s = circle_packing(np.array([[2.0, 2.0]]), 3)
    assert s == 0.0 and np.allclose(q, 2.0)
