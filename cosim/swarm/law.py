"""The paper's flocking control law (method.md §1, §2, §5, §6) — the one implementation.

Every production path evaluates the law through the compiled functions of this file:
the kernel (`control_mated`: exact neighbour pairs, each pair's shape computed once for
both directions; `control_pairs` without the mirror), the MAPs' onboard controllers
(`control_heard`, each MAP's received knowledge), the radio (`pair_strength`: PDR =
a_ij of each link in reach) and the metrics (`dense_adjacency`). The array functions
at the end (`bump`, `pair_force`, `control_input`, `link_strength`, …) are the same
code for users' own arrays. To change the law, edit this file; the tests hold it to an
independent oracle (`tests/conftest.py`) and to the numpy reference
(`tests/reference/law.py`).

Floating-point operations are fixed in order (no fast-math), so results are
bit-for-bit repeatable; a pair surely beyond r contributes exact zeros. `law` is the
row of `Params.law_record`: the `LawConstants` read by name (law.eps, law.r_sigma, …).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from cosim.core.jit import jit
from cosim.core.params import Params
from cosim.core.threads import parallel_jit
from cosim.swarm.grid import neighbor_pairs, pair_mates

#: d² > r²·BEYOND means d > r by far more than rounding: the bump is exactly 0 there
#: (its σ-ratio is ≥ 1 with a margin of ~1e-9 against errors of ~1e-16)
BEYOND = 1.0 + 4e-9
PARALLEL_MAPS = 200  # fewer MAPs per tick: `control_heard` runs serially (bench_threads.py)

# ----------------------------------------------------------------------------- method.md §1


@jit
def sigma_of_sq(x_sq: float, eps: float) -> float:
    """σ-norm from a squared norm: ‖x‖_σ = (√(1 + ε‖x‖²) − 1)/ε."""
    return (math.sqrt(1.0 + eps * x_sq) - 1.0) / eps


@jit
def bump_of(z: float, z1: float, z0: float) -> float:
    """Bump α_{z1,z0}(z): 1 below z1, ½(1 + cos(π(z − z1)/(z0 − z1))) up to z0, 0 beyond."""
    if z0 <= z1:  # no cosine ramp left (γ = 1): a step, 1 below z0 and 0 from it on
        return 1.0 if z < z0 else 0.0
    t = (z - z1) / (z0 - z1)
    if t <= 0.0:  # cos(0) = 1 and cos(π) = −1 exactly: the clipped ends need no cosine
        return 1.0
    if t >= 1.0:
        return 0.0
    return (math.cos(math.pi * t) + 1.0) * 0.5


@jit
def phi_of(z: float, a: float, b: float) -> float:
    """Uneven sigmoid φ(z) = ½[(a+b)(z+c)/√(1+(z+c)²) + (a−b)], c = |a−b|/√(4ab)."""
    c = abs(a - b) / math.sqrt(4.0 * a * b)
    zc = z + c
    return 0.5 * ((a + b) * zc / math.sqrt(1.0 + zc * zc) + (a - b))


# ----------------------------------------------------------------------------- method.md §2


@jit
def strength_of(x_m: float, law) -> float:
    """Link strength a_ij = α_{γ,1}(‖q_i − q_j‖_σ / ‖r‖_σ) of a distance x_m."""
    if x_m * x_m > law.r2 * BEYOND:  # surely past r: exactly 0
        return 0.0
    return bump_of(sigma_of_sq(x_m * x_m, law.eps) / law.r_sigma, law.gamma, 1.0)


# ----------------------------------------------------------------------------- method.md §5


@jit
def psi_of(z_sigma: float, a_ij: float, law) -> float:
    """Ψ(z) = α_{γ,1}(z/‖r‖_σ)·φ(z − ‖d‖_σ) given a_ij = α_{γ,1}(z/‖r‖_σ); clipped at 0
    under the repulsive reading (`pair_force = "repulsive"`)."""
    zd = z_sigma - law.d_sigma
    if law.a == law.b:  # c = 0: φ(z) = a·z/√(1+z²), the paper's case
        psi = (law.a * a_ij) * zd / math.sqrt(1.0 + zd * zd)
    else:
        psi = a_ij * phi_of(zd, law.a, law.b)
    return min(psi, 0.0) if law.repulsive else psi


@jit
def load_of(n_users_j: float, law) -> float:
    """a(1 − α_{0,1}(‖(N_u^j − N_max)⁺‖_σ / ‖N_max‖_σ)): pull toward an overloaded j."""
    if not n_users_j > law.n_max:
        return 0.0
    excess = n_users_j - law.n_max
    return law.a * (1.0 - bump_of(sigma_of_sq(excess * excess, law.eps) / law.nmax_sigma, 0.0, 1.0))


@jit
def pair_term(dx, dy, dpx, dpy, nu_j, law):
    """Neighbour j's part of u_i: [Ψ(‖q_j − q_i‖_σ) + load(N_u^j)] n_ij + a_ij (p_j − p_i).

    (dx, dy) = q_j − q_i, (dpx, dpy) = p_j − p_i; j is a neighbour when ‖q_j − q_i‖ ≤ r,
    else every term is an exact zero (the load term included).
    """
    sq = dx * dx + dy * dy
    if sq > law.r2 * BEYOND:  # surely past r: a_ij = 0, no load term, exact zeros
        return 0.0, 0.0
    root, a_ij, psi = pair_shape(sq, law)
    return pair_finish(dx, dy, dpx, dpy, nu_j, sq, root, a_ij, psi, law)


@jit
def pair_shape(sq, law):
    """What `pair_term` computes from the squared distance alone, the same both ways
    of a pair: (√(1 + ε‖q_j − q_i‖²), a_ij, Ψ)."""
    root = math.sqrt(1.0 + law.eps * sq)  # n_ij = (q_j − q_i) / root
    z_sigma = (root - 1.0) / law.eps
    a_ij = bump_of(z_sigma / law.r_sigma, law.gamma, 1.0)
    return root, a_ij, psi_of(z_sigma, a_ij, law)


@jit
def pair_finish(dx, dy, dpx, dpy, nu_j, sq, root, a_ij, psi, law):
    """`pair_term` from its `pair_shape` and the neighbour's user count."""
    loaded = nu_j > law.n_max and sq <= law.r2
    if a_ij == 0.0 and not loaded:  # beyond r: every term is an exact (signed) zero
        return 0.0, 0.0
    gradient = psi
    if loaded:
        gradient += load_of(nu_j, law)
    g = gradient / root
    return g * dx + a_ij * dpx, g * dy + a_ij * dpy


