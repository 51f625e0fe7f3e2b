"""The compiled swarm and controller loops equal their numpy references bit for bit.

The references live in `tests/reference/`: the numpy code these loops replaced, with
the same floating-point operations in the same order.
"""

from __future__ import annotations

import numpy as np
import pytest

from cosim.core.params import Params
from cosim.sim.controller import ControllerBank, empty_knowledge
from cosim.swarm import grid
from cosim.swarm import law as swarm_law
from cosim.swarm.clustering import LloydTracker
from cosim.swarm.grid import neighbor_pairs, pairs_within
from cosim.swarm.matching import count_assigned
from cosim.swarm.nearest import NearestTracker
from tests.reference import controller as ref_controller
from tests.reference import law as ref_law
from tests.reference.nearest import NumpyNearestTracker

LAWS = {
    "paper": {},
    "lattice": {"pair_force": "lattice"},
    "uneven": {"a": 3.0, "b": 7.0, "pair_force": "lattice"},
    "step-bump": {"gamma": 1.0},
    "no-plateau": {"gamma": 0.0, "n_max": 5},
}


def _swarm(seed: int, n: int, spread_m: float):
    rng = np.random.default_rng(seed)
    q = rng.uniform(0.0, spread_m, (n, 2))
    p = rng.normal(0.0, 1.5, (n, 2))
    n_users = rng.integers(0, 60, n)
    centers = rng.uniform(0.0, spread_m, (7, 2))
    return q, p, n_users, centers


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("seed", range(4))
def test_control_pairs_equals_numpy_reference(law, seed):
    params = Params(**LAWS[law])
    q, p, n_users, centers = _swarm(seed, 60, 90.0)
    i, j = neighbor_pairs(q, params.r + 3.0)  # a superset, as the kernel's Verlet list
    neighbor = ((q[j] - q[i]) ** 2).sum(axis=1) <= params.r**2
    want = ref_law.control_from_pairs(q, p, n_users, centers, i, j, neighbor, params)
    got = swarm_law.control_pairs(q, p, n_users, centers, i, j, params.law_record)
    assert np.count_nonzero(neighbor) > 100
    np.testing.assert_array_equal(got[:, 0], want.real)
    np.testing.assert_array_equal(got[:, 1], want.imag)


@pytest.mark.parametrize("seed", range(3))
def test_control_pairs_with_unmatched_directions_equals_numpy_reference(seed):
    """Directed pairs whose mirror is missing (a third dropped at random) and overloaded
    neighbours: the shape shared by the two directions of a pair (`pair_mates`) still
    gives one `pair_term` per directed pair, bit for bit."""
    params = Params(pair_force="lattice", **UNEVEN)
    q, p, _, centers = _swarm(seed, 60, 90.0)
    n_users = _overloaded(np.random.default_rng(seed + 7), params, len(q))
    i, j = neighbor_pairs(q, params.r + 3.0)
    keep = np.random.default_rng(seed).random(len(i)) < 0.67
    i, j = i[keep], j[keep]
    mate = swarm_law.pair_mates(i, j, len(q))
    assert (mate < 0).sum() > 50 and (mate >= 0).sum() > 100
    np.testing.assert_array_equal(i[mate[mate >= 0]], j[mate >= 0])  # mirrors, both ways
    neighbor = ((q[j] - q[i]) ** 2).sum(axis=1) <= params.r**2
    want = ref_law.control_from_pairs(q, p, n_users, centers, i, j, neighbor, params)
    got = swarm_law.control_mated(q, p, n_users, centers, i, j, mate, params.law_record)
    np.testing.assert_array_equal(got[:, 0], want.real)
    np.testing.assert_array_equal(got[:, 1], want.imag)


#: a ≠ b: the load term's gain a differs from the sigmoid's b
UNEVEN = {"a": 3.0, "b": 7.0}


def _overloaded(rng: np.random.Generator, params: Params, shape) -> np.ndarray:
    """User counts 0..3·N_max: two thirds overloaded, both in the cosine ramp and saturated."""
    return rng.integers(0, 3 * params.n_max + 1, shape).astype(float)


