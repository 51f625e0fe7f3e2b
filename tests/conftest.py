"""Independent oracles shared by the tests: the SPEC formulas written out again.

Nothing here imports the library's numerics. Scalars use `math`, loops are plain
Python, so a bug in the vectorised library code cannot hide in its own oracle.
"""

from __future__ import annotations

import math
import os
import signal
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "cosim",
    deadline=None,  # a slow, shared 2-core machine: timing is not what we test
    suppress_health_check=[HealthCheck.too_slow],
)
# CI explores the same examples every run (a red CI then means a change, not luck);
# locally hypothesis keeps searching new ones.
settings.register_profile("ci", parent=settings.get_profile("cosim"), derandomize=True)
settings.load_profile("ci" if os.environ.get("CI") else "cosim")

# Started in the background by a non-interactive shell (`cmd &`), a process inherits
# SIGINT ignored, and so would every `cosim` subprocess the tests interrupt with SIGINT
# (Ctrl-C semantics, exit 130). A handler here is reset to the default in the children.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

#: modules whose tests time live servers against the wall clock, with clients in this
#: process. They run first, while the machine is at full speed: this 2-core VM slows
#: down under sustained load (a fixed loop: 0.095 s idle, 0.19 s after 30 s and 0.235 s
#: after 60 s of two busy processes, 0.17 s 10 s after they stopped), and at the end of
#: a full run test_pacing's server fell 1.3 s behind at --speed 5 and the flood test saw
#: 1.4 s heartbeat gaps, while the same modules passed in every run of their own.
WALL_CLOCK_MODULES = frozenset({
    "test_serve", "test_radio_ports", "test_serve_clients", "test_vehicle_external",
    "test_companion_external", "test_external_link",
    "test_soak",  # not timed, but it needs ~50 s simulated from a served run in 33 s
})  # fmt: skip


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The wall-clock modules first (a stable sort: each module keeps its order)."""
    items.sort(key=lambda item: item.module.__name__.rpartition(".")[2] not in WALL_CLOCK_MODULES)


def sigma(x: float, eps: float) -> float:
    """method.md §1: (sqrt(1 + ε x²) − 1)/ε of a scalar x (a distance)."""
    return (math.sqrt(1.0 + eps * x * x) - 1.0) / eps


def bump(z: float, z1: float, z0: float = 1.0) -> float:
    """method.md §1: α_{z1,z0}(z), branch by branch."""
    if 0.0 <= z < z1:
        return 1.0
    if z1 <= z < z0:
        return 0.5 * (1.0 + math.cos(math.pi * (z - z1) / (z0 - z1)))
    return 0.0


def phi(z: float, a: float, b: float) -> float:
    """method.md §1: the uneven sigmoid."""
    c = abs(a - b) / math.sqrt(4.0 * a * b)
    zc = z + c
    return 0.5 * ((a + b) * zc / math.sqrt(1.0 + zc * zc) + (a - b))


def link(dist: float, prm) -> float:
    """method.md §2: a_ij for a pair at planar distance `dist`."""
    return bump(sigma(dist, prm.eps) / sigma(prm.r, prm.eps), prm.gamma)


def psi(z: float, prm) -> float:
    """method.md §5: Ψ(z), clipped at 0 under the repulsive reading."""
    r_s, d_s = sigma(prm.r, prm.eps), sigma(prm.d, prm.eps)
    val = bump(z / r_s, prm.gamma) * phi(z - d_s, prm.a, prm.b)
    return min(val, 0.0) if prm.pair_force == "repulsive" else val


def load(n_users_j: float, prm) -> float:
    """method.md §5: a(1 − α_{0,1}(‖(N_u^j − N_max)⁺‖_σ / ‖N_max‖_σ))."""
    excess = max(n_users_j - prm.n_max, 0.0)
    return prm.a * (1.0 - bump(sigma(excess, prm.eps) / sigma(prm.n_max, prm.eps), 0.0))


def nearest_centre(qi, centers) -> tuple[float, float]:
    """The centre nearest to the MAP at qi (first one on ties)."""
    best, best_d = None, math.inf
    for c in centers:
        dd = (c[0] - qi[0]) ** 2 + (c[1] - qi[1]) ** 2
        if dd < best_d:
            best, best_d = c, dd
    return float(best[0]), float(best[1])


def control(q, p, n_users, centers, prm) -> np.ndarray:
    """method.md §5, O(L²) loops: u_i = f_i + g_i + h_i for every MAP."""
    q, p = np.asarray(q, float), np.asarray(p, float)
    L = len(q)
    u = np.zeros((L, 2))
    for i in range(L):
        fx = fy = gx = gy = 0.0
        for j in range(L):
            if j == i:
                continue
            dx, dy = q[j, 0] - q[i, 0], q[j, 1] - q[i, 1]
            dist = math.hypot(dx, dy)
            if dist > prm.r:  # N_i = {j ≠ i : ‖q_i − q_j‖ ≤ r}
                continue
            z = sigma(dist, prm.eps)
            root = math.sqrt(1.0 + prm.eps * dist * dist)
            coef = psi(z, prm) + load(float(n_users[j]), prm)
            fx += coef * dx / root
            fy += coef * dy / root
            aij = link(dist, prm)
            gx += aij * (p[j, 0] - p[i, 0])
            gy += aij * (p[j, 1] - p[i, 1])
        cx, cy = nearest_centre(q[i], centers)
        hx = prm.c1 * (cx - q[i, 0]) - prm.c2 * p[i, 0]
        hy = prm.c1 * (cy - q[i, 1]) - prm.c2 * p[i, 1]
        u[i] = (fx + gx + hx, fy + gy + hy)
    return u


def coverage_sq_dist(y, q, prm) -> np.ndarray:
    """M×L squared distances used for coverage (planar or slant, method.md §3)."""
    y, q = np.asarray(y, float), np.asarray(q, float)
    d2 = ((y[:, None, :] - q[None, :, :]) ** 2).sum(axis=2)
    if prm.coverage_distance == "slant":
        d2 = d2 + prm.h**2
    return d2


def aspirations(y, q, prm) -> np.ndarray:
    """Nearest MAP strictly within r of each MSD (lowest index on ties), or −1."""
    d2 = coverage_sq_dist(y, q, prm)
    out = np.full(len(d2), -1)
    if d2.shape[1] == 0:
        return out
    inside = d2 < prm.r**2
    masked = np.where(inside, d2, np.inf)
    best = np.argmin(masked, axis=1)  # argmin returns the first minimum
    has = inside.any(axis=1)
    out[has] = best[has]
    return out


def match_nearest(y, q, prm) -> tuple[np.ndarray, np.ndarray, int]:
    """(aspiration, N_u, served) under the SPEC's nearest rule: Σ min(N_u, N_max)."""
    asp = aspirations(y, q, prm)
    n_users = np.array([int(np.sum(asp == j)) for j in range(len(q))], dtype=int)
    return asp, n_users, int(sum(min(int(n), prm.n_max) for n in n_users))


