"""The sparse Fiedler path (method.md §2, §10) against dense LAPACK and closed forms.

Above `DENSE_EIG_MAX` MAPs λ2 comes from a grounded-Laplacian factorisation and Lanczos
on L⁺; here it must equal the dense eigenvalue to 1e-9 relative on MAP-like graphs (link
strengths from the law's bump), keep the project's definition for disconnected graphs
(components k > 1 → exactly (k, 0, 0)), and give the same bits on every call.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh
from scipy.spatial import cKDTree

from cosim.core.params import Params
from cosim.swarm.law import link_strength, pair_strength
from cosim.swarm.metrics import (
    DENSE_EIG_MAX,
    dense_graph_metrics,
    fiedler_value,
    graph_metrics,
    sample,
    sparse_graph_metrics,
)

PRM = Params()  # r = 24 m, d = 20 m, γ = 0.2: the paper's link law


def _dense_lambda2(W: np.ndarray) -> float:
    """The oracle: λ2 of diag(W·1) − W from the whole dense spectrum."""
    return float(np.linalg.eigvalsh(np.diag(W.sum(axis=1)) - W)[1])


def _n_components(W: np.ndarray) -> int:
    """Components by plain union-find over the links W > 0 (no scipy)."""
    parent = list(range(len(W)))

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in zip(*np.nonzero(W > 0), strict=True):
        parent[root(int(i))] = root(int(j))
    return len({root(a) for a in range(len(W))})


def _random_geometric(rng: np.random.Generator, n: int, mean_degree: float) -> np.ndarray:
    """n MAPs uniform in a square sized for about `mean_degree` neighbours within r."""
    side_m = math.sqrt(n * math.pi * PRM.r**2 / mean_degree)
    return rng.uniform(0.0, side_m, size=(n, 2))


def _lattice(n: int, spacing_m: float = 20.0, jitter_m: float = 2.0, seed: int = 0):
    """A formed swarm: n MAPs on a hexagonal lattice, spacing d, jittered by ±jitter_m."""
    cols = math.ceil(math.sqrt(n * 2.0 / math.sqrt(3.0)))
    k = np.arange(n)
    row, col = k // cols, k % cols
    x = col * spacing_m + (row % 2) * spacing_m / 2
    y = row * spacing_m * math.sqrt(3.0) / 2
    jitter = np.random.default_rng(seed).uniform(-jitter_m, jitter_m, size=(n, 2))
    return np.column_stack([x, y]) + jitter


def _path(n: int, weight: float = 1.0) -> sp.csr_matrix:
    i = np.arange(n - 1)
    return sp.csr_matrix((np.full(n - 1, weight), (i, i + 1)), shape=(n, n))


def _symmetric(upper: sp.csr_matrix) -> sp.csr_matrix:
    return (upper + upper.T).tocsr()


def _rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


# --- sparse = dense -----------------------------------------------------------------------


@pytest.mark.parametrize("n", [30, 120, DENSE_EIG_MAX + 1, 350, 500])
def test_sparse_equals_dense_on_random_geometric_graphs(n):
    """Random MAP swarms of several densities (connected and not): the sparse path's
    components and both λ2 equal the dense spectrum's, to 1e-9 relative."""
    rng = np.random.default_rng(n)
    seen = {"connected": 0, "disconnected": 0}
    for mean_degree in (5.0, 9.0, 14.0, 20.0, 30.0):
        W = link_strength(_random_geometric(rng, n, mean_degree), PRM)
        comps, lam2, lam2_u = sparse_graph_metrics(sp.csr_matrix(W))
        assert comps == _n_components(W)
        if comps > 1:
            seen["disconnected"] += 1
            assert (lam2, lam2_u) == (0.0, 0.0)
            continue
        seen["connected"] += 1
        assert _rel(lam2, _dense_lambda2(W)) < 1e-9
        assert _rel(lam2_u, _dense_lambda2((W > 0) * 1.0)) < 1e-9
        assert graph_metrics(W) == pytest.approx((1, lam2, lam2_u), rel=1e-9)  # either path
    assert min(seen.values()) >= 1, seen


