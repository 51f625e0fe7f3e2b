"""Metrics (method.md §2, §10): Fiedler value vs networkx, information penetration by hand."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given
from hypothesis import strategies as st

from cosim.core.params import Params
from cosim.swarm.law import link_strength
from cosim.swarm.metrics import (
    fiedler_value,
    graph_metrics,
    information_penetration,
    n_components,
    sample,
)


def _adj(G: nx.Graph, n: int) -> np.ndarray:
    return nx.to_numpy_array(G, nodelist=range(n), weight="weight")


def _nx_lambda2(A: np.ndarray) -> float:
    G = nx.from_numpy_array(A)
    return nx.algebraic_connectivity(G, weight="weight", method="tracemin_lu", tol=1e-12)


def _random_connected(rng: np.random.Generator, n: int, p_extra: float) -> nx.Graph:
    """A random spanning tree plus random extra edges, weights in (0.05, 1]."""
    G = nx.Graph()
    G.add_nodes_from(range(n))
    order = rng.permutation(n)
    for k in range(1, n):
        G.add_edge(int(order[k]), int(order[rng.integers(k)]), weight=rng.uniform(0.05, 1.0))
    for i in range(n):
        for j in range(i + 1, n):
            if not G.has_edge(i, j) and rng.random() < p_extra:
                G.add_edge(i, j, weight=rng.uniform(0.05, 1.0))
    return G


# --- information penetration ------------------------------------------------------------


def test_information_penetration_path_of_three():
    A = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=float)
    # degrees 1, 2, 1 and τ = 1: mean(1/2, 2/3, 1/2) = 5/9
    assert information_penetration(A, 1.0) == pytest.approx(5 / 9, rel=1e-14)
    # τ = 2: mean(2/3, 4/5, 2/3)
    assert information_penetration(A, 2.0) == pytest.approx((2 / 3 + 4 / 5 + 2 / 3) / 3)


def test_information_penetration_counts_links_not_weights():
    A = np.array([[0, 0.3, 0], [0.3, 0, 1e-9], [0, 1e-9, 0]])
    assert information_penetration(A, 1.0) == pytest.approx(5 / 9, rel=1e-14)
    assert information_penetration(sp.csr_matrix(A), 1.0) == pytest.approx(5 / 9, rel=1e-14)


def test_information_penetration_small_graphs():
    assert information_penetration(np.zeros((4, 4)), 1.0) == 0.0  # isolated MAPs
    assert information_penetration(np.zeros((0, 0)), 1.0) == 0.0
    K4 = np.ones((4, 4)) - np.eye(4)
    assert information_penetration(K4, 0.5) == pytest.approx(1 - 1 / 2.5)  # d = 3
    star = np.zeros((5, 5))
    star[0, 1:] = star[1:, 0] = 0.7
    # centre: d = 4 → 4/5; leaves: d = 1 → 1/2
    assert information_penetration(star, 1.0) == pytest.approx((4 / 5 + 4 * 0.5) / 5)


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30), tau=st.floats(0.1, 10.0))
def test_information_penetration_vs_networkx_degrees(seed, n, tau):
    rng = np.random.default_rng(seed)
    G = nx.gnp_random_graph(n, 0.2, seed=int(rng.integers(2**31)))
    for u, v in G.edges:
        G[u][v]["weight"] = rng.uniform(0.01, 1.0)
    A = _adj(G, n)
    expect = float(np.mean([1 - 1 / (1 + tau * d) for _, d in G.degree()]))
    assert information_penetration(A, tau) == pytest.approx(expect, rel=1e-12)


# --- Fiedler value -----------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3, 5, 10, 30])
def test_fiedler_closed_forms(n):
    path = _adj(nx.path_graph(n), n)
    assert fiedler_value(path) == pytest.approx(2 * (1 - math.cos(math.pi / n)), rel=1e-9)
    complete = np.ones((n, n)) - np.eye(n)
    assert fiedler_value(complete) == pytest.approx(n, rel=1e-12)
    if n >= 3:  # a star on n ≥ 3 nodes has λ2 = 1 (on 2 nodes it is an edge: λ2 = 2)
        star = _adj(nx.star_graph(n - 1), n)
        assert fiedler_value(star) == pytest.approx(1.0, rel=1e-9)
        cycle = _adj(nx.cycle_graph(n), n)
        assert fiedler_value(cycle) == pytest.approx(2 * (1 - math.cos(2 * math.pi / n)), rel=1e-9)
    assert fiedler_value(0.25 * path) == pytest.approx(
        0.5 * (1 - math.cos(math.pi / n)), rel=1e-9
    )  # weights scale λ2


def test_fiedler_two_nodes_weighted():
    A = np.array([[0.0, 0.3], [0.3, 0.0]])
    assert fiedler_value(A) == pytest.approx(0.6, rel=1e-14)  # eigenvalues 0, 2w


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 30), p=st.floats(0.0, 0.5))
def test_fiedler_vs_networkx_random_connected(seed, n, p):
    rng = np.random.default_rng(seed)
    A = _adj(_random_connected(rng, n, p), n)
    lam2 = fiedler_value(A)
    assert lam2 > 0
    assert lam2 == pytest.approx(_nx_lambda2(A), rel=1e-6, abs=1e-9)
    assert fiedler_value(sp.csr_matrix(A)) == pytest.approx(lam2, rel=1e-9)


@given(seed=st.integers(0, 2**32 - 1), n1=st.integers(1, 10), n2=st.integers(1, 10))
def test_fiedler_exactly_zero_when_disconnected(seed, n1, n2):
    rng = np.random.default_rng(seed)
    G = nx.disjoint_union(_random_connected(rng, n1, 0.5), _random_connected(rng, n2, 0.5))
    A = _adj(G, n1 + n2)
    assert fiedler_value(A) == 0.0
    assert fiedler_value(sp.csr_matrix(A)) == 0.0
    assert n_components(A) == 2


def test_fiedler_trivial_sizes():
    assert fiedler_value(np.zeros((0, 0))) == 0.0
    assert fiedler_value(np.zeros((1, 1))) == 0.0
    assert fiedler_value(np.zeros((3, 3))) == 0.0


def test_fiedler_large_sparse_path():
    # above the dense limit λ2 comes from a sparse solve: closed forms and networkx
    n = 450
    P = sp.csr_matrix(_adj(nx.path_graph(n), n))
    assert fiedler_value(P) == pytest.approx(2 * (1 - math.cos(math.pi / n)), rel=1e-5)
    assert fiedler_value(0.3 * P) == pytest.approx(0.6 * (1 - math.cos(math.pi / n)), rel=1e-5)
    C = sp.csr_matrix(_adj(nx.cycle_graph(n), n))
    assert fiedler_value(C) == pytest.approx(2 * (1 - math.cos(2 * math.pi / n)), rel=1e-5)
    grid = nx.convert_node_labels_to_integers(nx.grid_2d_graph(20, 23))  # P_20 □ P_23
    lam_grid = 2 * (1 - math.cos(math.pi / 23))  # min of the factors' λ2
    assert fiedler_value(sp.csr_matrix(_adj(grid, 460))) == pytest.approx(lam_grid, rel=1e-6)
    rng = np.random.default_rng(1)
    G = _random_connected(rng, n, 4.0 / n)
    A = _adj(G, n)
    expect = nx.algebraic_connectivity(G, weight="weight", method="lanczos", tol=1e-12)
    assert fiedler_value(sp.csr_matrix(A)) == pytest.approx(expect, rel=1e-6)
    assert fiedler_value(A) == pytest.approx(expect, rel=1e-6)


def test_graph_metrics_sparse_path():
    n = 420
    rng = np.random.default_rng(2)
    G = nx.disjoint_union(_random_connected(rng, 400, 0.01), _random_connected(rng, 20, 0.2))
    comps, lam2, lam2_u = graph_metrics(sp.csr_matrix(_adj(G, n)))
    assert (comps, lam2, lam2_u) == (2, 0.0, 0.0)
    G = _random_connected(rng, n, 0.01)
    comps, lam2, lam2_u = graph_metrics(sp.csr_matrix(_adj(G, n)))
    assert comps == 1
    assert lam2 == pytest.approx(
        nx.algebraic_connectivity(G, weight="weight", method="lanczos", tol=1e-12), rel=1e-6
    )
    assert lam2_u == pytest.approx(
        nx.algebraic_connectivity(G, weight=None, method="lanczos", tol=1e-12), rel=1e-6
    )


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 40))
def test_fiedler_of_map_graph_vs_networkx(seed, n):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-35, 35, size=(n, 2))
    A = link_strength(q, Params())
    G = nx.from_numpy_array(A)
    comps, lam2, lam2_u = graph_metrics(A)
    assert comps == nx.number_connected_components(G) == n_components(A)
    if comps > 1:
        assert lam2 == 0.0 and lam2_u == 0.0 and fiedler_value(A) == 0.0
    else:
        assert lam2 == pytest.approx(_nx_lambda2(A), rel=1e-6, abs=1e-9)
        assert fiedler_value(A) == pytest.approx(lam2, rel=1e-9, abs=1e-12)
        B = (A > 0).astype(float)
        assert lam2_u == pytest.approx(_nx_lambda2(B), rel=1e-6, abs=1e-9)
        assert lam2_u >= lam2 - 1e-12  # 0 ≤ a_ij ≤ 1: weighted λ2 ≤ unweighted λ2


def _spec_weights(q: np.ndarray, prm: Params, ref) -> np.ndarray:
    """method.md §2 link strengths of MAPs at q from the scalar oracle, not the production law."""
    n = len(q)
    W = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i != j:
                W[i, j] = ref.link(math.dist(q[i], q[j]), prm)
    return W


def _nx_laplacian_lambda2(W: np.ndarray, weight: str | None = "weight") -> float:
    """λ2 of networkx's Laplacian of the graph W (weight=None: the unweighted one)."""
    lap = nx.laplacian_matrix(nx.from_numpy_array(W), weight=weight).toarray()
    return float(np.linalg.eigvalsh(lap)[1])