@pytest.mark.parametrize("pf", ["lattice", "repulsive"])
@pytest.mark.parametrize("seed", range(3))
def test_control_pairs_overloaded_neighbours_uneven(ref, pf, seed):
    """With a ≠ b and user counts up to 3·N_max the load term fires on many neighbour
    pairs (the draws of `_swarm` stay below N_max = 80): `control_pairs` equals the numpy
    reference bit for bit and the SPEC's O(L²) oracle to 1e-9."""
    params = Params(pair_force=pf, **UNEVEN)
    q, p, _, centers = _swarm(seed, 60, 90.0)
    n_users = _overloaded(np.random.default_rng(seed + 100), params, len(q))
    i, j = neighbor_pairs(q, params.r + 3.0)  # a superset, as the kernel's Verlet list
    neighbor = ((q[j] - q[i]) ** 2).sum(axis=1) <= params.r**2
    assert np.count_nonzero(neighbor & (n_users[j] > params.n_max)) > 100  # the load fires
    got = swarm_law.control_pairs(q, p, n_users, centers, i, j, params.law_record)
    want = ref_law.control_from_pairs(q, p, n_users, centers, i, j, neighbor, params)
    np.testing.assert_array_equal(got[:, 0], want.real)
    np.testing.assert_array_equal(got[:, 1], want.imag)
    oracle = ref.control(q, p, n_users, centers, params)
    np.testing.assert_allclose(got, oracle, rtol=1e-9, atol=1e-9)


def _bank(params: Params, seed: int) -> ControllerBank:
    """Knowledge of 50 MAPs: random positions, some entries stale or never heard."""
    n, rng = 50, np.random.default_rng(seed)
    bank = ControllerBank(params, n)
    bank.own_q = rng.uniform(0, 80, n) + 1j * rng.uniform(0, 80, n)
    bank.own_p = rng.normal(0, 1, n) + 1j * rng.normal(0, 1, n)
    heard_us = rng.integers(-3_000_000, 1_000_000, (n, n))
    heard_us[rng.random((n, n)) < 0.2] = -(2**62)
    bank.load_knowledge(
        bank.own_q[None, :] + rng.normal(0, 0.5, (n, n)) * (1 + 1j),
        bank.own_p[None, :] + rng.normal(0, 0.2, (n, n)) * (1 - 1j),
        rng.integers(0, 50, (n, n)).astype(float),
        heard_us,
    )
    bank.centers = rng.uniform(0, 80, (n, params.k)) + 1j * rng.uniform(0, 80, (n, params.k))
    return bank


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("subset", [False, True])
def test_control_heard_equals_numpy_reference(law, subset):
    params = Params(**LAWS[law])
    bank = _bank(params, seed=len(law))
    ids = np.arange(bank.n)[::3] if subset else np.arange(bank.n)
    t_us = 500_000
    want = ref_controller.control(bank, ids, t_us)
    got = bank.control(ids, t_us)
    np.testing.assert_array_equal(got, want)
    tables = bank.knowledge_tables()
    tables.heard_us[:] = -(2**62)  # nobody heard: navigation only
    bank.load_knowledge(*tables)
    assert bank.known.count.sum() == 0
    want = ref_controller.control(bank, ids, t_us)
    np.testing.assert_array_equal(bank.control(ids, t_us), want)


@pytest.mark.parametrize("pf", ["lattice", "repulsive"])
@pytest.mark.parametrize("subset", [False, True])
def test_control_heard_overloaded_neighbours_uneven(pf, subset):
    """MAPs that heard user counts up to 3·N_max (`_bank` draws 0..50), a ≠ b: the load
    term on fresh entries within r fires, and `ControllerBank.control` equals the numpy
    reference bit for bit."""
    params = Params(pair_force=pf, **UNEVEN)
    bank = _bank(params, seed=11)
    t = bank.knowledge_tables()
    t = t._replace(knu=_overloaded(np.random.default_rng(12), params, (bank.n, bank.n)))
    bank.load_knowledge(*t)
    ids = np.arange(bank.n)[::3] if subset else np.arange(bank.n)
    t_us = 500_000
    fresh = t.heard_us[ids] >= t_us - bank.timeout_us
    fresh[np.arange(len(ids)), ids] = False  # its own column is no neighbour
    near = np.abs(t.kq[ids] - bank.own_q[ids, None]) <= params.r
    assert np.count_nonzero(fresh & near & (t.knu[ids] > params.n_max)) >= 10
    np.testing.assert_array_equal(bank.control(ids, t_us), ref_controller.control(bank, ids, t_us))


