"""Compiled inner loops (numba) of the per-step hot path.

A numpy call costs 1.5–3 µs here and these loops need dozens of them per step on
arrays of a few hundred entries. Each function below does in one compiled pass what a
numpy reference does in many calls — the same floating-point operations in the same
order (no fast-math, sums in index order as `np.bincount` does), so its results equal
the reference's bit for bit; the tests check that against the references, which stay
in `nearest`, `flocking` and `clustering`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numba as nb
import numpy as np

from cosim import codec_jit
from cosim.params import Params

_jit = nb.njit(cache=True, nogil=True)

FAR_M = 1.0e12  # x of the sentinel site that pads candidate matrices
#: d² > r²·_BEYOND means d > r by far more than rounding: the bump is exactly 0 there
#: (its σ-ratio is ≥ 1 with a margin of ~1e-9 against errors of ~1e-16)
_BEYOND = 1.0 + 4e-9

# indices into the law-constants vector (`law_vector`)
_EPS, _R_SIGMA, _D_SIGMA, _GAMMA, _A, _B, _N_MAX, _NMAX_SIGMA, _REPULSIVE, _R2, _C1, _C2 = range(12)


def cache_ready() -> bool:
    """Whether numba's on-disk cache already holds these loops (else the first calls
    compile them: about 20 s on the CI machine, once per checkout)."""
    pycache = Path(__file__).with_name("__pycache__")
    return any(pycache.glob(f"{Path(__file__).stem}.*.nbi"))


def law_vector(params: Params) -> np.ndarray:
    """The control law's constants as one float vector (what the compiled loops take)."""
    r_sigma, d_sigma, nmax_sigma = params.sigma_consts
    return np.array(
        [
            params.eps,
            r_sigma,
            d_sigma,
            params.gamma,
            params.a,
            params.b,
            params.n_max,
            nmax_sigma,
            1.0 if params.pair_force == "repulsive" else 0.0,
            params.r * params.r,
            params.c1,
            params.c2,
        ]
    )


# ----------------------------------------------------------------------------- nearest site


@_jit
def max_distance(a: np.ndarray, b: np.ndarray) -> float:
    """max_k ‖a_k − b_k‖ over rows of two N×2 arrays (0 when empty)."""
    best = 0.0
    for k in range(a.shape[0]):
        dx = a[k, 0] - b[k, 0]
        dy = a[k, 1] - b[k, 1]
        sq = dx * dx + dy * dy
        if sq > best:
            best = sq
    return math.sqrt(best)


@_jit
def _evaluate_row(r, y, q, cand, nearest, margin, y_eval, travel_eval, travel, radius, radius_sq):
    """Exact nearest candidate of point r and its safety margin (`NearestTracker` doc)."""
    n_sites = q.shape[0]
    width = cand.shape[1]
    d1sq = d2sq = np.inf
    first = 0
    for c in range(width):  # candidates ascend by site index: ties go to the lowest
        s = cand[r, c]
        if s < n_sites:
            dx = y[r, 0] - q[s, 0]
            dy = y[r, 1] - q[s, 1]
        else:
            dx = y[r, 0] - FAR_M
            dy = y[r, 1] - 0.0
        d2 = dx * dx + dy * dy
        if d2 < d1sq:
            d1sq, d2sq, first = d2, d1sq, c
        elif d2 < d2sq:
            d2sq = d2
        if s >= n_sites:  # the padding: every further entry is this same sentinel
            break
    d1 = math.sqrt(d1sq)
    gap_second = 0.5 * (math.sqrt(d2sq) - d1)
    if d1sq < radius_sq:
        nearest[r] = cand[r, first]
        gap = min(gap_second, radius - d1)
    else:
        nearest[r] = -1
        gap = d1 - radius
    margin[r] = gap - 1e-9 * (1.0 + d1)
    y_eval[r, 0] = y[r, 0]
    y_eval[r, 1] = y[r, 1]
    travel_eval[r] = travel


@_jit
def nearest_refresh(
    y, q, cand, nearest, margin, y_eval, travel_eval, travel, radius, radius_sq, every
):
    """Re-evaluate the points whose margin is used up (all of them if `every`); their count."""
    evaluated = 0
    for r in range(y.shape[0]):
        if not every:
            dx = y[r, 0] - y_eval[r, 0]
            dy = y[r, 1] - y_eval[r, 1]
            own = dx * dx + dy * dy
            budget = margin[r] - (travel - travel_eval[r])
            if own < budget * abs(budget):  # budget ≤ 0 always redoes
                continue
        _evaluate_row(
            r, y, q, cand, nearest, margin, y_eval, travel_eval, travel, radius, radius_sq
        )
        evaluated += 1
    return evaluated


