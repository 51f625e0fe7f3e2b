"""The paper's flocking control law as pure, vectorised functions (SPEC §1, §2, §5).

State in, accelerations out: no simulator, no MAVLink, no I/O. Pair terms are evaluated
over arrays of (i, j) neighbour pairs so the same code serves the exact kernel (pairs
from a KD-tree) and the co-simulation (pairs from each MAP's received neighbour table).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from cosim import jit
from cosim.nearest import as_complex, sq_norm
from cosim.params import Params


def sigma_norm(x: np.ndarray | float, eps: float, axis: int | None = None) -> np.ndarray:
    """σ-norm (sqrt(1 + ε‖x‖²) − 1)/ε: a norm differentiable at 0.

    With `axis=None` x holds scalars (distances) and the result is elementwise;
    pass `axis=-1` to treat the last axis as vector components.
    """
    x = np.asarray(x, dtype=float)
    sq = x * x if axis is None else np.sum(x * x, axis=axis)
    return (np.sqrt(1.0 + eps * sq) - 1.0) / eps


def bump(z: np.ndarray | float, z1: float, z0: float = 1.0) -> np.ndarray:
    """Bump α_{z1,z0}(z): 1 below z1, a cosine fall to 0 at z0, 0 beyond (SPEC §1).

    Defined for z ≥ 0; a clipped cosine, so it costs no boolean indexing in the hot path.
    """
    z = np.asarray(z, dtype=float)
    if z0 <= z1:  # no cosine ramp left (γ = 1): a step, 1 below z0 and 0 from it on
        return np.where(z < z0, 1.0, 0.0)
    t = np.minimum(np.maximum((z - z1) / (z0 - z1), 0.0), 1.0)
    out = np.cos(np.pi * t)
    out += 1.0
    out *= 0.5
    return out


def phi(z: np.ndarray | float, a: float, b: float) -> np.ndarray:
    """Uneven sigmoid φ(z) = ½[(a+b)σ₁(z+c) + (a−b)], c = |a−b|/√(4ab)."""
    z = np.asarray(z, dtype=float)
    c = abs(a - b) / np.sqrt(4.0 * a * b)
    zc = z + c
    return 0.5 * ((a + b) * zc / np.sqrt(1.0 + zc * zc) + (a - b))


def neighbor_pairs(q: np.ndarray, r: float, sort: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Directed pairs (i, j), i ≠ j, with ‖q_i − q_j‖ ≤ r (KD-tree, no L² scan).

    Sorted by (i, j) unless `sort=False` (the hot path only sums over them).
    """
    und = cKDTree(q).query_pairs(r, output_type="ndarray")
    i = np.concatenate([und[:, 0], und[:, 1]])
    j = np.concatenate([und[:, 1], und[:, 0]])
    if not sort:
        return i, j
    order = np.lexsort((j, i))
    return i[order], j[order]


def law_constants(params: Params) -> tuple[float, float, float]:
    """(‖r‖_σ, ‖d‖_σ, ‖N_max‖_σ): the σ-norms the law divides by (cached on params)."""
    return params.sigma_consts


def pair_strength(dist_m: np.ndarray, params: Params) -> np.ndarray:
    """Link strength a_ij = α_{γ,1}(‖q_i − q_j‖_σ / ‖r‖_σ) for given distances (SPEC §2)."""
    return bump(sigma_norm(dist_m, params.eps) / law_constants(params)[0], params.gamma)


def link_strength(q: np.ndarray, params: Params) -> np.ndarray:
    """Dense L×L link-strength matrix A with zero diagonal (SPEC §2)."""
    q = np.asarray(q, dtype=float)
    i, j = neighbor_pairs(q, params.r)
    A = np.zeros((len(q), len(q)))
    A[i, j] = pair_strength(np.linalg.norm(q[j] - q[i], axis=1), params)
    return A