@pytest.mark.parametrize("radius_m", [6.0, 24.0, np.inf])
@pytest.mark.parametrize("seed", range(3))
def test_nearest_tracker_compiled_equals_reference(radius_m, seed):
    rng = np.random.default_rng(seed)
    y = rng.uniform(0, 100, (400, 2))
    q = rng.uniform(0, 100, (25, 2))
    fast, slow = NearestTracker(radius_m), NumpyNearestTracker(radius_m)
    for step in range(120):
        y = y + rng.uniform(-0.5, 0.5, y.shape)
        q = q + rng.normal(0, 0.3, q.shape)
        if step % 40 == 39:  # a site jumps: margins of many points run out at once
            q[step % len(q)] += 15.0
        np.testing.assert_array_equal(fast.update(y, q), slow.update(y, q))
        np.testing.assert_array_equal(fast._margin, slow._margin)
    assert fast.evaluations == slow.evaluations
    assert fast.rebuilds == slow.rebuilds


@pytest.mark.parametrize("iters", [1, 3])
def test_lloyd_tracker_equals_lloyd(iters):
    rng = np.random.default_rng(7)
    y = np.concatenate([rng.normal(m, 8.0, (300, 2)) for m in (0.0, 40.0, 90.0)])
    centers = rng.uniform(0, 90, (12, 2))
    tracker, plain = LloydTracker(), centers
    for _ in range(60):
        y = y + rng.uniform(-0.4, 0.4, y.shape)
        centers = tracker.step(y, centers, iters)
        plain = ref_law.lloyd(y, plain, iters)
        np.testing.assert_array_equal(centers, plain)
    # the point of the tracker: most points keep their label without re-evaluation
    assert tracker.labels.evaluations < 0.5 * len(y) * 60 * iters


def test_lloyd_keeps_an_empty_cluster_centre():
    y = np.array([[0.0, 0.0], [1.0, 0.0]])
    centers = np.array([[0.5, 0.0], [100.0, 100.0]])
    np.testing.assert_array_equal(LloydTracker().step(y, centers), [[0.5, 0.0], [100.0, 100.0]])


def test_small_helpers_equal_numpy():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(50, 2)), rng.normal(size=(50, 2))
    assert grid.max_distance(a, b) == np.sqrt(((a - b) ** 2).sum(axis=1).max())
    assert grid.max_distance(a[:0], b[:0]) == 0.0
    nearest = rng.integers(-1, 9, 500)
    want = np.bincount(nearest[nearest >= 0], minlength=9)
    np.testing.assert_array_equal(count_assigned(nearest, 9), want)


def test_walk_step_equals_numpy_uniform():
    from cosim.swarm.underlay import RandomWalk  # its step is the compiled walk_step

    y = np.random.default_rng(0).normal(size=(300, 2))
    got = RandomWalk(0.07, np.random.default_rng(11)).step(y)
    want = y + 0.07 * np.random.default_rng(11).uniform(-1.0, 1.0, size=y.shape)
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("law", LAWS)
def test_radio_matrices_equal_numpy(law):
    params = Params(**LAWS[law])
    rng = np.random.default_rng(9)
    pos = rng.uniform(0, 60, (30, 2))
    rows, cols = np.array([3, 0, 17, 29]), np.arange(30)
    diff = pos[rows][:, None, :] - pos[cols][None, :, :]
    want = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)
    strength = swarm_law.pair_strength(want, params)
    np.testing.assert_array_equal(strength, ref_law.pair_strength(want, params))
    assert 0 < np.count_nonzero(strength) < strength.size


@pytest.mark.parametrize(
    ("m", "n", "radius_m", "spread_m"),
    [(2000, 80, 36.0, 200.0), (500, 30, 5.0, 100.0), (300, 5, 1e3, 50.0), (100, 50, 0.5, 1e4),
     (50, 1, 3.0, 10.0), (0, 5, 3.0, 10.0), (20, 0, 3.0, 10.0)],
)  # fmt: skip
def test_candidate_matrix_equals_kdtree_pairs(m, n, radius_m, spread_m):
    rng = np.random.default_rng(m + n)
    y, q = rng.uniform(0, spread_m, (m, 2)), rng.uniform(0, spread_m, (n, 2))
    q[:2] = y[:2] if m >= 2 and n >= 2 else q[:2]  # exact coincidences
    cand, counts = grid.candidate_matrix(y, q, radius_m)
    pt, site = pairs_within(y, q, radius_m)
    real = cand < n
    np.testing.assert_array_equal(np.nonzero(real)[0], pt)
    np.testing.assert_array_equal(cand[real], site)
    np.testing.assert_array_equal(counts, real.sum(axis=1))
    assert cand.shape[1] >= 2


@pytest.mark.parametrize("subset", [False, True])
def test_compiled_setpoint_frames_equal_the_codec(subset):
    fast, slow = _bank(Params(), 3), _bank(Params(), 3)
    ids = np.arange(fast.n)[1::4] if subset else np.arange(fast.n)
    u = np.random.default_rng(4).normal(0, 2, len(ids)) * (1 + 0.5j)
    u[0] = 0.0  # an all-zero acceleration truncates differently
    for t_us in (0, 10_000, 4_000_000_000):
        want = ref_controller.setpoints(slow, ids, u, t_us).frames()
        assert fast.setpoints(ids, u, t_us).frames() == want


