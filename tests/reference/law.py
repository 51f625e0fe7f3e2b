"""numpy reference of the control law and Lloyd's update: the compiled code's bit-for-bit oracle.

This is the vectorised numpy form the package used before its hot loops were compiled
(`cosim.swarm.law`, `cosim.swarm.clustering`). It does the same floating-point
operations in the same order, so the tests hold the compiled functions equal to it
bit for bit; `tests/conftest.py` holds both to the method's scalar formulas.
"""

from __future__ import annotations

import numpy as np

from cosim.core.params import Params


def as_complex(v: np.ndarray) -> np.ndarray:
    """View an N×2 float array as N complex numbers x + iy (copies only if needed)."""
    v = np.ascontiguousarray(v, dtype=np.float64).reshape(-1, 2)
    return v.view(np.complex128).ravel()


def sigma_norm(x: np.ndarray | float, eps: float, axis: int | None = None) -> np.ndarray:
    """σ-norm (sqrt(1 + ε‖x‖²) − 1)/ε, elementwise or along `axis`."""
    x = np.asarray(x, dtype=float)
    sq = x * x if axis is None else np.sum(x * x, axis=axis)
    return (np.sqrt(1.0 + eps * sq) - 1.0) / eps


def bump(z: np.ndarray | float, z1: float, z0: float = 1.0) -> np.ndarray:
    """Bump α_{z1,z0}(z) as a clipped cosine."""
    z = np.asarray(z, dtype=float)
    if z0 <= z1:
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


def pair_strength(dist_m: np.ndarray, params: Params) -> np.ndarray:
    """a_ij of given distances."""
    return bump(sigma_norm(dist_m, params.eps) / params.sigma_consts[0], params.gamma)


def _psi(z_sigma: np.ndarray, a_ij: np.ndarray, d_sigma: float, params: Params) -> np.ndarray:
    zd = z_sigma - d_sigma
    if params.a == params.b:
        psi = (params.a * a_ij) * zd / np.sqrt(1.0 + zd * zd)
    else:
        psi = a_ij * phi(zd, params.a, params.b)
    return np.minimum(psi, 0.0) if params.pair_force == "repulsive" else psi


def pair_force(z_sigma: np.ndarray, params: Params) -> np.ndarray:
    """Ψ(z) of σ-distances."""
    r_sigma, d_sigma, _ = params.sigma_consts
    return _psi(z_sigma, bump(z_sigma / r_sigma, params.gamma), d_sigma, params)


def load_term(n_users_j: np.ndarray, params: Params) -> np.ndarray:
    """a(1 − α_{0,1}(‖(N_u^j − N_max)⁺‖_σ / ‖N_max‖_σ))."""
    excess = np.maximum(np.asarray(n_users_j, dtype=float) - params.n_max, 0.0)
    ratio = sigma_norm(excess, params.eps) / params.sigma_consts[2]
    return params.a * (1.0 - bump(ratio, 0.0))


def pair_accel_c(dq, dp, n_users_j, neighbor, params: Params) -> np.ndarray:
    """Per-pair contribution to u_i on complex positions; `neighbor` masks the load term
    to pairs within r when the pairs are a superset (a Verlet list)."""
    r_sigma, d_sigma, _ = params.sigma_consts
    sq = dq.real * dq.real + dq.imag * dq.imag
    root = np.sqrt(1.0 + params.eps * sq)
    z_sigma = (root - 1.0) / params.eps
    a_ij = bump(z_sigma / r_sigma, params.gamma)
    gradient = _psi(z_sigma, a_ij, d_sigma, params)
    overloaded = n_users_j > params.n_max
    if neighbor is not None:
        overloaded &= neighbor
    loaded = np.flatnonzero(overloaded)
    if len(loaded):
        gradient[loaded] += load_term(n_users_j[loaded], params)
    return (gradient / root) * dq + a_ij * dp


def sum_by_row(i: np.ndarray, values: np.ndarray, n_rows: int) -> np.ndarray:
    """Sum complex per-pair values by row index i (bincount: index order)."""
    return np.bincount(i, weights=values.real, minlength=n_rows) + 1j * np.bincount(
        i, weights=values.imag, minlength=n_rows
    )


def _nearest_center_c(qc: np.ndarray, cc: np.ndarray) -> np.ndarray:
    diff = qc[:, None] - cc[None, :]
    return cc[np.argmin(diff.real * diff.real + diff.imag * diff.imag, axis=1)]


def navigation_c(qc: np.ndarray, pc: np.ndarray, cc: np.ndarray, params: Params) -> np.ndarray:
    """h = c1 (C* − q) − c2 p toward the nearest centre."""
    return params.c1 * (_nearest_center_c(qc, cc) - qc) - params.c2 * pc


def control_from_pairs(q, p, n_users, centers, i, j, neighbor, params: Params) -> np.ndarray:
    """u (complex, one per MAP) from directed pairs (i, j) sorted by i."""
    qc, pc = as_complex(q), as_complex(p)
    n_users = np.asarray(n_users)
    pair = pair_accel_c(qc[j] - qc[i], pc[j] - pc[i], n_users[j], neighbor, params)
    return sum_by_row(i, pair, len(qc)) + navigation_c(qc, pc, as_complex(centers), params)


def nearest_label(y: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Index of the nearest centre of each point (ties: lowest index)."""
    dx = y[:, 0, None] - centers[None, :, 0]
    dy = y[:, 1, None] - centers[None, :, 1]
    return np.argmin(dx * dx + dy * dy, axis=1)


def lloyd(y: np.ndarray, centers: np.ndarray, iters: int = 1) -> np.ndarray:
    """`iters` Lloyd iterations from `centers`; an empty cluster keeps its centre."""
    k = len(centers)
    for _ in range(iters):
        label = nearest_label(y, centers)
        counts = np.bincount(label, minlength=k)
        sx = np.bincount(label, weights=y[:, 0], minlength=k)
        sy = np.bincount(label, weights=y[:, 1], minlength=k)
        new = centers.copy()
        nz = counts > 0
        new[nz, 0] = sx[nz] / counts[nz]
        new[nz, 1] = sy[nz] / counts[nz]
        centers = new
    return centers