@jit
def navigation_of(qx, qy, px, py, centers, law):
    """h_i = c1 (C_i* − q_i) − c2 p_i, C_i* the nearest of `centers` (K×2; ties: lowest)."""
    best = np.inf
    gx = gy = 0.0
    for c in range(centers.shape[0]):
        dx = qx - centers[c, 0]
        dy = qy - centers[c, 1]
        d2 = dx * dx + dy * dy
        if d2 < best:
            best, gx, gy = d2, centers[c, 0], centers[c, 1]
    return law.c1 * (gx - qx) - law.c2 * px, law.c1 * (gy - qy) - law.c2 * py


def control_pairs(q, p, n_users, centers, i, j, law_rec):
    """u = f + g + h (L×2) of MAPs that see each other exactly, from directed pairs (i, j)
    sorted by i (a superset of the neighbours is fine: pairs beyond r add exact zeros)."""
    return control_mated(q, p, n_users, centers, i, j, pair_mates(i, j, q.shape[0]), law_rec)


@parallel_jit(min_items=PARALLEL_MAPS)
def control_mated(q, p, n_users, centers, i, j, mate, law_rec):
    """`control_pairs` given `pair_mates`: the shape of a pair (square root, cosine, Ψ)
    is computed once for both directions. The mirrored pair's differences are the exact
    negatives, so its term is the one `pair_term` gives; the terms are then summed in
    the pairs' order, bit for bit as one `pair_term` per directed pair. In parallel:
    the pairs (each mate pair by its first), then the MAPs (each its own row's pairs,
    in order)."""
    tx, ty = np.empty(i.shape[0]), np.empty(i.shape[0])
    for k in prange(i.shape[0]):
        _pair_into(k, q, p, n_users, i, j, mate, law_rec, tx, ty)
    starts = _row_starts(i, q.shape[0])
    u = np.zeros((q.shape[0], 2))
    _unsorted_rows(starts, i, tx, ty, u)
    for a in prange(q.shape[0]):
        _row_into(a, starts, i, tx, ty, q, p, centers, law_rec, u)
    return u


