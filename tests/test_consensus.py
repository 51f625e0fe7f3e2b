"""Push-sum with running sums and distributed k-means (`cosim.swarm.consensus`) against the
exact global means on fixed graphs: undirected, directed, with 30 % random loss, two
components; mass conserved; labels aligned; a failed node forgotten after one epoch.
"""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from cosim.swarm.clustering import cluster_means, nearest_label
from cosim.swarm.consensus import (
    DistributedKMeans,
    PushSum,
    local_statistics,
    ratios,
    shared_start,
)


def links(g: nx.DiGraph) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(senders, receivers, out-degree per node) of a directed graph's edges."""
    edges = np.array(sorted(g.edges()), dtype=np.int64).reshape(-1, 2)
    out_degree = np.array([g.out_degree(i) for i in range(g.number_of_nodes())])
    return edges[:, 0], edges[:, 1], out_degree


def data(n: int, width: int, seed: int) -> np.ndarray:
    """Masses whose ratio is a mean: (value · count, count) pairs per column pair."""
    rng = np.random.default_rng(seed)
    count = rng.integers(0, 20, size=(n, width // 2)).astype(float)
    value = rng.normal(50.0, 20.0, size=(n, width // 2))
    return np.column_stack([value * count, count]).reshape(n, width // 2, 2).reshape(n, -1)


def global_ratio(mass: np.ndarray, nodes=slice(None)) -> np.ndarray:
    m = mass[nodes].sum(axis=0).reshape(-1, 2)
    return m[:, 0] / m[:, 1]


def node_ratios(ps: PushSum) -> np.ndarray:
    m = ps.mass.reshape(ps.n, -1, 2)
    return m[:, :, 0] / m[:, :, 1]


def run(ps: PushSum, g: nx.DiGraph, rounds: int, loss: float = 0.0, seed: int = 0) -> None:
    senders, receivers, out_degree = links(g)
    ps.expect(receivers, senders)
    rng = np.random.default_rng(seed)
    for _ in range(rounds):
        delivered = rng.random(len(senders)) >= loss
        ps.round(senders, receivers, out_degree, delivered)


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
    start = data(n, 6, seed=1)
    ps = PushSum(n, 6)
    ps.restart(start)
    want = global_ratio(start)
    run(ps, graph, rounds, loss)
    np.testing.assert_allclose(ps.total(), start.sum(axis=0), rtol=1e-12)
    np.testing.assert_allclose(node_ratios(ps), np.broadcast_to(want, (n, 3)), rtol=1e-6)


def test_rate_on_the_undirected_ring():
    """The error falls geometrically, ×0.79 a round here (measured): below 1e-3 within 30
    rounds, 1e-8 within 80."""
    g = nx.circulant_graph(30, [1, 5]).to_directed()
    start = data(30, 6, seed=4)
    want = global_ratio(start)
    errors = []
    ps = PushSum(30, 6)
    ps.restart(start)
    senders, receivers, out_degree = links(g)
    for _ in range(80):
        ps.round(senders, receivers, out_degree)
        errors.append(np.abs(node_ratios(ps) / want - 1).max())
    assert errors[29] < 1e-3 and errors[79] < 1e-8, errors[::10]
    assert errors[79] / errors[39] < 1e-3  # geometric, not merely small


def test_lost_mass_arrives_with_the_next_delivery():
    """A link that loses every other round still conserves mass: running sums carry
    what was lost (plain push-sum would lose 1 / (d + 1) of a sender's mass each time)."""
    g = nx.DiGraph([(0, 1), (1, 2), (2, 0), (0, 2)])
    start = data(3, 2, seed=5)
    ps = PushSum(3, 2)
    ps.restart(start)
    senders, receivers, out_degree = links(g)
    ps.expect(receivers, senders)
    for r in range(300):
        ps.round(senders, receivers, out_degree, delivered=np.full(len(senders), r % 2 == 0))
        np.testing.assert_allclose(ps.total(), start.sum(axis=0), rtol=1e-12)
    np.testing.assert_allclose(node_ratios(ps)[:, 0], global_ratio(start)[0], rtol=1e-9)


def test_two_components_each_reach_their_own_ratio():
    a = nx.circulant_graph(10, [1, 2]).to_directed()
    b = nx.relabel_nodes(nx.circulant_graph(8, [1]).to_directed(), lambda v: v + 10)
    g = nx.compose(a, b)
    start = data(18, 4, seed=6)
    ps = PushSum(18, 4)
    ps.restart(start)
    run(ps, g, 200, loss=0.3, seed=1)
    got = node_ratios(ps)
    first, second = global_ratio(start, slice(0, 10)), global_ratio(start, slice(10, 18))
    np.testing.assert_allclose(got[:10], np.broadcast_to(first, (10, 2)), rtol=1e-6)
    np.testing.assert_allclose(got[10:], np.broadcast_to(second, (8, 2)), rtol=1e-6)
    assert not np.allclose(got[0], got[10])


def blobs(seed: int, per: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """MSDs in three blobs, each served by the 4 MAPs near it (server per MSD)."""
    rng = np.random.default_rng(seed)
    centres = np.array([[100.0, 100.0], [400.0, 150.0], [250.0, 420.0]])
    y = np.concatenate([c + rng.normal(0, 30, (per, 2)) for c in centres])
    server = np.concatenate([4 * b + rng.integers(0, 4, per) for b in range(3)])
    return y, server


def test_distributed_kmeans_equals_the_centralised_lloyd_step():
    """12 MAPs on a connected graph, each seeing only its own MSDs, from the shared start:
    after each epoch every MAP holds the same centres (labels aligned), equal to the
    centralised Lloyd step on all served MSDs from the previous centres."""
    y, server = blobs(seed=7)
    g = nx.circulant_graph(12, [1, 3]).to_directed()  # MAPs 0–3, 4–7, 8–11 mixed around
    senders, receivers, out_degree = links(g)
    start = shared_start(3, 500.0, seed=3)
    km = DistributedKMeans(12, 3, start, rounds_per_epoch=80)
    central = start.copy()
    for _epoch in range(6):
        for _ in range(80):
            km.round(y, server, senders, receivers, out_degree)
        central = cluster_means(y, nearest_label(y, central), central)
        np.testing.assert_allclose(km.current(), np.broadcast_to(central, (12, 3, 2)), atol=1e-6)


def test_a_failed_map_is_forgotten_after_one_epoch():
    """MAP 5 fails mid-epoch: its mass leaves with it; from the next epoch on the alive MAPs
    agree on the means of the MSDs the alive MAPs serve, and the total mass equals theirs."""
    y, server = blobs(seed=8)
    g = nx.circulant_graph(12, [1, 3]).to_directed()
    senders, receivers, _ = links(g)
    km = DistributedKMeans(12, 3, shared_start(3, 500.0, seed=3), rounds_per_epoch=80)
    alive = np.ones(12, dtype=bool)
    for r in range(3 * 80):
        if r == 100:
            alive[5] = False  # (its MSDs still name it: a failed MAP's data must not count)
        degree = np.array([sum(alive[j] for j in g.successors(i)) for i in range(12)])
        km.round(y, server, senders, receivers, degree, alive=alive)
    stats = local_statistics(y, np.where(server == 5, -1, server), km.estimates)
    np.testing.assert_allclose(km.consensus.total(), stats.sum(axis=0), rtol=1e-9)
    want = ratios(stats.sum(axis=0, keepdims=True), km.estimates[:1])[0]
    np.testing.assert_allclose(km.current()[alive], np.broadcast_to(want, (11, 3, 2)), atol=1e-6)


def test_local_statistics_assign_by_each_maps_own_estimate():
    y = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 0.0]])
    server = np.array([0, 0, 1])
    centers = np.array([[[0.0, 0.0], [10.0, 0.0]], [[10.0, 0.0], [0.0, 0.0]]])  # labels swapped
    stats = local_statistics(y, server, centers).reshape(2, 2, 3)
    np.testing.assert_array_equal(stats[0], [[0, 0, 1], [10, 0, 1]])
    np.testing.assert_array_equal(stats[1], [[10, 0, 1], [0, 0, 0]])


def test_center_error_and_disagreement():
    from cosim.swarm.consensus import center_disagreement_m, center_error_m

    truth = np.array([[0.0, 0.0], [100.0, 0.0]])
    off = np.array([[3.0, 4.0], [0.0, 0.0]])
    est = np.array([truth, truth + off, truth + 1000.0])  # 3 MAPs
    alive = np.array([True, True, False])
    mean, worst = center_error_m(est, truth, alive)
    assert (mean, worst) == (1.25, 2.5)  # MAP 1: (5 + 0) / 2; the failed MAP 2 not counted
    assert center_disagreement_m(est, alive) == pytest.approx((2.5 + 2.5 + 0 + 0) / 4)
    assert center_disagreement_m(est[:1], alive[:1]) == 0.0
    assert np.isnan(center_error_m(est, truth, np.zeros(3, dtype=bool))[0])
