"""numpy reference of the vehicles' compiled loops: autopilot step, setpoint checks, telemetry."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.messages import (
    ACC_BITS,
    AUTOPILOT_COMPID,
    FORCE_BIT,
    LOCAL_POSITION,
    POS_BITS,
    SETPOINT,
    VEL_BITS,
)
from cosim.vehicles.dynamics import AutopilotDynamics, Setpoints, _rows
from cosim.vehicles.endpoint import VERDICTS, FleetEndpoint

_POS_BITS = np.array(POS_BITS, dtype=np.uint16)
_VEL_BITS = np.array(VEL_BITS, dtype=np.uint16)
_ACC_BITS = np.array(ACC_BITS, dtype=np.uint16)


def _limit_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """Scale rows of v whose norm exceeds limit back onto it."""
    norm = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
    over = norm > limit
    if not over.any():
        return v
    out = v.copy()
    out[over] *= (limit / norm[over])[:, None]
    return out


class NumpyAutopilot(AutopilotDynamics):
    """`AutopilotDynamics` stepped in numpy (the compiled step's reference)."""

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


class NumpyEndpoint(FleetEndpoint):
    """`FleetEndpoint` with setpoint checks and telemetry in numpy (the compiled loops'
    reference)."""

    def receive_setpoints(self, batch: FrameBatch, link: np.ndarray, t_s: float) -> np.ndarray:
        parsed = SETPOINT.parse(batch)
        f = parsed.fields
        self.counters["setpoint_frames"] += len(batch)
        reasons = self._refusal_reasons(parsed, link)
        refused = np.zeros(len(batch), dtype=bool)
        for reason, bad in reasons.items():
            new = bad & ~refused
            if new.any():
                self._refuse(reason, link[new], t_s, quiet=reason == VERDICTS[-1])
            refused |= bad
        ok = ~refused
        self._apply(f, link[ok], ok)
        self.counters["setpoints_accepted"] += int(np.count_nonzero(ok))
        return ok

    def _refusal_reasons(self, parsed, link: np.ndarray) -> dict[str, np.ndarray]:
        """Why each frame is refused, by reason (checked in this order); {} if none is."""
        f = parsed.fields
        target_sys, target_comp = f["target_system"], f["target_component"]
        checks = {
            "bad frame or checksum": ~parsed.valid,
            "wrong target system": (target_sys != self.sysids[link]) & (target_sys != 0),
            "wrong target component": (target_comp != AUTOPILOT_COMPID) & (target_comp != 0),
            "frame other than MAV_FRAME_LOCAL_NED": f["coordinate_frame"]
            != mav.MAV_FRAME_LOCAL_NED,
            "force setpoint (type_mask 512)": (f["type_mask"] & FORCE_BIT) != 0,
            VERDICTS[-1]: self.blocked[link],
        }
        any_bad = np.logical_or.reduce(list(checks.values()))
        return checks if any_bad.any() else {}

    def _apply(self, f: dict[str, np.ndarray], vehicles, ok: np.ndarray) -> None:
        """Store accepted setpoints (frame x north, y east → model x, y)."""
        if not ok.all():
            f = {k: v[ok] for k, v in f.items()}
        if len(vehicles) == self.n and (vehicles == np.arange(self.n)).all():
            vehicles = slice(None)  # the common case: every vehicle, assigned as views
        sp = self.setpoints
        for dst, (kx, ky) in (
            (sp.pos, ("x", "y")),
            (sp.vel, ("vx", "vy")),
            (sp.acc, ("afx", "afy")),
        ):
            dst[vehicles, 0] = f[kx]
            dst[vehicles, 1] = f[ky]
        mask = f["type_mask"][:, None]
        sp.use_pos[vehicles] = (mask & _POS_BITS) == 0
        sp.use_vel[vehicles] = (mask & _VEL_BITS) == 0
        sp.use_acc[vehicles] = (mask & _ACC_BITS) == 0
        sp.t_target_s[vehicles] = f["time_boot_ms"] * 1e-3

    def telemetry(self, q: np.ndarray, p: np.ndarray, idx: np.ndarray, t_ms: int) -> FrameBatch:
        self.counters["telemetry_frames"] += len(idx)
        fields = {
            "time_boot_ms": t_ms,
            "x": q[idx, 0],
            "y": q[idx, 1],
            "z": -self.altitude_m,
            "vx": p[idx, 0],
            "vy": p[idx, 1],
        }
        return LOCAL_POSITION.pack(
            fields, sysid=self.sysids[idx], compid=AUTOPILOT_COMPID, seq=self._next_seq(idx)
        )