@parallel_jit(min_items=PARALLEL_MAPS)
def control_mated_each(q, p, n_users, centers, i, j, mate, law_rec):
    """`control_mated` where each MAP has its own centres: `centers` is L×K×2 (the
    consensus estimates, one row per MAP of q)."""
    tx, ty = np.empty(i.shape[0]), np.empty(i.shape[0])
    for k in prange(i.shape[0]):
        _pair_into(k, q, p, n_users, i, j, mate, law_rec, tx, ty)
    starts = _row_starts(i, q.shape[0])
    u = np.zeros((q.shape[0], 2))
    _unsorted_rows(starts, i, tx, ty, u)
    for a in prange(q.shape[0]):
        _row_into(a, starts, i, tx, ty, q, p, centers[a], law_rec, u)
    return u


@jit
def _pair_into(k, q, p, n_users, i, j, mate, law_rec, tx, ty):
    """Pair k's f + g into tx[k], ty[k], and its mate's (the mirrored pair) if k is the
    first of the two; the second does nothing (its slots are the first's to write)."""
    law = law_rec[0]
    m = mate[k]
    if 0 <= m < k:
        return  # done with its mate
    a, b = i[k], j[k]
    dx, dy = q[b, 0] - q[a, 0], q[b, 1] - q[a, 1]
    dpx, dpy = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1]
    sq = dx * dx + dy * dy
    if sq > law.r2 * BEYOND:  # surely past r: exact zeros both ways
        tx[k] = ty[k] = 0.0
        if m >= 0:
            tx[m] = ty[m] = 0.0
        return
    root, a_ij, psi = pair_shape(sq, law)
    tx[k], ty[k] = pair_finish(dx, dy, dpx, dpy, n_users[b], sq, root, a_ij, psi, law)
    if m >= 0:
        tx[m], ty[m] = pair_finish(-dx, -dy, -dpx, -dpy, n_users[a], sq, root, a_ij, psi, law)


@jit
def _row_starts(i, n):
    """Where each MAP's pairs start in i (n + 1 entries), or an empty array if i is not
    sorted (then `_unsorted_rows` sums them in the pairs' order)."""
    starts = np.zeros(n + 1, dtype=np.int64)
    for k in range(i.shape[0]):
        if k and i[k] < i[k - 1]:
            return np.empty(0, dtype=np.int64)
        starts[i[k] + 1] += 1
    for a in range(n):
        starts[a + 1] += starts[a]
    return starts


@jit
def _row_into(a, starts, i, tx, ty, q, p, centers, law_rec, u):
    """MAP a's u: its pairs' terms in order (if `starts`: else `_unsorted_rows` summed
    them already), then h with its centres."""
    if starts.shape[0]:
        for k in range(starts[a], starts[a + 1]):
            u[a, 0] += tx[k]
            u[a, 1] += ty[k]
    hx, hy = navigation_of(q[a, 0], q[a, 1], p[a, 0], p[a, 1], centers, law_rec[0])
    u[a, 0] += hx
    u[a, 1] += hy


@jit
def _unsorted_rows(starts, i, tx, ty, u):
    """Pairs not sorted by i (`starts` empty): their terms summed into u in the pairs'
    order, before `_row_into` adds each MAP's h."""
    if starts.shape[0]:
        return
    for k in range(i.shape[0]):
        u[i[k], 0] += tx[k]
        u[i[k], 1] += ty[k]


@jit
def _control_heard_serial(
    ids, heard, count, floor_us, heard_us, since_us, kq, kp, knu, own_q, own_p, centers,
    law_rec,
):  # fmt: skip
    """u (complex, per MAP in ids) of MAPs that know only what reached them (method.md §5).

    Row i lists the MAPs that MAP i heard, `heard[i, :count[i]]` ascending, and in the
    same slots what it heard of each (kq/kp complex x + iy, knu, heard_us); slots heard
    at or after `since_us` are its neighbour candidates, its own id excepted. A tick
    costs the entries heard, not L; the expired ones are dropped from the row on the way
    (order kept, so the terms are summed in ascending j as over a full row) and
    floor_us[i] raised to `since_us`: what is listed from then on.
    `centers` is L×K×2: the centres each MAP received.
    """
    law = law_rec[0]
    u = np.zeros(ids.shape[0], dtype=np.complex128)
    for row in range(ids.shape[0]):
        i = ids[row]
        qi, pi = own_q[i], own_p[i]
        sx = sy = 0.0
        kept = 0
        for s in range(count[i]):
            j, t_us = heard[i, s], heard_us[i, s]
            if t_us < since_us:
                continue  # expired: dropped from the row
            q, p, nu = kq[i, s], kp[i, s], knu[i, s]
            if kept < s:  # compact: the kept slots stay first, in order
                heard[i, kept], heard_us[i, kept] = j, t_us
                kq[i, kept], kp[i, kept], knu[i, kept] = q, p, nu
            kept += 1
            if j == i:
                continue
            dq, dp = q - qi, p - pi
            ux, uy = pair_term(dq.real, dq.imag, dp.real, dp.imag, nu, law)
            sx += ux
            sy += uy
        count[i] = kept
        floor_us[i] = max(floor_us[i], since_us)
        hx, hy = navigation_of(qi.real, qi.imag, pi.real, pi.imag, centers[i], law)
        u[row] = complex(sx + hx, sy + hy)
    return u