def test_compiled_beacon_store_equals_numpy_reference():
    from cosim.mavlink.codec import FrameBatch
    from cosim.sim.controller import DEBUG_ARRAY, beacon_fields

    n, rng = 12, np.random.default_rng(21)
    ids = np.array([0, 3, 3, 5, 40, 7, 9, 11])  # a duplicate sender and a non-MAP id
    q = rng.normal(0, 30, len(ids)) + 1j * rng.normal(0, 30, len(ids))
    p = rng.normal(0, 2, len(ids)) * (1 - 1j)
    users = rng.integers(0, 90, len(ids)).astype(float)
    users[6] = 0.0  # truncates this frame's payload inside the data
    fields = beacon_fields(ids, q, p, users, 123)
    fields["name"] = np.array([b"BEACON"] * 5 + [b"BEACONX", b"BEACON", b"OTHER"])
    batch = DEBUG_ARRAY.pack(fields, sysid=ids % 254 + 1, compid=191)
    buf = batch.buf.copy()
    buf[batch.offsets[1] + 20] ^= 4  # a corrupted frame
    batch = FrameBatch(buf, batch.offsets)
    receivers = np.array([0, 2, 3, 5, 8, 11])
    frame, col = np.nonzero(rng.random((len(ids), len(receivers))) < 0.7)
    receiver = receivers[col]
    fast, slow = ControllerBank(Params(), n), ref_controller.Dense(n)
    fast.known = empty_knowledge(n, 2)  # rows fill up and grow on the way
    for store, bank in ((ControllerBank.on_beacons, fast), (ref_controller.on_beacons, slow)):
        store(bank, DEBUG_ARRAY.parse(batch), frame, receiver, 1_000)  # mixed lengths
        for k in range(len(ids)):  # one frame at a time: each batch of one (truncated) length
            one = DEBUG_ARRAY.parse(batch.select([k]))
            mine = frame == k
            store(bank, one, np.zeros(mine.sum(), np.intp), receiver[mine], 2_000 + k)
    for got, want in zip(fast.knowledge_tables(), slow.tables(), strict=True):
        np.testing.assert_array_equal(got, want)
    rx_receiver, rx_sender, rx_counts = fast.rx_counts()
    rx = np.zeros((n, n), dtype=np.int64)
    rx[rx_receiver, rx_sender] = rx_counts
    np.testing.assert_array_equal(rx, slow.rx_count)
    assert rx.sum() > 0 and fast.known.cols.shape[1] > 2


def test_compiled_beacon_frames_equal_the_codec():
    fast, slow = _bank(Params(), 5), _bank(Params(), 5)
    for bank in (fast, slow):
        bank.own_users = np.arange(bank.n) % 7 * 9.0  # some zero counts: shorter frames
    ids = np.arange(fast.n)[::2]
    for t_us in (0, 123_456, 2**40 + 3):
        assert fast.beacons(ids, t_us).frames() == ref_controller.beacons(slow, ids, t_us).frames()


@pytest.mark.parametrize("parallel", [False, True])
def test_control_mated_with_unsorted_pairs_sums_in_the_pairs_order(parallel):
    """Pairs not sorted by i (no mates): the terms summed in the pairs' order, as the
    numpy reference's bincount does, serially and in parallel (rows summed per MAP only
    when the pairs are sorted)."""
    from cosim.core import threads

    params = Params(**LAWS["no-plateau"])
    q, p, n_users, centers = _swarm(5, 60, 90.0)
    i, j = neighbor_pairs(q, params.r + 3.0)
    order = np.random.default_rng(2).permutation(len(i))
    i, j = i[order], j[order]
    neighbor = ((q[j] - q[i]) ** 2).sum(axis=1) <= params.r**2
    want = ref_law.control_from_pairs(q, p, n_users, centers, i, j, neighbor, params)
    mate = np.full(len(i), -1, dtype=np.int64)
    with threads.threads_set(min(2, threads.most_threads())):
        run = threads.every_call_parallel() if parallel else threads.threads_set(1)
        with run:
            got = swarm_law.control_mated(q, p, n_users, centers, i, j, mate, params.law_record)
    np.testing.assert_array_equal(got[:, 0], want.real)
    np.testing.assert_array_equal(got[:, 1], want.imag)
