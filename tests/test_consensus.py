"""Push-sum with running sums and distributed k-means (`cosim.swarm.consensus`) against the
exact global means on fixed graphs: undirected, directed, with 30 % random loss, two
components; mass conserved; labels aligned; a failed MAP forgotten after one epoch; the
sums independent of the order deliveries come in.
"""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from cosim.swarm.clustering import cluster_means, nearest_label
from cosim.swarm.consensus import (
    ConsensusBank,
    center_disagreement_m,
    center_error_m,
    consensus_bytes,
    local_statistics,
    shared_start,
)

LONG_US = 10**15  # an epoch longer than any of these tests: no restart


def links(g: nx.DiGraph) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(senders, receivers, out-degree per node) of a directed graph's edges."""
    edges = np.array(sorted(g.edges()), dtype=np.int64).reshape(-1, 2)
    out_degree = np.array([g.out_degree(i) for i in range(g.number_of_nodes())])
    return edges[:, 0], edges[:, 1], out_degree


def data(n: int, k: int, seed: int) -> np.ndarray:
    """Masses (n, 3k) whose ratios are means: (x · count, y · count, count) per cluster."""
    rng = np.random.default_rng(seed)
    count = rng.integers(0, 20, size=(n, k)).astype(float)
    xy = rng.normal(50.0, 20.0, size=(n, k, 2))
    return np.concatenate([xy * count[:, :, None], count[:, :, None]], axis=2).reshape(n, -1)


def global_ratio(mass: np.ndarray, nodes=slice(None)) -> np.ndarray:
    m = mass[nodes].sum(axis=0).reshape(-1, 3)
    return m[:, :2] / m[:, 2:]