@parallel_jit(min_items=PARALLEL_MAPS, serial=_control_heard_serial)
def control_heard(
    ids, heard, count, floor_us, heard_us, since_us, kq, kp, knu, own_q, own_p, centers,
    law_rec,
):  # fmt: skip
    """u (complex, per MAP in ids) of MAPs that know only what reached them (method.md §5).

    Row i lists the MAPs that MAP i heard, `heard[i, :count[i]]` ascending, and in the
    same slots what it heard of each (kq/kp complex x + iy, knu, heard_us); slots heard
    at or after `since_us` are its neighbour candidates, its own id excepted. A tick
    costs the entries heard, not L; the expired ones are dropped from the row on the way
    (order kept, so the terms are summed in ascending j as over a full row) and
    floor_us[i] raised to `since_us`: what is listed from then on.
    `centers` is L×K×2: the centres each MAP received. Rows are independent (`ids` has
    no repeats): one per thread at a time (`parallel_jit`), each writing its own slots.
    """
    u = np.zeros(ids.shape[0], dtype=np.complex128)
    for row in prange(ids.shape[0]):
        u[row] = _heard_row(
            ids[row], heard, count, floor_us, heard_us, since_us, kq, kp, knu, own_q, own_p,
            centers, law_rec,
        )  # fmt: skip
    return u


@jit
def _heard_row(
    i, heard, count, floor_us, heard_us, since_us, kq, kp, knu, own_q, own_p, centers, law_rec
):  # fmt: skip
    """MAP i's u of `control_heard` (a record stays out of the parallel loop's body:
    numba cannot pass one into it)."""
    law = law_rec[0]
    qi, pi = own_q[i], own_p[i]
    sx = sy = 0.0
    kept = 0
    for s in range(count[i]):
        j, t_us = heard[i, s], heard_us[i, s]
        if t_us < since_us:
            continue  # expired: dropped from the row
        q, p, nu = kq[i, s], kp[i, s], knu[i, s]
        if kept < s:  # compact: the kept slots stay first, in order
            heard[i, kept], heard_us[i, kept] = j, t_us
            kq[i, kept], kp[i, kept], knu[i, kept] = q, p, nu
        kept += 1
        if j == i:
            continue
        dq, dp = q - qi, p - pi
        ux, uy = pair_term(dq.real, dq.imag, dp.real, dp.imag, nu, law)
        sx += ux
        sy += uy
    count[i] = kept
    floor_us[i] = max(floor_us[i], since_us)
    hx, hy = navigation_of(qi.real, qi.imag, pi.real, pi.imag, centers[i], law)
    return complex(sx + hx, sy + hy)


# ----------------------------------------------------------------------------- matrices


@jit
def dense_adjacency(q: np.ndarray, law_rec: np.ndarray) -> np.ndarray:
    """L×L link strengths a_ij of MAPs at q (L×2), zero diagonal."""
    law = law_rec[0]
    n = q.shape[0]
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            dx, dy = q[j, 0] - q[i, 0], q[j, 1] - q[i, 1]
            sq = dx * dx + dy * dy
            if i != j and sq <= law.r2 * BEYOND:  # else exactly 0: no square root
                out[i, j] = strength_of(math.sqrt(sq), law)
    return out


@jit
def _strengths(dist_m: np.ndarray, law_rec: np.ndarray) -> np.ndarray:
    law = law_rec[0]
    out = np.empty_like(dist_m)
    for k in range(dist_m.shape[0]):
        out[k] = strength_of(dist_m[k], law)
    return out


@jit
def _bumps(z: np.ndarray, z1: float, z0: float) -> np.ndarray:
    out = np.empty_like(z)
    for k in range(z.shape[0]):
        out[k] = bump_of(z[k], z1, z0)
    return out


@jit
def _sigmas(x_sq: np.ndarray, eps: float) -> np.ndarray:
    out = np.empty_like(x_sq)
    for k in range(x_sq.shape[0]):
        out[k] = sigma_of_sq(x_sq[k], eps)
    return out