def test_fiedler_of_map_graph_components_vs_networkx(ref):
    """MAP graphs, connected and not, against networkx on the SPEC weights (`ref.link`):
    connected, `graph_metrics`' weighted and unweighted λ2 are networkx's; disconnected,
    both are exactly 0 and each component's λ2 (`fiedler_value` of its sub-adjacency) is
    networkx's for that component. So a wrong link strength or Laplacian shows on every
    graph, not only on the connected ones (compact and spread swarms alternate)."""
    prm = Params()
    rng = np.random.default_rng(5)
    seen = {"connected": 0, "disconnected": 0, "components": 0}
    for k in range(60):
        half_m = (12.0, 40.0)[k % 2]
        q = rng.uniform(-half_m, half_m, size=(int(rng.integers(3, 16)), 2))
        A, W = link_strength(q, prm), _spec_weights(q, prm, ref)
        G = nx.from_numpy_array(W)
        comps, lam2, lam2_u = graph_metrics(A)
        assert comps == nx.number_connected_components(G)
        if comps == 1:
            seen["connected"] += 1
            assert lam2 == pytest.approx(_nx_laplacian_lambda2(W), rel=1e-9, abs=1e-12)
            assert lam2_u == pytest.approx(_nx_laplacian_lambda2(W, None), rel=1e-9, abs=1e-12)
            continue
        seen["disconnected"] += 1
        assert lam2 == 0.0 and lam2_u == 0.0
        for c in map(sorted, nx.connected_components(G)):
            sub, W_c = A[np.ix_(c, c)], W[np.ix_(c, c)]
            if len(c) < 2:
                assert fiedler_value(sub) == 0.0
                continue
            seen["components"] += 1
            lam2_c, lam2_c_u = _nx_laplacian_lambda2(W_c), _nx_laplacian_lambda2(W_c, None)
            assert lam2_c > 0.0
            assert fiedler_value(sub) == pytest.approx(lam2_c, rel=1e-9, abs=1e-12)
            assert fiedler_value((sub > 0) * 1.0) == pytest.approx(lam2_c_u, rel=1e-9)
    assert min(seen.values()) >= 25, seen


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sample_against_bruteforce(ref, seed):
    prm = Params(M=500)
    rng = np.random.default_rng(seed)
    q = rng.uniform(-45, 45, size=(30, 2))
    n_users = rng.integers(0, 150, size=30)
    s = sample(1.5, q, 321, n_users, prm)
    deg = ref.degrees_from_positions(q, prm.r)
    assert s.t_s == 1.5
    assert s.coverage == pytest.approx(321 / 500)
    assert s.served_msds == 321
    assert s.alive_maps == 30
    assert s.info_penetration == pytest.approx(float(np.mean(1 - 1 / (1 + deg))), rel=1e-12)
    assert s.overloaded_maps == int(np.sum(n_users > 80))
    dist = np.sqrt(((q[:, None] - q[None]) ** 2).sum(-1))
    W = np.zeros((30, 30))
    for i in range(30):
        for j in range(30):
            if i != j:
                W[i, j] = ref.link(dist[i, j], prm)
    G = nx.from_numpy_array(W)
    assert s.components == nx.number_connected_components(G)
    if s.components == 1:
        assert s.fiedler == pytest.approx(_nx_lambda2(W), rel=1e-6)
    else:
        assert s.fiedler == 0.0 and s.fiedler_unweighted == 0.0