def bank_with(start_mass: np.ndarray, epoch_us: int = LONG_US) -> ConsensusBank:
    n, width = start_mass.shape
    return ConsensusBank(n, width // 3, np.zeros((width // 3, 2)), epoch_us, window_us=10**12)


def fixed(mass: np.ndarray):
    """A `statistics` that hands out the given masses."""
    return lambda rows, _estimates: mass[rows]


def run(bank, g, rounds, stats, loss=0.0, seed=0, out_degree="graph", t0=0, alive=None):
    """Synchronous rounds on graph g: every (alive) node pushes, each edge delivers with
    probability 1 − loss. out_degree "graph": the true one; None: the bank's estimate."""
    senders, receivers, degree = links(g)
    rng = np.random.default_rng(seed)
    n = g.number_of_nodes()
    alive = np.ones(n, dtype=bool) if alive is None else alive
    ids = np.flatnonzero(alive)
    if out_degree == "graph":  # the graph is known: so are its links
        bank.expect(receivers, senders, t0 - 1)
    for r in range(rounds):
        t = t0 + r * 1000
        d = None
        if out_degree == "graph":
            d = np.array([sum(alive[j] for j in g.successors(i)) for i in ids])
        epochs, totals = bank.round(ids, t, stats, d)
        row = np.full(n, -1)
        row[ids] = np.arange(len(ids))
        ok = (rng.random(len(senders)) >= loss) & alive[senders] & alive[receivers]
        s, rc = senders[ok], receivers[ok]
        bank.receive(rc, s, epochs[row[s]], totals[row[s]], np.full(len(s), t))
    bank.settle()
    return degree


def node_ratios(bank: ConsensusBank) -> np.ndarray:
    return bank.current()


@pytest.mark.parametrize(
    ("name", "graph", "loss", "rounds"),
    [
        ("undirected ring with chords", nx.circulant_graph(30, [1, 5]).to_directed(), 0.0, 60),
        ("directed ring with chords", nx.DiGraph(
            [(i, (i + 1) % 30) for i in range(30)] + [(i, (i + 7) % 30) for i in range(0, 30, 3)]),
         0.0, 400),
        ("random geometric, 30 % loss", nx.random_geometric_graph(40, 0.3, seed=2).to_directed(),
         0.3, 400),
        ("directed, 30 % loss", nx.DiGraph(
            [(i, (i + 1) % 30) for i in range(30)] + [(i, (i + 7) % 30) for i in range(0, 30, 3)]),
         0.3, 600),
    ],
)  # fmt: skip
def test_every_node_reaches_the_global_ratio(name, graph, loss, rounds):
    """Strongly connected: every node's ratio is the global ratio to 1e-6 (relative), and
    the mass held plus in flight never changes."""
    assert nx.is_strongly_connected(graph), name
    n = graph.number_of_nodes()
    start = data(n, 2, seed=1)
    bank = bank_with(start)
    run(bank, graph, rounds, fixed(start), loss)
    np.testing.assert_allclose(bank.total(), start.sum(axis=0), rtol=1e-12)
    want = np.broadcast_to(global_ratio(start), (n, 2, 2))
    np.testing.assert_allclose(node_ratios(bank), want, rtol=1e-6)


def test_rate_on_the_undirected_ring():
    """The error falls geometrically, ×0.79 a round here (measured): below 1e-3 within 30
    rounds, 1e-8 within 80."""
    g = nx.circulant_graph(30, [1, 5]).to_directed()
    start = data(30, 2, seed=4)
    want = global_ratio(start)
    bank = bank_with(start)
    errors = []
    for r in range(80):
        run(bank, g, 1, fixed(start), t0=r * 1000)
        errors.append(np.abs(node_ratios(bank) / want - 1).max())
    assert errors[29] < 1e-3 and errors[79] < 1e-8, errors[::10]
    assert errors[79] / errors[39] < 1e-3  # geometric, not merely small


def test_the_heard_out_degree_is_exact_on_a_symmetric_graph():
    """With no out-degree given, a node counts the neighbours it heard: on an undirected
    graph that is its out-degree from the second round on (the first it pushes nothing),
    so the ratios reach the global ones and no mass is made or lost."""
    g = nx.random_geometric_graph(40, 0.3, seed=2).to_directed()
    start = data(40, 2, seed=9)
    bank = bank_with(start)
    run(bank, g, 300, fixed(start), out_degree=None)
    np.testing.assert_allclose(bank.total(), start.sum(axis=0), rtol=1e-12)
    np.testing.assert_allclose(node_ratios(bank), np.broadcast_to(global_ratio(start), (40, 2, 2)),
                               rtol=1e-6)  # fmt: skip


def test_lost_mass_arrives_with_the_next_delivery():
    """A link that loses every other round still conserves mass: running sums carry
    what was lost (plain push-sum would lose 1 / (d + 1) of a sender's mass each time)."""
    g = nx.DiGraph([(0, 1), (1, 2), (2, 0), (0, 2)])
    start = data(3, 1, seed=5)
    bank = bank_with(start)
    senders, receivers, degree = links(g)
    bank.expect(receivers, senders, -1)
    for r in range(300):
        epochs, totals = bank.round(np.arange(3), r * 1000, fixed(start), degree)
        if r % 2 == 0:
            bank.receive(receivers, senders, epochs[senders], totals[senders],
                         np.full(len(senders), r * 1000))  # fmt: skip
        bank.settle()
        np.testing.assert_allclose(bank.total(), start.sum(axis=0), rtol=1e-12)
    np.testing.assert_allclose(node_ratios(bank)[:, 0], np.broadcast_to(global_ratio(start)[0],
                               (3, 2)), rtol=1e-9)  # fmt: skip


def test_two_components_each_reach_their_own_ratio():
    a = nx.circulant_graph(10, [1, 2]).to_directed()
    b = nx.relabel_nodes(nx.circulant_graph(8, [1]).to_directed(), lambda v: v + 10)
    g = nx.compose(a, b)
    start = data(18, 2, seed=6)
    bank = bank_with(start)
    run(bank, g, 200, fixed(start), loss=0.3, seed=1)
    got = node_ratios(bank)
    first, second = global_ratio(start, slice(0, 10)), global_ratio(start, slice(10, 18))
    np.testing.assert_allclose(got[:10], np.broadcast_to(first, (10, 2, 2)), rtol=1e-6)
    np.testing.assert_allclose(got[10:], np.broadcast_to(second, (8, 2, 2)), rtol=1e-6)
    assert not np.allclose(got[0], got[10])


def test_the_sums_do_not_depend_on_the_order_of_delivery():
    """The same deliveries in another order give bit-identical masses (applied in link
    order at the next round), as the kernel and the co-simulation need."""
    g = nx.random_geometric_graph(30, 0.35, seed=3).to_directed()
    start = data(30, 3, seed=2)
    senders, receivers, degree = links(g)
    masses = []
    for order_seed in (0, 1):
        bank = bank_with(start)
        bank.expect(receivers, senders, -1)
        for r in range(20):
            epochs, totals = bank.round(np.arange(30), r * 1000, fixed(start), degree)
            perm = np.random.default_rng([order_seed, r]).permutation(len(senders))
            for part in np.array_split(perm, 3):  # three deliveries in one instant
                s, rc = senders[part], receivers[part]
                bank.receive(rc, s, epochs[s], totals[s], np.full(len(s), r * 1000))
        bank.settle()
        masses.append(bank.mass.copy())
    np.testing.assert_array_equal(masses[0], masses[1])


def test_a_total_of_another_epoch_is_not_mixed_in():
    """A late total from the previous epoch is dropped; the first total of a new epoch
    counts whole (its sender restarted from zero)."""
    start = np.array([[10.0, 0.0, 1.0], [30.0, 0.0, 1.0]])
    bank = ConsensusBank(2, 1, np.zeros((1, 2)), epoch_us=1000, window_us=10**9)
    bank.expect([0, 1], [1, 0], -1)
    bank.round(np.arange(2), 0, fixed(start), np.array([1, 1]))
    bank.receive([1], [0], [0], [[5.0, 0.0, 0.5]], [0])
    bank.round(np.arange(2), 1000, fixed(start), np.array([1, 1]))  # epoch 1: both restart
    np.testing.assert_allclose(bank.estimates[1], [[(15 + 5) / 1.0, 0.0]])  # agreed on epoch 0
    bank.receive([1], [0], [0], [[99.0, 0.0, 9.0]], [500])  # epoch 0's, late: dropped
    bank.receive([0], [1], [1], [[15.0, 0.0, 0.5]], [1000])  # epoch 1's: whole
    bank.settle()
    np.testing.assert_allclose(bank.mass[1], [15.0, 0.0, 0.5])
    np.testing.assert_allclose(bank.mass[0], [5.0 + 15.0, 0.0, 1.0])


def blobs(seed: int, per: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """MSDs in three blobs, each served by the 4 MAPs near it (server per MSD)."""
    rng = np.random.default_rng(seed)
    centres = np.array([[100.0, 100.0], [400.0, 150.0], [250.0, 420.0]])
    y = np.concatenate([c + rng.normal(0, 30, (per, 2)) for c in centres])
    server = np.concatenate([4 * b + rng.integers(0, 4, per) for b in range(3)])
    return y, server


def served_statistics(y, server):
    return lambda rows, estimates: local_statistics(y, server, estimates)[rows]


def test_distributed_kmeans_equals_the_centralised_lloyd_step():
    """12 MAPs on a connected graph, each seeing only its own MSDs, from the shared start:
    after each epoch every MAP holds the same centres (labels aligned), equal to the
    centralised Lloyd step on all served MSDs from the previous centres."""
    y, server = blobs(seed=7)
    g = nx.circulant_graph(12, [1, 3]).to_directed()  # MAPs 0–3, 4–7, 8–11 mixed around
    start = shared_start(3, (0.0, 500.0), seed=3)
    bank = ConsensusBank(12, 3, start, epoch_us=80_000, window_us=10**12)
    central = start.copy()
    for epoch in range(6):
        run(bank, g, 80, served_statistics(y, server), t0=epoch * 80_000)
        central = cluster_means(y, nearest_label(y, central), central)
        np.testing.assert_allclose(bank.current(), np.broadcast_to(central, (12, 3, 2)), atol=1e-6)


def test_a_failed_map_is_forgotten_after_one_epoch():
    """MAP 5 fails mid-epoch: its mass leaves with it; from the next epoch on the alive MAPs
    agree on the means of the MSDs the alive MAPs serve, and their total mass is theirs."""
    y, server = blobs(seed=8)
    g = nx.circulant_graph(12, [1, 3]).to_directed()
    bank = ConsensusBank(12, 3, shared_start(3, (0.0, 500.0), 3), 80_000, window_us=10**12)
    stats = served_statistics(y, server)
    run(bank, g, 100, stats)
    alive = np.ones(12, dtype=bool)
    alive[5] = False  # (its MSDs still name it: a failed MAP's data must not count)
    before = bank.total(np.flatnonzero(alive))
    run(bank, g, 140, stats, t0=100_000, alive=alive)
    want_stats = local_statistics(y, np.where(server == 5, -1, server), bank.estimates)
    np.testing.assert_allclose(bank.total(np.flatnonzero(alive)), want_stats.sum(axis=0),
                               rtol=1e-9)  # fmt: skip
    assert not np.allclose(before, want_stats.sum(axis=0))
    totals = want_stats.sum(axis=0).reshape(3, 3)
    want = totals[:, :2] / totals[:, 2:]
    np.testing.assert_allclose(bank.current()[alive], np.broadcast_to(want, (11, 3, 2)), atol=1e-6)


def test_local_statistics_assign_by_each_maps_own_estimate():
    y = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 0.0]])
    server = np.array([0, 0, 1])
    centers = np.array([[[0.0, 0.0], [10.0, 0.0]], [[10.0, 0.0], [0.0, 0.0]]])  # labels swapped
    stats = local_statistics(y, server, centers).reshape(2, 2, 3)
    np.testing.assert_array_equal(stats[0], [[0, 0, 1], [10, 0, 1]])
    np.testing.assert_array_equal(stats[1], [[10, 0, 1], [0, 0, 0]])