@jit
def _phis(z: np.ndarray, a: float, b: float) -> np.ndarray:
    out = np.empty_like(z)
    for k in range(z.shape[0]):
        out[k] = phi_of(z[k], a, b)
    return out


@jit
def _psis(z_sigma: np.ndarray, law_rec: np.ndarray) -> np.ndarray:
    law = law_rec[0]
    out = np.empty_like(z_sigma)
    for k in range(z_sigma.shape[0]):
        out[k] = psi_of(z_sigma[k], bump_of(z_sigma[k] / law.r_sigma, law.gamma, 1.0), law)
    return out


@jit
def _loads(n_users_j: np.ndarray, law_rec: np.ndarray) -> np.ndarray:
    law = law_rec[0]
    out = np.empty_like(n_users_j)
    for k in range(n_users_j.shape[0]):
        out[k] = load_of(n_users_j[k], law)
    return out


# ----------------------------------------------------------------------------- on arrays


def _flat(x) -> tuple[np.ndarray, tuple[int, ...]]:
    """x as a contiguous 1-D float64 array, and its shape to restore."""
    arr = np.asarray(x, dtype=np.float64)
    return np.ascontiguousarray(arr.reshape(-1)), arr.shape


def sigma_norm(x: np.ndarray | float, eps: float, axis: int | None = None) -> np.ndarray:
    """σ-norm (√(1 + ε‖x‖²) − 1)/ε: elementwise of scalars, or of vectors along `axis`."""
    x = np.asarray(x, dtype=np.float64)
    flat, shape = _flat(x * x if axis is None else np.sum(x * x, axis=axis))
    return _sigmas(flat, float(eps)).reshape(shape)


def bump(z: np.ndarray | float, z1: float, z0: float = 1.0) -> np.ndarray:
    """Bump α_{z1,z0}(z), elementwise (z ≥ 0)."""
    flat, shape = _flat(z)
    return _bumps(flat, float(z1), float(z0)).reshape(shape)


def phi(z: np.ndarray | float, a: float, b: float) -> np.ndarray:
    """Uneven sigmoid φ, elementwise."""
    flat, shape = _flat(z)
    return _phis(flat, float(a), float(b)).reshape(shape)


def pair_force(z_sigma: np.ndarray, params: Params) -> np.ndarray:
    """Ψ(z) of σ-distances, elementwise (clipped at 0 under the repulsive reading)."""
    flat, shape = _flat(z_sigma)
    return _psis(flat, params.law_record).reshape(shape)


def load_term(n_users_j: np.ndarray, params: Params) -> np.ndarray:
    """The load term a(1 − α_{0,1}(…)) of user counts, elementwise."""
    flat, shape = _flat(n_users_j)
    return _loads(flat, params.law_record).reshape(shape)


def pair_strength(dist_m: np.ndarray, params: Params) -> np.ndarray:
    """Link strength a_ij of given distances, elementwise (method.md §2)."""
    flat, shape = _flat(dist_m)
    return _strengths(flat, params.law_record).reshape(shape)


def link_strength(q: np.ndarray, params: Params) -> np.ndarray:
    """Dense L×L link-strength matrix A of MAPs at q, zero diagonal (method.md §2)."""
    q = np.ascontiguousarray(np.asarray(q, dtype=np.float64).reshape(-1, 2))
    return dense_adjacency(q, params.law_record)


def control_input(
    q: np.ndarray,
    p: np.ndarray,
    n_users: np.ndarray,
    centers: np.ndarray,
    params: Params,
) -> np.ndarray:
    """u = f + g + h for every MAP, each seeing its neighbours exactly (L×2)."""
    q = np.ascontiguousarray(np.asarray(q, dtype=np.float64).reshape(-1, 2))
    p = np.ascontiguousarray(np.asarray(p, dtype=np.float64).reshape(-1, 2))
    n_users = np.ascontiguousarray(np.asarray(n_users, dtype=np.float64).reshape(-1))
    centers = np.ascontiguousarray(np.asarray(centers, dtype=np.float64).reshape(-1, 2))
    i, j = neighbor_pairs(q, params.r)
    return control_pairs(q, p, n_users, centers, i, j, params.law_record)


def zoh_step(
    q: np.ndarray, p: np.ndarray, u: np.ndarray, ts: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold step of the double integrator q̇ = p, ṗ = u (method.md §6)."""
    return q + ts * p + 0.5 * ts * ts * u, p + ts * u