def pair_force(z_sigma: np.ndarray, params: Params) -> np.ndarray:
    """Ψ(z) = α_{γ,1}(z/‖r‖_σ)·φ(z − ‖d‖_σ); clipped at 0 for the repulsive reading."""
    r_sigma, d_sigma, _ = law_constants(params)
    return _psi(z_sigma, bump(z_sigma / r_sigma, params.gamma), d_sigma, params)


def _psi(z_sigma: np.ndarray, a_ij: np.ndarray, d_sigma: float, params: Params) -> np.ndarray:
    """Ψ given the already computed bump a_ij = α_{γ,1}(z/‖r‖_σ)."""
    zd = z_sigma - d_sigma
    if params.a == params.b:  # c = 0: φ(z) = a·z/√(1+z²), the paper's case, fewer calls
        psi = (params.a * a_ij) * zd / np.sqrt(1.0 + zd * zd)
    else:
        psi = a_ij * phi(zd, params.a, params.b)
    return np.minimum(psi, 0.0) if params.pair_force == "repulsive" else psi


def load_term(n_users_j: np.ndarray, params: Params) -> np.ndarray:
    """a(1 − α_{0,1}(‖(N_u^j − N_max)⁺‖_σ / ‖N_max‖_σ)): pull toward overloaded neighbours."""
    excess = np.maximum(np.asarray(n_users_j, dtype=float) - params.n_max, 0.0)
    ratio = sigma_norm(excess, params.eps) / law_constants(params)[2]
    return params.a * (1.0 - bump(ratio, 0.0))


def pair_accel(dq: np.ndarray, dp: np.ndarray, n_users_j: np.ndarray, params: Params) -> np.ndarray:
    """Per-pair contribution to u_i from neighbour j: gradient, load and consensus terms.

    `dq` = q_j − q_i and `dp` = p_j − p_i (P×2), `n_users_j` the user count of j (P);
    every pair is taken as a neighbour (‖dq‖ ≤ r).
    """
    out = pair_accel_c(as_complex(dq), as_complex(dp), np.asarray(n_users_j), None, params)
    return np.stack([out.real, out.imag], axis=1)


def pair_accel_c(
    dq: np.ndarray,
    dp: np.ndarray,
    n_users_j: np.ndarray,
    neighbor: np.ndarray | None,
    params: Params,
) -> np.ndarray:
    """`pair_accel` on complex positions (x + iy): half the numpy calls of the hot path.

    `neighbor` masks pairs with ‖dq‖ ≤ r when the pairs are a superset (Verlet list);
    beyond r every term but the load term vanishes exactly, so only that one is masked.
    """
    r_sigma, d_sigma, _ = params.sigma_consts
    sq = dq.real * dq.real + dq.imag * dq.imag
    root = np.sqrt(1.0 + params.eps * sq)
    z_sigma = (root - 1.0) / params.eps
    a_ij = bump(z_sigma / r_sigma, params.gamma)
    gradient = _psi(z_sigma, a_ij, d_sigma, params)
    overloaded = n_users_j > params.n_max
    if neighbor is not None:
        overloaded &= neighbor
    loaded = np.flatnonzero(overloaded)  # the load term is exactly 0 elsewhere
    if len(loaded):
        gradient[loaded] += load_term(n_users_j[loaded], params)
    return (gradient / root) * dq + a_ij * dp


def sum_by_row(i: np.ndarray, values: np.ndarray, n_rows: int) -> np.ndarray:
    """Sum complex per-pair values into n_rows complex sums by row index i (no loop)."""
    return np.bincount(i, weights=values.real, minlength=n_rows) + 1j * np.bincount(
        i, weights=values.imag, minlength=n_rows
    )