def test_consensus_bytes_count_what_truncation_leaves():
    """Epoch number then totals, float32; trailing zero bytes are not sent."""
    assert consensus_bytes(np.array([1.0]), np.array([[2.0, 3.0, 4.0]])) == 16
    assert consensus_bytes(np.array([1.0]), np.array([[2.0, 0.0, 0.0]])) == 8
    assert consensus_bytes(np.array([1.0, 3.0]), np.zeros((2, 3))) == 8  # 1.0: 00 00 80 3f


def test_center_error_and_disagreement():
    truth = np.array([[0.0, 0.0], [100.0, 0.0]])
    off = np.array([[3.0, 4.0], [0.0, 0.0]])
    est = np.array([truth, truth + off, truth + 1000.0])  # 3 MAPs
    alive = np.array([True, True, False])
    mean, worst = center_error_m(est, truth, alive)
    assert (mean, worst) == (1.25, 2.5)  # MAP 1: (5 + 0) / 2; the failed MAP 2 not counted
    assert center_disagreement_m(est, alive) == pytest.approx((2.5 + 2.5 + 0 + 0) / 4)
    assert center_disagreement_m(est[:1], alive[:1]) == 0.0
    assert np.isnan(center_error_m(est, truth, np.zeros(3, dtype=bool))[0])


