"""The nearest tracker's bounds are local: exact like brute force at every step, and a
fast site makes only the points near it look again (issue 12: 1000-MAP swarms)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.swarm import nearest
from cosim.swarm.nearest import NearestTracker
from tests.reference.nearest import NumpyNearestTracker


def brute_nearest(y: np.ndarray, q: np.ndarray, radius_sq: float) -> np.ndarray:
    """Nearest site strictly within the radius (d² < radius²), lowest index on ties, or −1."""
    if len(q) == 0:
        return np.full(len(y), -1)
    dx = y[:, 0, None] - q[None, :, 0]
    dy = y[:, 1, None] - q[None, :, 1]
    d2 = dx * dx + dy * dy
    first = np.argmin(d2, axis=1)  # the first of equal minima: the lowest index
    return np.where(d2[np.arange(len(y)), first] < radius_sq, first, -1)


def assert_exact(tracker: NearestTracker, y: np.ndarray, q: np.ndarray) -> None:
    """The tracker's answers and per-site counts equal brute force's."""
    got = tracker.update(y, q)
    want = brute_nearest(y, q, tracker.radius_sq)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(tracker.counts, np.bincount(want[want >= 0], minlength=len(q)))


def fast_few_world(rng: np.random.Generator, n_sites: int, n_fast: int, side_m: float):
    """Sites on a square, a few of them fast (their step per update), the rest slow."""
    q = rng.uniform(0.0, side_m, (n_sites, 2))
    speed = np.full(n_sites, 0.02)
    speed[rng.choice(n_sites, n_fast, replace=False)] = rng.uniform(1.0, 4.0, n_fast)
    heading = rng.uniform(0.0, 2.0 * np.pi, n_sites)
    return q, speed, heading


def move_sites(q, speed, heading, rng, side_m):
    """One step: fast sites fly straight (bouncing off the walls), slow ones jitter."""
    heading = heading + rng.normal(0.0, 0.05, len(q))
    q = q + speed[:, None] * np.c_[np.cos(heading), np.sin(heading)]
    out = (q < 0.0) | (q > side_m)
    q = np.where(out, np.clip(q, 0.0, side_m), q)
    heading = np.where(out.any(axis=1), heading + np.pi, heading)
    return q, heading


@pytest.mark.parametrize("radius_m", [6.0, 24.0, np.inf])
@pytest.mark.parametrize("seed", range(4))
def test_fast_and_slow_sites_equal_brute_force_every_step(radius_m, seed):
    rng = np.random.default_rng(seed)
    side_m = 150.0
    q, speed, heading = fast_few_world(rng, 60, 3, side_m)
    y = rng.uniform(0.0, side_m, (700, 2))
    tracker = NearestTracker(radius_m, skin_m=8.0)
    for _ in range(120):
        y = y + rng.uniform(-0.3, 0.3, y.shape)
        q, heading = move_sites(q, speed, heading, rng, side_m)
        assert_exact(tracker, y, q)
    assert tracker.rebuilds == 1  # one search of everything, then only local updates


def test_ties_and_exact_radius_on_an_integer_grid():
    # integer coordinates: equal distances (ties to the lowest index) and d = r exactly
    rng = np.random.default_rng(11)
    q = np.round(rng.uniform(0, 60, (30, 2)))
    y = np.round(rng.uniform(0, 60, (500, 2)))
    tracker = NearestTracker(5.0, skin_m=3.0)
    fast = rng.choice(30, 2, replace=False)
    for step in range(150):
        y = y + rng.integers(-1, 2, y.shape)
        q = q + rng.integers(-1, 2, q.shape) * (step % 5 == 0)
        q[fast] += rng.integers(-3, 4, (2, 2))
        assert_exact(tracker, y, q)


def test_sites_appearing_and_disappearing():
    rng = np.random.default_rng(5)
    side_m = 120.0
    q, speed, heading = fast_few_world(rng, 40, 2, side_m)
    y = rng.uniform(0.0, side_m, (600, 2))
    tracker = NearestTracker(24.0, skin_m=12.0)
    for step in range(90):
        y = y + rng.uniform(-0.2, 0.2, y.shape)
        q, heading = move_sites(q, speed, heading, rng, side_m)
        if step == 30:  # sites fail: fewer of them, the rest renumbered
            keep = np.sort(rng.choice(len(q), 25, replace=False))
            q, speed, heading = q[keep], speed[keep], heading[keep]
        if step == 60:  # sites appear
            q = np.concatenate([q, rng.uniform(0.0, side_m, (12, 2))])
            speed, heading = np.r_[speed, np.full(12, 0.02)], np.r_[heading, np.zeros(12)]
        if step == 75:  # down to a handful: the few-sites rule takes over
            q, speed, heading = q[:3], speed[:3], heading[:3]
        assert_exact(tracker, y, q)
    assert tracker.rebuilds == 4  # the first update and each change of the site count


def test_reset_and_points_teleporting():
    rng = np.random.default_rng(8)
    q = rng.uniform(0, 100, (50, 2))
    y = rng.uniform(0, 100, (400, 2))
    tracker = NearestTracker(12.0)
    for step in range(60):
        y = y + rng.uniform(-0.5, 0.5, y.shape)
        if step % 20 == 7:  # some points jump far: their own displacement voids their bound
            jumpers = rng.choice(len(y), 40, replace=False)
            y[jumpers] = rng.uniform(0, 100, (40, 2))
        if step == 33:
            tracker.reset()
        assert_exact(tracker, y, q + 0.01 * step)
    assert tracker.rebuilds == 2


def test_long_travel_restarts_cleanly(monkeypatch):
    # past TRAVEL_LIMIT_M the accumulated travel is dropped and every point searched again
    monkeypatch.setattr(nearest, "TRAVEL_LIMIT_M", 20.0)
    rng = np.random.default_rng(2)
    side_m = 100.0
    q, speed, heading = fast_few_world(rng, 30, 3, side_m)
    y = rng.uniform(0.0, side_m, (300, 2))
    tracker = NearestTracker(15.0)
    for _ in range(60):
        q, heading = move_sites(q, speed, heading, rng, side_m)
        assert_exact(tracker, y, q)
    assert tracker.rebuilds >= 3


@pytest.mark.parametrize("n_sites", [3, 40])  # the few-sites rule and the local one
@pytest.mark.parametrize("radius_m", [10.0, np.inf])
def test_compiled_equals_numpy_reference_with_fast_sites(n_sites, radius_m):
    rng = np.random.default_rng(n_sites)
    side_m = 100.0
    q, speed, heading = fast_few_world(rng, n_sites, 2, side_m)
    y = rng.uniform(0.0, side_m, (500, 2))
    fast, slow = NearestTracker(radius_m), NumpyNearestTracker(radius_m)
    for _ in range(80):
        y = y + rng.uniform(-0.3, 0.3, y.shape)
        q, heading = move_sites(q, speed, heading, rng, side_m)
        np.testing.assert_array_equal(fast.update(y, q), slow.update(y, q))
        np.testing.assert_array_equal(fast._margin, slow._margin)
        np.testing.assert_array_equal(fast._sites, slow._sites)
        np.testing.assert_array_equal(fast.counts, slow.counts)
    assert fast.evaluations == slow.evaluations


def test_one_fast_site_wakes_only_the_points_near_it():
    # 400 slow sites on a 600 m square and one crossing it at 3 m per step: only points
    # within reach of its path may be searched again (a global bound wakes nearly all of
    # them at every step: the fast site's travel soon exceeds every point's budget)
    rng = np.random.default_rng(3)
    side_m, n_points, steps = 600.0, 8_000, 60
    q = rng.uniform(0.0, side_m, (400, 2))
    y = rng.uniform(0.0, side_m, (n_points, 2))
    tracker = NearestTracker(24.0, skin_m=12.0)
    assert_exact(tracker, y, q)
    start = tracker.evaluations
    for step in range(steps):
        y = y + rng.uniform(-0.1, 0.1, y.shape)
        q = q + rng.normal(0.0, 0.005, q.shape)
        q[0] = (10.0 + 3.0 * step, 300.0)  # straight across the middle
        if step % 6 == 0:
            assert_exact(tracker, y, q)
        else:
            tracker.update(y, q)
    per_step = (tracker.evaluations - start) / steps
    print(f"searched per step: {per_step:.0f} of {n_points}")
    assert per_step < 0.03 * n_points  # measured ≈ 0.01: a band along the fast site's path