def test_sample_connected_chain_by_hand():
    # a chain of MAPs 10 m apart: a path graph, each link a_ij = α(σ(10)/σ(24))
    prm = Params(M=10)
    q = np.array([[10.0 * k, 0.0] for k in range(4)])
    s = sample(0.0, q, 10, np.zeros(4, dtype=int), prm)
    z = (math.sqrt(11.0) - 1) / (math.sqrt(58.6) - 1)
    a = 0.5 * (1 + math.cos(math.pi * (z - 0.2) / 0.8))
    # links at 20 m too: (σ(20)/σ(24) ≈ 0.81 < 1); 30 m is beyond r
    z20 = (math.sqrt(41.0) - 1) / (math.sqrt(58.6) - 1)
    a20 = 0.5 * (1 + math.cos(math.pi * (z20 - 0.2) / 0.8))
    W = np.zeros((4, 4))
    for i in range(3):
        W[i, i + 1] = W[i + 1, i] = a
    for i in range(2):
        W[i, i + 2] = W[i + 2, i] = a20
    assert s.coverage == 1.0 and s.components == 1
    assert s.info_penetration == pytest.approx((2 * (1 - 1 / 3) + 2 * (1 - 1 / 4)) / 4)
    assert s.fiedler == pytest.approx(_nx_lambda2(W), rel=1e-8)


def test_sample_no_maps():
    s = sample(0.0, np.empty((0, 2)), 0, np.zeros(0, dtype=int), Params())
    assert s.alive_maps == 0 and s.coverage == 0.0 and s.fiedler == 0.0
    assert s.info_penetration == 0.0
