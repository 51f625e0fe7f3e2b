"""Point-mass vehicle dynamics behind one protocol, vectorised over the whole fleet.

A setpoint is a trajectory sample: position and velocity that should hold at
`t_target_s`, plus an acceleration feed-forward. Extrapolated to time t with the
feed-forward it gives the reference the vehicle tracks. Altitude is held at h: the
models are planar (x north, y east), z setpoints are accepted and ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np
from numba import prange

from cosim.core.jit import jit, record
from cosim.core.params import Params
from cosim.core.threads import ROW_BLOCK, parallel_jit

PARALLEL_VEHICLES = 512  # fewer vehicles per step: `autopilot_step` runs serially


@dataclass
class Setpoints:
    """The latest accepted setpoint of every vehicle; the use_* masks come from type_mask."""

    n: int
    pos: np.ndarray = field(init=False)
    vel: np.ndarray = field(init=False)
    acc: np.ndarray = field(init=False)
    use_pos: np.ndarray = field(init=False)
    use_vel: np.ndarray = field(init=False)
    use_acc: np.ndarray = field(init=False)
    t_target_s: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.pos = np.zeros((self.n, 2))
        self.vel = np.zeros((self.n, 2))
        self.acc = np.zeros((self.n, 2))
        #: position, velocity, acceleration masks as one (3, n, 2) array; use_* are views
        self.use = np.zeros((3, self.n, 2), dtype=bool)
        self.use_pos, self.use_vel, self.use_acc = self.use
        self.t_target_s = np.zeros(self.n)


class Dynamics(Protocol):
    """Advances the active vehicles' true state (q, p) by dt under their setpoints."""

    def step(
        self, q: np.ndarray, p: np.ndarray, sp: Setpoints, idx: np.ndarray, t_s: float, dt_s: float
    ) -> None:
        """Advance vehicles idx of (q, p) by dt_s under setpoints sp, in place."""


class IdealDynamics:
    """The paper's double integrator, tracking the command exactly.

    Per axis, the most specific command wins: acceleration (exact zero-order hold),
    else velocity (p := v, q integrates it), else position (q := x, p := 0); with no
    command at all the vehicle coasts.
    """

    def step(
        self, q: np.ndarray, p: np.ndarray, sp: Setpoints, idx: np.ndarray, t_s: float, dt_s: float
    ) -> None:
        """Advance vehicles idx by dt_s under their setpoints (in place)."""
        idx = _rows(idx, len(q))
        qi, pi = q[idx], p[idx]  # views when idx is every vehicle: all reads happen first
        acc = np.where(sp.use_acc[idx], sp.acc[idx], 0.0)
        zoh_q = qi + dt_s * pi + 0.5 * dt_s * dt_s * acc
        zoh_p = pi + dt_s * acc
        vel_mode = sp.use_vel[idx] & ~sp.use_acc[idx]
        pos_mode = sp.use_pos[idx] & ~sp.use_vel[idx] & ~sp.use_acc[idx]
        new_q = np.where(vel_mode, qi + dt_s * sp.vel[idx], zoh_q)
        new_p = np.where(vel_mode, sp.vel[idx], zoh_p)
        q[idx] = np.where(pos_mode, sp.pos[idx], new_q)
        p[idx] = np.where(pos_mode, 0.0, new_p)


class AutopilotConfig(NamedTuple):
    """The autopilot's gains and limits, as the compiled step takes them."""

    kp: float  # position gain [1/s²]
    kv: float  # velocity gain [1/s]
    blend: float  # first-order response per step: 1 − exp(−dt/τ) (1 when τ = 0)
    max_accel: float  # horizontal acceleration limit [m/s²]
    max_speed: float  # horizontal speed limit [m/s]


class AutopilotDynamics:
    """Setpoint tracking like a multicopter's position controller.

    a_cmd = a_ff + kp (x_ref − q) + kv (v_ref − p), with (x_ref, v_ref) the setpoint
    extrapolated to now; the command is limited in norm, reached through a first-order
    response of time constant τ, disturbed by optional white gusts (one generator per
    vehicle, std `gust_std_mps2` per axis), and the speed is limited. Velocity is damped
    toward 0 when only a position is commanded. The step is one compiled pass
    (`autopilot_step`); `tests/reference/vehicles.py` holds its numpy reference.
    """

    def __init__(self, params: Params, n: int, gust_rngs: list[np.random.Generator]) -> None:
        self.kp = params.autopilot_kp
        self.kv = params.autopilot_kv
        self.tau_s = params.autopilot_tau_s
        self.max_speed = params.max_speed_mps
        self.max_accel = params.max_accel_mps2
        self.gust_std = params.gust_std_mps2
        self.gust_rngs = gust_rngs
        self.accel = np.zeros((n, 2))
        self._config: dict[float, np.ndarray] = {}

    def config(self, dt_s: float) -> np.ndarray:
        """Gains and limits for steps of dt_s, as the record the compiled step takes."""
        rec = self._config.get(dt_s)
        if rec is None:
            blend = 1.0 if self.tau_s == 0 else 1.0 - np.exp(-dt_s / self.tau_s)
            config = AutopilotConfig(
                kp=float(self.kp),
                kv=float(self.kv),
                blend=float(blend),
                max_accel=float(self.max_accel),
                max_speed=float(self.max_speed),
            )
            rec = self._config[dt_s] = record(config)
        return rec

    def gusts(self, idx: np.ndarray) -> np.ndarray:
        """This step's gust accelerations of vehicles idx, each from its own generator."""
        if self.gust_std <= 0:
            return _NO_GUST
        return self.gust_std * np.stack([self.gust_rngs[i].standard_normal(2) for i in idx])

    def step(
        self, q: np.ndarray, p: np.ndarray, sp: Setpoints, idx: np.ndarray, t_s: float, dt_s: float
    ) -> None:
        """Advance vehicles idx by dt_s through the compiled autopilot loop (in place)."""
        idx = np.asarray(idx, dtype=np.intp)
        autopilot_step(
            q, p, sp.pos, sp.vel, sp.acc, sp.use, sp.t_target_s, self.accel, idx,
            self.gusts(idx), self.config(dt_s), float(t_s), float(dt_s),
        )  # fmt: skip