@_jit
def count_assigned(nearest: np.ndarray, n_sites: int) -> np.ndarray:
    """Points per site (−1 entries skipped): `np.bincount(nearest[nearest >= 0])`."""
    out = np.zeros(n_sites, dtype=np.int64)
    for s in nearest:
        if s >= 0:
            out[s] += 1
    return out


@_jit
def cluster_means(y: np.ndarray, label: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Mean of each label's points (a Lloyd update); a centre with no points stays."""
    k = centers.shape[0]
    count = np.zeros(k)
    sx = np.zeros(k)
    sy = np.zeros(k)
    for r in range(y.shape[0]):
        c = label[r]
        count[c] += 1.0
        sx[c] += y[r, 0]
        sy[c] += y[r, 1]
    out = centers.copy()
    for c in range(k):
        if count[c] > 0:
            out[c, 0] = sx[c] / count[c]
            out[c, 1] = sy[c] / count[c]
    return out


# ----------------------------------------------------------------------------- control law


@_jit
def _bump(z, z1):
    """α_{z1,1}(z) exactly as `flocking.bump` computes it."""
    if z1 >= 1.0:
        return 1.0 if z < 1.0 else 0.0
    t = (z - z1) / (1.0 - z1)
    if t <= 0.0:  # cos(0) = 1 and cos(π) = −1 exactly: the clipped ends need no cosine
        return 1.0
    if t >= 1.0:
        return 0.0
    return (math.cos(math.pi * t) + 1.0) * 0.5


@_jit
def _pair_term(dx, dy, dpx, dpy, nu_j, law):
    """One neighbour's contribution to u_i, as `flocking.pair_accel_c` computes it."""
    eps = law[_EPS]
    sq = dx * dx + dy * dy
    if sq > law[_R2] * _BEYOND:  # surely past r: a_ij = 0, no load term, exact zeros
        return 0.0, 0.0
    root = math.sqrt(1.0 + eps * sq)
    z_sigma = (root - 1.0) / eps
    a_ij = _bump(z_sigma / law[_R_SIGMA], law[_GAMMA])
    loaded = nu_j > law[_N_MAX] and sq <= law[_R2]
    if a_ij == 0.0 and not loaded:  # beyond r: every term is an exact (signed) zero
        return 0.0, 0.0
    zd = z_sigma - law[_D_SIGMA]
    a, b = law[_A], law[_B]
    if a == b:
        psi = (a * a_ij) * zd / math.sqrt(1.0 + zd * zd)
    else:
        c = abs(a - b) / math.sqrt(4.0 * a * b)
        zc = zd + c
        psi = a_ij * (0.5 * ((a + b) * zc / math.sqrt(1.0 + zc * zc) + (a - b)))
    if law[_REPULSIVE] != 0.0:
        psi = min(psi, 0.0)
    if loaded:
        excess = nu_j - law[_N_MAX]
        ratio = ((math.sqrt(1.0 + eps * (excess * excess)) - 1.0) / eps) / law[_NMAX_SIGMA]
        psi += a * (1.0 - _bump(ratio, 0.0))
    g = psi / root
    return g * dx + a_ij * dpx, g * dy + a_ij * dpy


@_jit
def _navigation(qx, qy, px, py, centers, law):
    """h = c1 (C* − q) − c2 p toward the nearest of `centers` (ties: lowest index)."""
    best = np.inf
    gx = gy = 0.0
    for c in range(centers.shape[0]):
        dx = qx - centers[c, 0]
        dy = qy - centers[c, 1]
        d2 = dx * dx + dy * dy
        if d2 < best:
            best, gx, gy = d2, centers[c, 0], centers[c, 1]
    return law[_C1] * (gx - qx) - law[_C2] * px, law[_C1] * (gy - qy) - law[_C2] * py


@_jit
def control_pairs(q, p, n_users, centers, i, j, law):
    """u (L×2) from directed pairs (i, j), sorted by i; pairs beyond r add exact zeros."""
    n = q.shape[0]
    u = np.zeros((n, 2))
    for k in range(i.shape[0]):
        a, b = i[k], j[k]
        ux, uy = _pair_term(
            q[b, 0] - q[a, 0],
            q[b, 1] - q[a, 1],
            p[b, 0] - p[a, 0],
            p[b, 1] - p[a, 1],
            n_users[b],
            law,
        )
        u[a, 0] += ux
        u[a, 1] += uy
    for a in range(n):
        hx, hy = _navigation(q[a, 0], q[a, 1], p[a, 0], p[a, 1], centers, law)
        u[a, 0] += hx
        u[a, 1] += hy
    return u


@_jit
def control_heard(ids, heard_us, since_us, kq, kp, knu, own_q, own_p, centers, law):
    """u (complex, per MAP in ids) from each MAP's own knowledge tables.

    Row i of kq/kp/knu is what MAP i received; entries heard at or after `since_us`
    are its neighbour candidates, its own column excepted. `centers` is L×K×2.
    """
    u = np.zeros(ids.shape[0], dtype=np.complex128)
    for row in range(ids.shape[0]):
        i = ids[row]
        qi, pi = own_q[i], own_p[i]
        sx = sy = 0.0
        for j in range(heard_us.shape[1]):
            if j == i or heard_us[i, j] < since_us:
                continue
            dq, dp = kq[i, j] - qi, kp[i, j] - pi
            ux, uy = _pair_term(dq.real, dq.imag, dp.real, dp.imag, knu[i, j], law)
            sx += ux
            sy += uy
        hx, hy = _navigation(qi.real, qi.imag, pi.real, pi.imag, centers[i], law)
        u[row] = complex(sx + hx, sy + hy)
    return u


# ----------------------------------------------------------------------------- MSD walk


@_jit
def walk_step(y: np.ndarray, u: np.ndarray, s_m: float) -> np.ndarray:
    """y + s·ξ with ξ = −1 + 2u, exactly `rng.uniform(−1, 1)` from the doubles u."""
    out = np.empty_like(y)
    for k in range(y.shape[0]):
        for c in range(y.shape[1]):
            out[k, c] = y[k, c] + s_m * (-1.0 + 2.0 * u[k, c])
    return out


# ----------------------------------------------------------------------------- radio


@_jit
def distance_matrix(pos: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """‖pos[rows[a]] − pos[cols[b]]‖ for every (a, b)."""
    out = np.empty((rows.shape[0], cols.shape[0]))
    for a in range(rows.shape[0]):
        for b in range(cols.shape[0]):
            dx = pos[rows[a], 0] - pos[cols[b], 0]
            dy = pos[rows[a], 1] - pos[cols[b], 1]
            out[a, b] = math.sqrt(dx * dx + dy * dy)
    return out


@_jit
def _strength(x, law):
    """a_ij = α_{γ,1}(‖x‖_σ / ‖r‖_σ) of a distance x, as `flocking.pair_strength`."""
    if x * x > law[_R2] * _BEYOND:  # surely past r: exactly 0
        return 0.0
    eps = law[_EPS]
    z = (math.sqrt(1.0 + eps * (x * x)) - 1.0) / eps
    return _bump(z / law[_R_SIGMA], law[_GAMMA])


@_jit
def strength_matrix(dist_m: np.ndarray, law: np.ndarray) -> np.ndarray:
    """Link strength of every distance of a matrix."""
    out = np.empty_like(dist_m)
    for a in range(dist_m.shape[0]):
        for b in range(dist_m.shape[1]):
            out[a, b] = _strength(dist_m[a, b], law)
    return out


# ----------------------------------------------------------------------------- controllers


@_jit
def store_state_rows(valid, rows, payload_len, offs, link, own_q, own_p, has_state):
    """Own state from valid telemetry frames: own_q[link] = x + iy, own_p = vx + i vy,
    the fields read straight from the frame bytes (offsets offs, float32 → float64)."""
    scratch = np.empty(1, dtype=np.uint32)
    for k in range(valid.shape[0]):
        if valid[k]:
            i = link[k]
            x = codec_jit.read_f32(rows, k, payload_len, offs[0], scratch)
            y = codec_jit.read_f32(rows, k, payload_len, offs[1], scratch)
            vx = codec_jit.read_f32(rows, k, payload_len, offs[2], scratch)
            vy = codec_jit.read_f32(rows, k, payload_len, offs[3], scratch)
            own_q[i] = complex(x, y)
            own_p[i] = complex(vx, vy)
            has_state[i] = True


# ----------------------------------------------------------------------------- Verlet lists


@_jit
def _grid(q, radius_m):
    """Sites binned into square cells no smaller than radius_m (so a 3×3 block of cells
    holds every site within radius_m of a point), at most ~4 cells per site."""
    x0, y0 = q[0, 0], q[0, 1]
    x1, y1 = x0, y0
    for s in range(q.shape[0]):
        x0, x1 = min(x0, q[s, 0]), max(x1, q[s, 0])
        y0, y1 = min(y0, q[s, 1]), max(y1, q[s, 1])
    cell_m = max(radius_m * (1.0 + 1e-9), math.sqrt((x1 - x0) * (y1 - y0) / (4.0 * q.shape[0])))
    cell_m = max(cell_m, (x1 - x0) / 4096.0, (y1 - y0) / 4096.0)
    nx = int((x1 - x0) / cell_m) + 1
    ny = int((y1 - y0) / cell_m) + 1
    cell = np.empty(q.shape[0], dtype=np.int64)
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    for s in range(q.shape[0]):
        cx = min(int((q[s, 0] - x0) / cell_m), nx - 1)
        cy = min(int((q[s, 1] - y0) / cell_m), ny - 1)
        cell[s] = cx * ny + cy
        start[cell[s] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    order = np.empty(q.shape[0], dtype=np.int64)
    fill = start[:-1].copy()
    for s in range(q.shape[0]):  # ascending site index within each cell
        order[fill[cell[s]]] = s
        fill[cell[s]] += 1
    return x0, y0, cell_m, nx, ny, start, order


@_jit
def candidate_matrix(y, q, radius_m):
    """Sites within radius_m of each point as a padded (M, W ≥ 2) matrix, ascending per
    row, padded with len(q); and the count per row.

    A uniform grid of cells ≥ radius_m: each point scans the 3×3 block around its cell,
    one contiguous run of cell-ordered sites per column of the block (no M×L scan).
    Two passes (count, then fill); the loop is written out once for both, as calls to a
    helper taking the grid would cost more than the scan.
    """
    m, n_sites = y.shape[0], q.shape[0]
    counts = np.zeros(m, dtype=np.int64)
    if n_sites == 0 or radius_m <= 0.0:
        return np.full((m, 2), n_sites, dtype=np.intp), counts
    radius_sq = radius_m * radius_m
    x0, y0, cell_m, nx, ny, start, order = _grid(q, radius_m)
    cell_q = np.empty((n_sites, 2))
    for k in range(n_sites):
        cell_q[k, 0], cell_q[k, 1] = q[order[k], 0], q[order[k], 1]
    row = np.empty(n_sites, dtype=np.intp)
    cand = np.empty((0, 0), dtype=np.intp)
    for fill in range(2):
        for r in range(m):
            px, py = y[r, 0], y[r, 1]
            cx = math.floor((px - x0) / cell_m)
            cy = math.floor((py - y0) / cell_m)
            n = 0
            for gx in range(max(cx - 1, 0), min(cx + 2, nx)):
                lo, hi = gx * ny + max(cy - 1, 0), gx * ny + min(cy + 2, ny)
                if hi <= lo:
                    continue
                for k in range(start[lo], start[hi]):
                    dx, dy = px - cell_q[k, 0], py - cell_q[k, 1]
                    if dx * dx + dy * dy <= radius_sq:
                        if fill:  # insertion keeps the row ascending (a handful of sites)
                            s, j = order[k], n
                            while j > 0 and row[j - 1] > s:
                                row[j] = row[j - 1]
                                j -= 1
                            row[j] = s
                        n += 1
            if fill:
                cand[r, :n] = row[:n]
            else:
                counts[r] = n
        if not fill:
            width = 2
            for r in range(m):
                width = max(width, counts[r])
            cand = np.full((m, width), n_sites, dtype=np.intp)
    return cand, counts


@_jit
def dense_adjacency(q: np.ndarray, law: np.ndarray) -> np.ndarray:
    """L×L link strengths a_ij of MAPs at q, zero diagonal (`flocking.link_strength`)."""
    n = q.shape[0]
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            dx, dy = q[j, 0] - q[i, 0], q[j, 1] - q[i, 1]
            sq = dx * dx + dy * dy
            if i != j and sq <= law[_R2] * _BEYOND:  # else exactly 0: no square root
                out[i, j] = _strength(math.sqrt(sq), law)
    return out


#: the setpoint fields `pack_setpoints` writes, in the order of its offsets
SETPOINT_FIELDS = (
    "time_boot_ms", "target_system", "target_component", "coordinate_frame", "type_mask",
    "x", "y", "z", "vx", "vy", "afx", "afy",
)  # fmt: skip


@_jit
def pack_setpoints(frames, offs, own_q, own_p, u, ids, ints, reals, sysids, counter):
    """Write SET_POSITION_TARGET_LOCAL_NED fields and ids into template frames; each
    frame's seq is its sender's counter (mod 256), then counted.

    ints = (time_boot_ms, target component, frame, type_mask, sender compid);
    reals = (period T, z). Position q̂ + T p̂ + ½T²u and velocity p̂ + T u: the state the
    double integrator reaches after one period (as `ControllerBank.setpoints`).
    """
    period_s, z = reals[0], reals[1]
    half_t2 = 0.5 * period_s * period_s
    scratch = np.empty(1, dtype=np.float32)
    for k in range(ids.shape[0]):
        i = ids[k]
        q, p, a = own_q[i], own_p[i], u[k]
        codec_jit.write_uint(frames, k, offs[0], 4, ints[0])
        codec_jit.write_uint(frames, k, offs[1], 1, np.int64(sysids[i]))
        codec_jit.write_uint(frames, k, offs[2], 1, ints[1])
        codec_jit.write_uint(frames, k, offs[3], 1, ints[2])
        codec_jit.write_uint(frames, k, offs[4], 2, ints[3])
        x = q.real + period_s * p.real + half_t2 * a.real
        y = q.imag + period_s * p.imag + half_t2 * a.imag
        codec_jit.write_f32(frames, k, offs[5], x, scratch)
        codec_jit.write_f32(frames, k, offs[6], y, scratch)
        codec_jit.write_f32(frames, k, offs[7], z, scratch)
        codec_jit.write_f32(frames, k, offs[8], p.real + period_s * a.real, scratch)
        codec_jit.write_f32(frames, k, offs[9], p.imag + period_s * a.imag, scratch)
        codec_jit.write_f32(frames, k, offs[10], a.real, scratch)
        codec_jit.write_f32(frames, k, offs[11], a.imag, scratch)
        codec_jit.write_ids(frames, k, counter[i], np.int64(sysids[i]), ints[4])
        counter[i] += 1


#: the beacon fields `store_beacons` reads, in the order of its offsets
BEACON_FIELDS = ("array_id", "name", "data")


@_jit
def store_beacons(valid, rows, payload_len, offs, name, receivers, delivered, tables, t_us):
    """Store the delivered beacons: row = receiver, column = the MAP id the beacon carries.

    A beacon is a valid frame whose name is `name` (10 bytes, NUL-padded) and whose
    array_id is a MAP id; data[0:5] = x, y, vx, vy, N_u. tables = (kq, kp, knu,
    heard_us, rx_count) of the controllers. Frames in order, receivers in order, as
    `ControllerBank.on_beacons` stores them.
    """
    kq, kp, knu, heard_us, rx_count = tables
    n = kq.shape[0]
    scratch = np.empty(1, dtype=np.uint32)
    v = np.empty(5)
    for k in range(valid.shape[0]):
        if not valid[k]:
            continue
        sender = codec_jit.read_uint(rows, k, payload_len, offs[0], 2)
        if sender >= n:
            continue
        same = True
        for b in range(10):
            same = same and codec_jit.read_u8(rows, k, payload_len, offs[1] + b) == name[b]
        if not same:
            continue
        for c in range(5):
            v[c] = codec_jit.read_f32(rows, k, payload_len, offs[2] + 4 * c, scratch)
        for r in range(receivers.shape[0]):
            if delivered[k, r]:
                rid = receivers[r]
                kq[rid, sender] = complex(v[0], v[1])
                kp[rid, sender] = complex(v[2], v[3])
                knu[rid, sender] = v[4]
                heard_us[rid, sender] = t_us
                rx_count[rid, sender] += 1


@_jit
def pack_beacons(frames, offs, ids, own_q, own_p, own_users, t_us, name, sysids, counter, compid):
    """Write the beacon DEBUG_FLOAT_ARRAY fields (`controller.beacon_fields`) and ids of
    MAPs ids into template frames (seq from `counter`, as `pack_setpoints`); offs: offsets
    of ("time_usec",) + BEACON_FIELDS."""
    scratch = np.empty(1, dtype=np.float32)
    for k in range(ids.shape[0]):
        i = ids[k]
        codec_jit.write_uint(frames, k, offs[0], 8, t_us)
        codec_jit.write_uint(frames, k, offs[1], 2, i)
        for b in range(10):
            frames[k, offs[2] + b] = name[b]
        values = (own_q[i].real, own_q[i].imag, own_p[i].real, own_p[i].imag, own_users[i])
        for c in range(5):
            codec_jit.write_f32(frames, k, offs[3] + 4 * c, values[c], scratch)
        codec_jit.write_ids(frames, k, counter[i], np.int64(sysids[i]), compid)
        counter[i] += 1
