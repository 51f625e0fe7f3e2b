"""Point-mass vehicle dynamics behind one protocol, vectorised over the whole fleet.

A setpoint is a trajectory sample: position and velocity that should hold at
`t_target_s`, plus an acceleration feed-forward. Extrapolated to time t with the
feed-forward it gives the reference the vehicle tracks. Altitude is held at h: the
models are planar (x north, y east), z setpoints are accepted and ignored.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from cosim.params import Params
from vehicles import kernels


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
    ) -> None: ...


class IdealDynamics:
    """The paper's double integrator, tracking the command exactly.

    Per axis, the most specific command wins: acceleration (exact zero-order hold),
    else velocity (p := v, q integrates it), else position (q := x, p := 0); with no
    command at all the vehicle coasts.
    """

    def step(
        self, q: np.ndarray, p: np.ndarray, sp: Setpoints, idx: np.ndarray, t_s: float, dt_s: float
    ) -> None:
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


class AutopilotDynamics:
    """Setpoint tracking like a multicopter's position controller.

    a_cmd = a_ff + kp (x_ref − q) + kv (v_ref − p), with (x_ref, v_ref) the setpoint
    extrapolated to now; the command is limited in norm, reached through a first-order
    response of time constant τ, disturbed by optional white gusts (one generator per
    vehicle), and the speed is limited. Velocity is damped toward 0 when only a
    position is commanded.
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
        #: step with the compiled loop (`kernels.autopilot_step`), else the numpy reference
        self.compiled = True

    def _command(self, q, p, sp: Setpoints, idx: np.ndarray, t_s: float) -> np.ndarray:
        """Limited acceleration command of the vehicles in idx."""
        tau = (t_s - sp.t_target_s[idx])[:, None]
        use_acc, use_vel, use_pos = sp.use_acc[idx], sp.use_vel[idx], sp.use_pos[idx]
        acc, vel, pos = sp.acc[idx], sp.vel[idx], sp.pos[idx]
        if use_acc.all() and use_vel.all() and use_pos.all():  # the controller's setpoints
            x_ref = pos + (vel + 0.5 * acc * tau) * tau
            cmd = acc + self.kp * (x_ref - q[idx]) + self.kv * (vel + acc * tau - p[idx])
            return _limit_norm(cmd, self.max_accel)
        ff = np.where(use_acc, acc, 0.0)
        v_ref = vel + ff * tau
        x_ref = pos + np.where(use_vel, vel * tau, 0.0) + 0.5 * ff * tau * tau
        cmd = ff + np.where(use_pos, self.kp * (x_ref - q[idx]), 0.0)
        damp_to = np.where(use_vel, v_ref, 0.0)
        cmd += np.where(use_vel | use_pos, self.kv * (damp_to - p[idx]), 0.0)
        return _limit_norm(cmd, self.max_accel)

    def step(
        self, q: np.ndarray, p: np.ndarray, sp: Setpoints, idx: np.ndarray, t_s: float, dt_s: float
    ) -> None:
        blend = 1.0 if self.tau_s == 0 else 1.0 - np.exp(-dt_s / self.tau_s)
        if self.compiled:
            self._step_compiled(q, p, sp, idx, t_s, dt_s, blend)
            return
        idx = _rows(idx, len(q))
        cmd = self._command(q, p, sp, idx, t_s)
        a = self.accel[idx] + blend * (cmd - self.accel[idx])
        self.accel[idx] = a
        if self.gust_std > 0:
            ids = np.arange(len(q))[idx]
            a = a + self.gust_std * np.stack([self.gust_rngs[i].standard_normal(2) for i in ids])
        new_p = _limit_norm(p[idx] + dt_s * a, self.max_speed)
        q[idx] = q[idx] + 0.5 * dt_s * (p[idx] + new_p)
        p[idx] = new_p


    def _step_compiled(self, q, p, sp: Setpoints, idx, t_s: float, dt_s: float, blend: float):
        """`step` in one compiled pass (same operations, same order)."""
        idx = np.asarray(idx, dtype=np.intp)
        gust = _NO_GUST
        if self.gust_std > 0:
            ids = np.arange(len(q))[idx]
            gust = self.gust_std * np.stack([self.gust_rngs[i].standard_normal(2) for i in ids])
        cfg = (t_s, dt_s, self.kp, self.kv, blend, self.max_accel, self.max_speed)
        kernels.autopilot_step(
            q, p, sp.pos, sp.vel, sp.acc, sp.use, sp.t_target_s, self.accel, idx, gust,
            np.array(cfg, dtype=np.float64),
        )  # fmt: skip


_NO_GUST = np.zeros((0, 2))


def _rows(idx: np.ndarray, n: int) -> np.ndarray | slice:
    """`idx` as a slice when it selects every vehicle in order (views, not copies)."""
    return slice(None) if len(idx) == n else idx


def _limit_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """Scale rows of v whose norm exceeds limit back onto it."""
    norm = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
    over = norm > limit
    if not over.any():
        return v
    out = v.copy()
    out[over] *= (limit / norm[over])[:, None]
    return out


def make_dynamics(params: Params, n: int, gust_rngs: list[np.random.Generator]) -> Dynamics:
    """The dynamics model the params name."""
    if params.vehicle_model == "ideal":
        return IdealDynamics()
    return AutopilotDynamics(params, n, gust_rngs)