def nearest_center(q: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Goal C_i*: the cluster centre nearest to each MAP (SPEC §4), L×2."""
    qc, cc = as_complex(q), as_complex(centers)
    return np.stack([*_split(_nearest_center_c(qc, cc))], axis=1)


def _nearest_center_c(qc: np.ndarray, cc: np.ndarray) -> np.ndarray:
    """Nearest centre of each complex position."""
    diff = qc[:, None] - cc[None, :]
    return cc[np.argmin(diff.real * diff.real + diff.imag * diff.imag, axis=1)]


def _split(zc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return zc.real, zc.imag


def navigation(q: np.ndarray, p: np.ndarray, centers: np.ndarray, params: Params) -> np.ndarray:
    """h_i = c1 (C_i* − q_i) − c2 p_i: steer toward the nearest centre, damp velocity."""
    h = _navigation_c(as_complex(q), as_complex(p), as_complex(centers), params)
    return np.stack([h.real, h.imag], axis=1)


def _navigation_c(qc: np.ndarray, pc: np.ndarray, cc: np.ndarray, params: Params) -> np.ndarray:
    return params.c1 * (_nearest_center_c(qc, cc) - qc) - params.c2 * pc


def control_input(
    q: np.ndarray,
    p: np.ndarray,
    n_users: np.ndarray,
    centers: np.ndarray,
    params: Params,
) -> np.ndarray:
    """u = f + g + h for every MAP, each seeing its neighbours exactly (L×2)."""
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    i, j = neighbor_pairs(q, params.r, sort=False)
    u = control_from_pairs(q, np.asarray(p, dtype=float), n_users, centers, i, j, None, params)
    return np.stack([u.real, u.imag], axis=1)


def control_from_pairs(
    q: np.ndarray,
    p: np.ndarray,
    n_users: np.ndarray,
    centers: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    neighbor: np.ndarray | None,
    params: Params,
) -> np.ndarray:
    """u (complex, one per MAP) from directed pairs (i, j) and, if they are a superset
    of the neighbours, the mask of true neighbours."""
    qc, pc = as_complex(q), as_complex(p)
    n_users = np.asarray(n_users)
    pair = pair_accel_c(qc[j] - qc[i], pc[j] - pc[i], n_users[j], neighbor, params)
    return sum_by_row(i, pair, len(qc)) + _navigation_c(qc, pc, as_complex(centers), params)


class PairTracker:
    """Directed MAP pairs within r + skin, re-queried (from a uniform grid) only after
    some MAP travelled more than skin/2: always a superset of the neighbour pairs."""

    def __init__(self, r_m: float, skin_m: float = 2.0) -> None:
        self.r_m = r_m
        self.skin_m = skin_m
        self.rebuilds = 0
        self._q_ref: np.ndarray | None = None
        self._pairs = (np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp))

    def pairs(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(i, j, neighbour mask ‖q_i − q_j‖ ≤ r) for the current positions."""
        i, j = self.candidates(q)
        return i, j, sq_norm(q[j] - q[i]) <= self.r_m * self.r_m

    def candidates(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(i, j) of every pair within r + skin and maybe some beyond, sorted by (i, j)."""
        if self._stale(q):
            # sorted by (i, j): sums then run in the order the co-simulation's tables use
            q = np.ascontiguousarray(q, dtype=np.float64)
            cand, _ = jit.candidate_matrix(q, q, self.r_m + self.skin_m)  # a grid, no KD-tree
            real = (cand < len(q)) & (cand != np.arange(len(q))[:, None])
            self._pairs = (np.nonzero(real)[0], cand[real])
            self._q_ref = q.copy()
            self.rebuilds += 1
        return self._pairs

    def _stale(self, q: np.ndarray) -> bool:
        if self._q_ref is None or len(q) != len(self._q_ref):
            return True
        return jit.max_distance(q, self._q_ref) > 0.5 * self.skin_m


def zoh_step(
    q: np.ndarray, p: np.ndarray, u: np.ndarray, ts: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold step of the double integrator q̇ = p, ṗ = u (SPEC §6)."""
    return q + ts * p + 0.5 * ts * ts * u, p + ts * u