def test_a_changing_symmetric_graph_makes_no_mass():
    """Nodes moving on a symmetric disc graph, out-degree estimated from what they heard:
    links come and go, a new link takes nothing of the sender's past pushes, so the mass
    the nodes hold never exceeds what they started with (it only loses what was pushed to
    a neighbour that left); every ratio stays a mean of the data."""
    n, rng = 40, np.random.default_rng(0)
    start = data(n, 1, seed=3)
    bank = ConsensusBank(n, 1, np.zeros((1, 2)), LONG_US, window_us=300_000)
    pos, vel = rng.uniform(0, 1, (n, 2)), rng.normal(0, 0.01, (n, 2))
    for r in range(60):
        t = r * 100_000
        epochs, totals = bank.round(np.arange(n), t, fixed(start))
        held = bank.mass.sum(axis=0)
        assert (held <= start.sum(axis=0) * (1 + 1e-12)).all(), (r, held)
        pos += vel
        d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
        i, j = np.nonzero((d < 0.3) & (d > 0))  # receiver i hears sender j, and back
        bank.receive(i, j, epochs[j], totals[j], np.full(len(i), t + 2000))
    some = start[:, 2] > 0
    means = start[some, :2] / start[some, 2:]
    ratio = node_ratios(bank)[bank.mass[:, 2] > 0, 0]
    assert len(ratio) > n // 2
    assert ((ratio >= means.min(axis=0) - 1e-9) & (ratio <= means.max(axis=0) + 1e-9)).all()