def test_sparse_equals_dense_on_formed_lattices():
    """Jittered hexagonal swarms (spacing d, r = 1.2 d: six links of a ≈ 0.13 each)."""
    for n, jitter_m in [(100, 1.0), (300, 2.0), (500, 3.0)]:
        W = link_strength(_lattice(n, jitter_m=jitter_m, seed=n), PRM)
        comps, lam2, lam2_u = sparse_graph_metrics(sp.csr_matrix(W))
        assert comps == 1
        assert _rel(lam2, _dense_lambda2(W)) < 1e-9
        assert _rel(lam2_u, _dense_lambda2((W > 0) * 1.0)) < 1e-9


def test_dense_and_sparse_agree_across_the_threshold():
    """`graph_metrics` just below (dense LAPACK) and just above (sparse) DENSE_EIG_MAX."""
    for n in (DENSE_EIG_MAX - 1, DENSE_EIG_MAX, DENSE_EIG_MAX + 1, DENSE_EIG_MAX + 2):
        W = link_strength(_lattice(n, seed=n), PRM)
        dense, chosen = dense_graph_metrics(W), graph_metrics(sp.csr_matrix(W))
        assert chosen[0] == dense[0] == 1
        assert _rel(chosen[1], dense[1]) < 1e-9 and _rel(chosen[2], dense[2]) < 1e-9


# --- the project's definitions ------------------------------------------------------------


def test_disconnected_is_exactly_zero_with_its_component_count():
    """Two formed swarms out of range of each other plus one lone MAP: 3 components and
    λ2 = 0 exactly (not a tiny eigenvalue), on the sparse path and through `sample`."""
    a = _lattice(300, seed=1)
    b = _lattice(200, seed=2) + np.array([a[:, 0].max() + 3 * PRM.r, 0.0])
    lone = np.array([[-5 * PRM.r, -5 * PRM.r]])
    q = np.vstack([a, b, lone])
    W = link_strength(q, PRM)
    assert (_n_components(W), len(q)) == (3, 501)
    assert graph_metrics(sp.csr_matrix(W)) == (3, 0.0, 0.0)
    assert graph_metrics(W) == (3, 0.0, 0.0)
    assert fiedler_value(sp.csr_matrix(W)) == 0.0
    s = sample(0.0, q, 0, np.zeros(len(q), dtype=int), PRM)
    assert (s.components, s.fiedler, s.fiedler_unweighted, s.alive_maps) == (3, 0.0, 0.0, 501)
    # each swarm alone is connected, and its λ2 is the dense one
    for part in (a, b):
        Wp = link_strength(part, PRM)
        comps, lam2, _ = graph_metrics(sp.csr_matrix(Wp))
        assert comps == 1 and _rel(lam2, _dense_lambda2(Wp)) < 1e-9


def test_tiny_swarms_keep_their_definitions():
    """0 MAPs: (0, 0, 0); 1 MAP: (1, 0, 0); 2 MAPs: λ2 = 2·a_12 if linked, else (2, 0, 0)."""
    assert graph_metrics(np.zeros((0, 0))) == (0, 0.0, 0.0)
    assert graph_metrics(np.zeros((1, 1))) == (1, 0.0, 0.0)
    assert graph_metrics(sp.csr_matrix((1, 1))) == (1, 0.0, 0.0)
    linked = link_strength(np.array([[0.0, 0.0], [15.0, 0.0]]), PRM)
    comps, lam2, lam2_u = graph_metrics(linked)
    assert comps == 1
    assert lam2 == pytest.approx(2 * linked[0, 1], rel=1e-12) and lam2_u == pytest.approx(2.0)
    apart = link_strength(np.array([[0.0, 0.0], [30.0, 0.0]]), PRM)
    assert graph_metrics(apart) == (2, 0.0, 0.0)
    assert graph_metrics(sp.csr_matrix(apart)) == (2, 0.0, 0.0)


# --- closed forms -------------------------------------------------------------------------


