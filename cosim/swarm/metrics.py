"""The paper's metrics (method.md §10): coverage, information penetration, Fiedler value."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.linalg.lapack import dsyevr
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import LinearOperator, SuperLU, eigsh, splu

from cosim.core.params import Params
from cosim.core.types import Sample
from cosim.swarm.grid import neighbor_pairs, sq_norm
from cosim.swarm.law import dense_adjacency, pair_strength

#: Up to this many MAPs λ2 comes from dense LAPACK: O(L³) but little overhead, faster up
#: to ~220 connected MAPs (benchmarks/bench_fiedler.py); above it from a sparse solve.
DENSE_EIG_MAX = 220
#: Lanczos on L⁺ stops at a residual ‖L⁺v − μv‖ ≤ LANCZOS_TOL·μ; λ2's error is about the
#: residual squared over the spectral gap: ≤ 1e-14 relative measured (tests, benchmark).
LANCZOS_TOL = 1e-8
LANCZOS_NCV = 10  # Lanczos basis size: 11–16 solves per λ2 on MAP graphs of 300–10 000

Adjacency = np.ndarray | sp.spmatrix | sp.sparray


def degrees(A: Adjacency) -> np.ndarray:
    """d_i = #{j : a_ij > 0}: the neighbour count the information metric uses."""
    if isinstance(A, np.ndarray):
        return np.count_nonzero(A > 0, axis=1)
    return np.asarray((sp.csr_matrix(A) > 0).sum(axis=1)).ravel()


def information_penetration(A: Adjacency, tau: float) -> float:
    """mean_i (1 − 1/(1 + τ d_i)): the N-intertwined steady-state upper bound."""
    d = degrees(A)
    if len(d) == 0:
        return 0.0
    return float(np.mean(1.0 - 1.0 / (1.0 + tau * d)))


def n_components(A: Adjacency) -> int:
    """Number of connected components of the graph a_ij > 0."""
    if A.shape[0] == 0:
        return 0
    return int(connected_components(sp.csr_matrix(A > 0), directed=False)[0])


def fiedler_value(A: Adjacency) -> float:
    """λ2 of the weighted Laplacian diag(A·1) − A; exactly 0 when disconnected (method.md §2)."""
    n = A.shape[0]
    if n < 2 or n_components(A) > 1:
        return 0.0
    if n <= DENSE_EIG_MAX:
        W = A.toarray() if sp.issparse(A) else np.asarray(A, dtype=float)
        return float(np.linalg.eigvalsh(np.diag(W.sum(axis=1)) - W)[1])
    return sparse_fiedler(sp.csr_matrix(A, dtype=float))


def laplacian(S: sp.csr_matrix) -> sp.csc_matrix:
    """Weighted Laplacian diag(S·1) − S of a sparse adjacency, CSC for the factorisation."""
    return (sp.diags(np.asarray(S.sum(axis=1)).ravel()) - S).tocsc()


def grounded_factor(lap: sp.csc_matrix) -> SuperLU:
    """Factor the Laplacian without its last row and column (positive definite exactly
    when the graph is connected): symmetric fill-reducing order, no pivoting, so in
    effect a Cholesky, deterministic."""
    n = lap.shape[0]
    grounded = lap[: n - 1, : n - 1].tocsc()
    return splu(
        grounded,
        permc_spec="MMD_AT_PLUS_A",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )


def pseudo_inverse(lap: sp.csc_matrix) -> LinearOperator:
    """x ↦ L⁺x of a connected graph's Laplacian: solve with the last node grounded, then
    centre (for b ⊥ 1 the grounded solution solves L y = b; centring makes it L⁺b)."""
    n = lap.shape[0]
    lu = grounded_factor(lap)

    def apply(x: np.ndarray) -> np.ndarray:
        x = np.ravel(x)
        y = np.zeros(n)
        y[: n - 1] = lu.solve(x[: n - 1] - x.mean())
        return y - y.mean()

    return LinearOperator((n, n), matvec=apply, dtype=float)


def start_vector(n: int) -> np.ndarray:
    """A fixed Lanczos start, orthogonal to 1 (a Weyl sequence: no RNG, same bits on every
    call and every numpy), so λ2 is a pure function of the graph."""
    v = (np.arange(1, n + 1) * 0.6180339887498949) % 1.0
    return v - v.mean()


def sparse_fiedler(S: sp.csr_matrix) -> float:
    """λ2 of a connected graph: 1/μ for the largest eigenvalue μ of L⁺ (Lanczos, ARPACK),
    where λ2 is the best separated and the constant vector is excluded by construction."""
    n = S.shape[0]
    if n <= LANCZOS_NCV:  # ARPACK needs a basis smaller than n: tiny graphs go dense
        return smallest_two(S.toarray())[1]
    mu = eigsh(
        pseudo_inverse(laplacian(S)),
        k=1,
        which="LA",
        v0=start_vector(n),
        ncv=LANCZOS_NCV,
        tol=LANCZOS_TOL,
        return_eigenvectors=False,
    )
    return 1.0 / float(mu[0])