def greedy_capacitated(y, q, prm) -> np.ndarray:
    """Capacitated matching: in-range pairs taken globally nearest first (greedy)."""
    d2 = coverage_sq_dist(y, q, prm)
    pairs = sorted(
        (d2[i, j], j, i)
        for i in range(d2.shape[0])
        for j in range(d2.shape[1])
        if d2[i, j] < prm.r**2
    )
    out = np.full(d2.shape[0], -1)
    free = [prm.n_max] * d2.shape[1]
    for _, j, i in pairs:
        if out[i] < 0 and free[j] > 0:
            out[i] = j
            free[j] -= 1
    return out


def lloyd_step(y, centers) -> np.ndarray:
    """One Lloyd iteration; an empty cluster keeps its centre."""
    y = np.asarray(y, float)
    d2 = ((y[:, None, :] - np.asarray(centers)[None, :, :]) ** 2).sum(axis=2)
    lab = np.argmin(d2, axis=1)
    new = np.array(centers, dtype=float, copy=True)
    for c in range(len(new)):
        if np.any(lab == c):
            new[c] = y[lab == c].mean(axis=0)
    return new


def degrees_from_positions(q, r: float) -> np.ndarray:
    """#{j ≠ i : ‖q_i − q_j‖ < r} by brute force."""
    q = np.asarray(q, float)
    d = np.sqrt(((q[:, None, :] - q[None, :, :]) ** 2).sum(axis=2))
    np.fill_diagonal(d, np.inf)
    return (d < r).sum(axis=1)


ORACLE = SimpleNamespace(
    sigma=sigma,
    bump=bump,
    phi=phi,
    link=link,
    psi=psi,
    load=load,
    nearest_centre=nearest_centre,
    control=control,
    coverage_sq_dist=coverage_sq_dist,
    aspirations=aspirations,
    match_nearest=match_nearest,
    greedy_capacitated=greedy_capacitated,
    lloyd_step=lloyd_step,
    degrees_from_positions=degrees_from_positions,
)


@pytest.fixture(scope="session")
def ref() -> SimpleNamespace:
    """The independent oracles above."""
    return ORACLE
