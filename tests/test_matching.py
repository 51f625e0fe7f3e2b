"""MSD–MAP matching (method.md §3) against hand examples and a numpy distance-matrix oracle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cosim.core.params import Params
from cosim.swarm.matching import CoverageTracker, assign, match

PLANAR = Params()
CAPACITATED = Params(matching="capacitated")


def _arr(points) -> np.ndarray:
    return np.asarray(points, dtype=float).reshape(-1, 2)


def test_nearest_within_range():
    q = _arr([[0, 0], [30, 0]])
    y = _arr([[5, 0], [20, 0], [40, 0], [15, 0], [100, 100]])
    assignment, n_users, served = match(y, q, PLANAR)
    # (5,0) → 0 (5 vs 25); (20,0) → 1 (20 vs 10); (40,0) → 1; (15,0): tie 15/15 → 0
    assert assignment.tolist() == [0, 1, 1, 0, -1]
    assert n_users.tolist() == [2, 2]
    assert served == 4


def test_range_is_strict():
    q = _arr([[0, 0]])
    y = _arr([[24, 0], [0, -24], [23.999, 0], [0, 24.000001]])
    assignment, n_users, served = match(y, q, PLANAR)
    assert assignment.tolist() == [-1, -1, 0, -1]
    assert n_users.tolist() == [1]
    assert served == 1


def test_ties_count_once_and_go_to_one_map():
    q = _arr([[-5, 0], [5, 0], [0, 5], [0, -5]])
    y = _arr([[0, 0]])  # four MAPs at exactly 5 m
    assignment, n_users, served = match(y, q, PLANAR)
    assert n_users.sum() == 1 and served == 1
    assert assignment[0] == 0  # documented: lowest MAP index wins a tie
    assert n_users[0] == 1


def test_capacity_limits_served():
    prm = Params(n_max=3)
    q = _arr([[0, 0], [100, 0]])
    y = _arr([[k, 0] for k in range(1, 6)] + [[100, 1]])  # five aspire to MAP 0, one to MAP 1
    assignment, n_users, served = match(y, q, prm)
    assert n_users.tolist() == [5, 1]  # N_u counts every aspirant, beyond capacity too
    assert served == 3 + 1  # Σ min(N_u, N_max)
    assert np.count_nonzero(assignment == 0) == 3
    assert set(assignment[:5].tolist()) <= {0, -1}
    # documented: a full MAP serves its nearest aspirants
    assert assignment[:5].tolist() == [0, 0, 0, -1, -1]


def test_capacitated_fallback_by_hand():
    # MAPs at 0 and 30, capacity 1. MSDs at 10 and 12 both aspire to MAP 0 (10 < 20, 12 < 18):
    # MAP 0 keeps the nearer one (10); the MSD at 12 falls back to MAP 1 (18 m < r).
    q = _arr([[0, 0], [30, 0]])
    y = _arr([[10, 0], [12, 0]])
    nearest = match(y, q, Params(n_max=1))
    cap = match(y, q, Params(n_max=1, matching="capacitated"))
    assert nearest[0].tolist() == [0, -1] and nearest[2] == 1
    assert cap[0].tolist() == [0, 1] and cap[2] == 2
    assert nearest[1].tolist() == [2, 0] and cap[1].tolist() == [2, 0]  # N_u: aspirants


def test_capacitated_no_fallback_out_of_range():
    q = _arr([[0, 0], [30, 0]])
    y = _arr([[-5, 0], [-6, 0]])  # 35 and 36 m from MAP 1: no fallback
    assignment, n_users, served = match(y, q, Params(n_max=1, matching="capacitated"))
    assert assignment.tolist() == [0, -1]
    assert n_users.tolist() == [2, 0]
    assert served == 1


def test_capacitated_fallback_respects_capacity_of_second_map():
    # MAP 1 is full with its own nearer aspirant: the fallback MSD stays unserved
    q = _arr([[0, 0], [30, 0]])
    y = _arr([[10, 0], [12, 0], [31, 0]])
    assignment, _, served = match(y, q, Params(n_max=1, matching="capacitated"))
    assert assignment.tolist() == [0, -1, 1]
    assert served == 2


def test_slant_distance():
    # h = 20, r = 24: slant covers planar distance < √(576 − 400) = √176 ≈ 13.27
    q = _arr([[0, 0]])
    y = _arr([[13.0, 0], [13.5, 0], [0, 9], [20, 0]])
    planar = match(y, q, PLANAR)
    slant = match(y, q, Params(coverage_distance="slant"))
    assert planar[0].tolist() == [0, 0, 0, 0]
    assert slant[0].tolist() == [0, -1, 0, -1]
    assert math.sqrt(13.0**2 + 400) < 24 < math.sqrt(13.5**2 + 400)


def test_slant_with_altitude_above_range_covers_nothing():
    q = _arr([[0, 0]])
    y = _arr([[0, 0], [1, 1]])
    assignment, n_users, served = match(y, q, Params(coverage_distance="slant", h=30.0))
    assert assignment.tolist() == [-1, -1] and served == 0 and n_users.tolist() == [0]


def test_empty_inputs():
    a, n, s = match(_arr([]), _arr([[0, 0]]), PLANAR)
    assert len(a) == 0 and n.tolist() == [0] and s == 0
    a, n, s = match(_arr([[0, 0]]), _arr([]), PLANAR)
    assert a.tolist() == [-1] and len(n) == 0 and s == 0


def _instance(seed, m, n, spread, integer):
    rng = np.random.default_rng(seed)
    y = rng.uniform(-spread, spread, size=(m, 2))
    q = rng.uniform(-spread, spread, size=(n, 2))
    if integer:  # exact ties and exact distance r become likely
        y, q = np.round(y), np.round(q)
    return y, q


def _check_nearest(ref, y, q, prm):
    assignment, n_users, served = match(y, q, prm)
    asp, n_ref, served_ref = ref.match_nearest(y, q, prm)
    np.testing.assert_array_equal(n_users, n_ref)
    assert served == served_ref
    assert np.count_nonzero(assignment >= 0) == served
    # each served MSD is served by its aspired MAP; no MAP above capacity
    ok = assignment >= 0
    np.testing.assert_array_equal(assignment[ok], asp[ok])
    counts = np.bincount(assignment[ok], minlength=len(q))
    np.testing.assert_array_equal(counts, np.minimum(n_ref, prm.n_max))
    # documented: a full MAP serves its nearest aspirants
    d2 = ref.coverage_sq_dist(y, q, prm)
    for j in range(len(q)):
        kept = d2[(assignment == j), j]
        dropped = d2[(asp == j) & (assignment < 0), j]
        if len(kept) and len(dropped):
            assert kept.max() <= dropped.min()


@given(
    seed=st.integers(0, 2**32 - 1),
    m=st.integers(0, 300),
    n=st.integers(0, 12),
    n_max=st.integers(1, 40),
    distance=st.sampled_from(["planar", "slant"]),
    integer=st.booleans(),
)
def test_nearest_matching_matches_oracle(ref, seed, m, n, n_max, distance, integer):
    y, q = _instance(seed, m, n, 50.0, integer)
    prm = Params(n_max=n_max, coverage_distance=distance, h=10.0)
    _check_nearest(ref, y, q, prm)


@given(
    seed=st.integers(0, 2**32 - 1),
    m=st.integers(0, 150),
    n=st.integers(1, 10),
    n_max=st.integers(1, 20),
)
def test_capacitated_matches_greedy_oracle(ref, seed, m, n, n_max):
    # continuous positions: no distance ties, so nearest-first greedy is unambiguous
    y, q = _instance(seed, m, n, 40.0, integer=False)
    prm = Params(n_max=n_max, matching="capacitated")
    assignment, n_users, served = match(y, q, prm)
    expect = ref.greedy_capacitated(y, q, prm)
    np.testing.assert_array_equal(assignment, expect)
    assert served == np.count_nonzero(expect >= 0)
    np.testing.assert_array_equal(n_users, ref.match_nearest(y, q, prm)[1])
    # capacitated never serves fewer than the nearest rule
    assert served >= ref.match_nearest(y, q, prm)[2]


def test_default_scale_instance(ref):
    rng = np.random.default_rng(99)
    y = np.concatenate(
        [rng.normal((50, 20), (14, 10), (700, 2)), rng.normal((0, -50), (22, 14), (700, 2))]
    )
    q = rng.uniform(-100, 100, (80, 2))
    _check_nearest(ref, y, q, PLANAR)
    cap = match(y, q, CAPACITATED)
    np.testing.assert_array_equal(cap[0], ref.greedy_capacitated(y, q, CAPACITATED))


# --- the incremental tracker ---------------------------------------------------------


def _compare_tracker(tr, y, q, prm):
    expect = match(y, q, prm)
    n_users = tr.n_users(y, q)
    np.testing.assert_array_equal(n_users, expect[1])
    got = assign(tr.candidates(y, q), prm)
    np.testing.assert_array_equal(got[0], expect[0])
    np.testing.assert_array_equal(got[1], expect[1])
    assert got[2] == expect[2]


@pytest.mark.parametrize(
    "prm",
    [
        PLANAR,
        CAPACITATED,
        Params(coverage_distance="slant", h=10.0, n_max=15),
        Params(n_max=5, matching="capacitated"),
    ],
    ids=["nearest", "capacitated", "slant", "tight-capacity"],
)
@pytest.mark.parametrize("seed", [0, 1])
def test_coverage_tracker_equals_match_over_moves(ref, prm, seed):
    rng = np.random.default_rng(seed)
    m, n = 600, 20
    y = rng.normal(0, 30, size=(m, 2))
    q = rng.uniform(-60, 60, size=(n, 2))
    drift = rng.normal(0, 0.4, size=(n, 2))
    tr = CoverageTracker(prm)
    for step in range(150):
        y = y + 0.5 * rng.uniform(-1, 1, size=y.shape)  # MSD random walk
        q = q + drift + rng.normal(0, 0.05, size=q.shape)  # MAPs drift
        if step % 40 == 17:
            q[rng.integers(n)] = rng.uniform(-60, 60, 2)  # a MAP jumps far
        if step % 50 == 33:
            y[rng.integers(m, size=30)] += rng.uniform(-40, 40, (30, 2))  # MSDs teleport
        if step % 10 == 0:
            _compare_tracker(tr, y, q, prm)
        else:
            np.testing.assert_array_equal(tr.n_users(y, q), ref.match_nearest(y, q, prm)[1])
    # both paths ran: the first update searched every point, later ones searched again
    # only the points whose bound ran out (the jumps and teleports among them)
    assert tr.rebuilds == 1 and m < tr.evaluations < 0.5 * m * 150


def test_coverage_tracker_integer_grid_ties_and_boundaries(ref):
    # positions on an integer grid: exact ties and exact distance r at many steps
    rng = np.random.default_rng(5)
    y = np.round(rng.uniform(-40, 40, size=(400, 2)))
    q = np.round(rng.uniform(-40, 40, size=(12, 2)))
    tr = CoverageTracker(PLANAR)
    for _ in range(80):
        y = y + rng.integers(-1, 2, size=y.shape)
        q = q + rng.integers(-1, 2, size=q.shape)
        _compare_tracker(tr, y, q, PLANAR)


def test_coverage_tracker_after_maps_removed_and_reset():
    rng = np.random.default_rng(3)
    y = rng.normal(0, 25, size=(500, 2))
    q = rng.uniform(-50, 50, size=(15, 2))
    tr = CoverageTracker(PLANAR)
    _compare_tracker(tr, y, q, PLANAR)
    q = q[::2]  # MAPs fail: fewer sites, indices shift
    _compare_tracker(tr, y, q, PLANAR)
    tr.reset()
    q = q + 1.0
    _compare_tracker(tr, y, q, PLANAR)


def test_coverage_tracker_with_no_maps():
    y = np.zeros((3, 2))
    tr = CoverageTracker(PLANAR)
    for _ in range(3):
        assert tr.n_users(y, np.empty((0, 2))).tolist() == []


def test_coverage_tracker_agrees_with_match_one_ulp_inside():
    prm = Params(r=10.0, d=5.0)
    q = _arr([[0, 0]])
    y = np.array([[6.0, np.nextafter(8.0, 0.0)]])  # 36 + (8 − ulp)² = 100 − ulp < r²
    assert y[0, 0] ** 2 + y[0, 1] ** 2 < prm.r**2
    assert match(y, q, prm)[1].tolist() == [1]  # match: inside (strict <, in squares)
    tr = CoverageTracker(prm)
    assert tr.n_users(y, q).tolist() == [1]


def test_slant_range_is_strict_at_exact_boundary():
    prm = Params(r=3.0, d=1.0, h=1.0, coverage_distance="slant")
    y = _arr([[2, 2]])  # slant distance √(4 + 4 + 1) = 3 = r exactly
    assert match(y, _arr([[0, 0]]), prm)[2] == 0