def coverage(served: int, m_total: int) -> float:
    """Fraction of all MSDs that are served."""
    return served / m_total if m_total else 0.0


def adjacency_from_pairs(
    q: np.ndarray, i: np.ndarray, j: np.ndarray, params: Params
) -> np.ndarray | sp.csr_matrix:
    """Link strengths a_ij from candidate pairs (a superset of the neighbours is fine):
    dense for small swarms, sparse above DENSE_EIG_MAX."""
    n = len(q)
    w = pair_strength(np.sqrt(sq_norm(q[j] - q[i])), params)
    keep = w > 0
    if n <= DENSE_EIG_MAX:
        A = np.zeros((n, n))
        A[i[keep], j[keep]] = w[keep]
        return A
    return sp.csr_matrix((w[keep], (i[keep], j[keep])), shape=(n, n))


def sparse_adjacency(q: np.ndarray, params: Params) -> np.ndarray | sp.csr_matrix:
    """Link strengths a_ij of MAPs at q (KD-tree pairs, no L² scan)."""
    if len(q) == 0:
        return np.zeros((0, 0))
    i, j = neighbor_pairs(q, params.r, sort=False)
    return adjacency_from_pairs(q, i, j, params)


def smallest_two(A: np.ndarray) -> tuple[float, float]:
    """(λ1, λ2) of the Laplacian of a dense adjacency: LAPACK dsyevr asked for two values
    only (a quarter faster than the whole spectrum at the paper's 80 MAPs)."""
    lap = np.diag(A.sum(axis=1)) - A
    values, _, found, _, info = dsyevr(lap, compute_v=0, range="I", il=1, iu=2, overwrite_a=1)
    if info != 0 or found != 2:  # not seen: fall back to the whole spectrum
        values = np.linalg.eigvalsh(np.diag(A.sum(axis=1)) - A)
    return float(values[0]), float(values[1])


#: An unweighted Laplacian eigenvalue below this is zero: for a connected graph on
#: n ≤ DENSE_EIG_MAX nodes λ2 ≥ 4/(n·diameter) ≥ 4/n² ≈ 8e-5 (Mohar), while eigvalsh
#: errs by ~n·1e-16·max degree.
ZERO_EIG = 1e-9


def graph_metrics(A: Adjacency) -> tuple[int, float, float]:
    """(components, weighted λ2, unweighted λ2): dense LAPACK up to DENSE_EIG_MAX MAPs,
    sparse above; both exactly (k, 0, 0) for a graph of k > 1 components."""
    n = A.shape[0]
    if n < 2:
        return n, 0.0, 0.0
    if n > DENSE_EIG_MAX:
        return sparse_graph_metrics(sp.csr_matrix(A, dtype=float))
    return dense_graph_metrics(A.toarray() if sp.issparse(A) else A)


def dense_graph_metrics(A: np.ndarray) -> tuple[int, float, float]:
    """`graph_metrics` of a small dense adjacency: two LAPACK calls, components counted
    only when the unweighted λ2 says the graph is disconnected."""
    binary = (A > 0).astype(float)
    lam2_unweighted = smallest_two(binary)[1]
    if lam2_unweighted < ZERO_EIG:  # a second zero eigenvalue: disconnected
        return max(2, n_components(binary)), 0.0, 0.0
    return 1, smallest_two(np.asarray(A, dtype=float))[1], lam2_unweighted


def sparse_graph_metrics(S: sp.csr_matrix) -> tuple[int, float, float]:
    """`graph_metrics` of a large sparse adjacency: components in O(links), then one
    factorisation and Lanczos run per λ2, only when connected."""
    binary = (S > 0).astype(float)
    comps = int(connected_components(binary, directed=False)[0])
    if comps > 1:
        return comps, 0.0, 0.0
    return 1, sparse_fiedler(S), sparse_fiedler(binary)


def sample(
    t_s: float,
    q_alive: np.ndarray,
    served: int,
    n_users: np.ndarray,
    params: Params,
    pairs: tuple[np.ndarray, np.ndarray] | None = None,
) -> Sample:
    """All metrics for the alive MAPs at q_alive and the given matching outcome.

    `pairs` may pass candidate MAP pairs (any superset of the neighbours) to skip the
    KD-tree query.
    """
    if len(q_alive) <= DENSE_EIG_MAX:  # every pair in one compiled pass
        A = dense_adjacency(np.ascontiguousarray(q_alive, dtype=np.float64), params.law_record)
    elif pairs is None:
        A = sparse_adjacency(q_alive, params)
    else:
        A = adjacency_from_pairs(q_alive, *pairs, params)
    comps, lam2, lam2_unweighted = graph_metrics(A)
    return Sample(
        t_s=t_s,
        coverage=coverage(served, params.M),
        info_penetration=information_penetration(A, params.tau),
        fiedler=lam2,
        alive_maps=len(q_alive),
        fiedler_unweighted=lam2_unweighted,
        components=comps,
        served_msds=served,
        overloaded_maps=int(np.count_nonzero(n_users > params.n_max)),
    )