@pytest.mark.parametrize("n", [DENSE_EIG_MAX + 1, 600, 2000])
def test_path_and_ring_closed_forms(n):
    """Path of n unit links: λ2 = 2 − 2cos(π/n) = 4 sin²(π/2n); ring: 4 sin²(π/n). Weights
    scale λ2 (0.3 · path). Written without cancellation, so 1e-9 is the solver's error."""
    path_lam2 = 4 * math.sin(math.pi / (2 * n)) ** 2
    ring_lam2 = 4 * math.sin(math.pi / n) ** 2
    path = _symmetric(_path(n))
    ring = _symmetric(_path(n) + sp.csr_matrix(([1.0], ([0], [n - 1])), shape=(n, n)))
    assert _rel(fiedler_value(path), path_lam2) < 1e-9
    assert _rel(fiedler_value(ring), ring_lam2) < 1e-9
    assert _rel(fiedler_value(0.3 * path), 0.3 * path_lam2) < 1e-9
    comps, lam2, lam2_u = graph_metrics(0.3 * ring)
    assert comps == 1
    assert _rel(lam2, 0.3 * ring_lam2) < 1e-9 and _rel(lam2_u, ring_lam2) < 1e-9


# --- large swarms and determinism ---------------------------------------------------------


def test_big_lattice_runs_and_is_positive():
    """3 000 MAPs in formation: connected, λ2 > 0, weighted below unweighted (a_ij ≤ 1),
    and equal to an independent solve (ARPACK shift-invert on L itself, as before)."""
    q = _lattice(3000, seed=3)
    i, j = np.array(sorted(cKDTree(q).query_pairs(PRM.r))).T
    i, j = np.r_[i, j], np.r_[j, i]
    s = sample(0.0, q, 0, np.zeros(3000, dtype=int), PRM, pairs=(i, j))
    assert s.components == 1 and s.alive_maps == 3000
    assert 0.0 < s.fiedler < s.fiedler_unweighted
    a = pair_strength(np.hypot(*(q[i] - q[j]).T), PRM)
    W = sp.csr_matrix((a, (i, j)), shape=(3000, 3000))
    lap = (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsc()
    v0 = np.cos(np.arange(3000.0))
    vals = eigsh(lap, k=2, sigma=-1e-3, v0=v0, tol=0.0, return_eigenvectors=False)
    assert _rel(s.fiedler, float(np.sort(vals)[1])) < 1e-9


def test_sample_sparse_path_against_dense_oracle():
    """`sample` above DENSE_EIG_MAX (KD-tree pairs, and the kernel's candidate pairs with
    extras beyond r) equals the dense computation: info penetration, components, λ2."""
    rng = np.random.default_rng(9)
    q = _lattice(400, jitter_m=4.0, seed=9)
    W = link_strength(q, PRM)
    deg = np.count_nonzero(W > 0, axis=1)
    cand = np.array(sorted(cKDTree(q).query_pairs(PRM.r + 2.0))).T  # a superset (skin 2 m)
    pairs = (np.r_[cand[0], cand[1]], np.r_[cand[1], cand[0]])
    n_users = rng.integers(0, 150, size=400)
    for s in (sample(1.0, q, 7, n_users, PRM), sample(1.0, q, 7, n_users, PRM, pairs=pairs)):
        assert s.info_penetration == pytest.approx(np.mean(1 - 1 / (1 + PRM.tau * deg)), 1e-12)
        assert s.components == _n_components(W) == 1
        assert _rel(s.fiedler, _dense_lambda2(W)) < 1e-9
        assert _rel(s.fiedler_unweighted, _dense_lambda2((W > 0) * 1.0)) < 1e-9
        assert s.overloaded_maps == int(np.sum(n_users > PRM.n_max))


def test_same_graph_same_bits():
    """λ2 is a pure function of the graph: the same bits on repeated calls, whatever was
    solved in between (the Lanczos start is fixed, not ARPACK's random one)."""
    graphs = [sp.csr_matrix(link_strength(_lattice(n, seed=n), PRM)) for n in (300, 700)]
    graphs.append(
        sp.csr_matrix(link_strength(_random_geometric(np.random.default_rng(4), 600, 25.0), PRM))
    )
    first = [graph_metrics(S) for S in graphs]
    assert all(c == 1 for c, _, _ in first)
    for _ in range(3):
        for S, expect in zip(reversed(graphs), reversed(first), strict=True):
            assert graph_metrics(S.copy()) == expect  # exact equality: bits