_NO_GUST = np.zeros((0, 2))


@jit
def limit_norm(x, y, limit):
    """(x, y) scaled back onto norm `limit` if longer."""
    norm = math.sqrt(x * x + y * y)
    if norm > limit:
        s = limit / norm
        return x * s, y * s
    return x, y


@parallel_jit(min_items=PARALLEL_VEHICLES, size_arg=8)
def autopilot_step(
    q, p, sp_pos, sp_vel, sp_acc, use, t_target, accel, idx, gust, cfg_rec, t_s, dt_s
):
    """One step of the vehicles idx from t_s − dt_s to t_s (`AutopilotDynamics` doc);
    gust: (len(idx), 2) white accelerations, or empty; cfg: an `AutopilotConfig` record.
    The vehicles (distinct) in blocks of ROW_BLOCK, one block per thread at a time."""
    full = True  # every axis of every vehicle uses all three: the controller's setpoints
    for v in idx:
        for ax in range(2):
            full = full and use[0, v, ax] and use[1, v, ax] and use[2, v, ax]
    n = idx.shape[0]
    for b in prange((n + ROW_BLOCK - 1) // ROW_BLOCK):
        k0, k1 = b * ROW_BLOCK, min(n, (b + 1) * ROW_BLOCK)
        _autopilot_rows(q, p, sp_pos, sp_vel, sp_acc, use, t_target, accel, idx, gust,
                        cfg_rec, t_s, dt_s, full, k0, k1)  # fmt: skip


@jit
def _autopilot_rows(
    q, p, sp_pos, sp_vel, sp_acc, use, t_target, accel, idx, gust, cfg_rec, t_s, dt_s, full,
    k0, k1,
):  # fmt: skip
    """`autopilot_step` of idx[k0:k1]."""
    cfg = cfg_rec[0]
    kp, kv, blend = cfg.kp, cfg.kv, cfg.blend
    max_accel, max_speed = cfg.max_accel, cfg.max_speed
    cmd = np.empty(2)
    for k in range(k0, k1):
        v = idx[k]
        tau = t_s - t_target[v]
        for ax in range(2):
            acc, vel, pos = sp_acc[v, ax], sp_vel[v, ax], sp_pos[v, ax]
            if full:
                x_ref = pos + (vel + 0.5 * acc * tau) * tau
                cmd[ax] = acc + kp * (x_ref - q[v, ax]) + kv * (vel + acc * tau - p[v, ax])
                continue
            use_pos, use_vel, use_acc = use[0, v, ax], use[1, v, ax], use[2, v, ax]
            ff = acc if use_acc else 0.0
            v_ref = vel + ff * tau
            x_ref = pos + (vel * tau if use_vel else 0.0) + 0.5 * ff * tau * tau
            c = ff + (kp * (x_ref - q[v, ax]) if use_pos else 0.0)
            damp_to = v_ref if use_vel else 0.0
            cmd[ax] = c + (kv * (damp_to - p[v, ax]) if use_vel or use_pos else 0.0)
        cx, cy = limit_norm(cmd[0], cmd[1], max_accel)
        ax_ = accel[v, 0] + blend * (cx - accel[v, 0])
        ay_ = accel[v, 1] + blend * (cy - accel[v, 1])
        accel[v, 0], accel[v, 1] = ax_, ay_
        if gust.shape[0]:
            ax_, ay_ = ax_ + gust[k, 0], ay_ + gust[k, 1]
        px, py = limit_norm(p[v, 0] + dt_s * ax_, p[v, 1] + dt_s * ay_, max_speed)
        q[v, 0] = q[v, 0] + 0.5 * dt_s * (p[v, 0] + px)
        q[v, 1] = q[v, 1] + 0.5 * dt_s * (p[v, 1] + py)
        p[v, 0], p[v, 1] = px, py


def _rows(idx: np.ndarray, n: int) -> np.ndarray | slice:
    """`idx` as a slice when it selects every vehicle in order (views, not copies)."""
    return slice(None) if len(idx) == n else idx


def make_dynamics(params: Params, n: int, gust_rngs: list[np.random.Generator]) -> Dynamics:
    """The dynamics model the params name."""
    if params.vehicle_model == "ideal":
        return IdealDynamics()
    return AutopilotDynamics(params, n, gust_rngs)
