"""How the PX4 layer flies the served vehicles at each step, before the horizontal model.

The offboard loss failsafe (a client's stream older than COM_OF_LOSS_T: hold), the
setpoints of the vehicles the layer flies (a client's, or the autopilot's own modes),
and the altitude: first-order climb and descent toward a target, rate-limited as PX4
limits them, free fall when disarmed in the air, landing detection and auto-disarm.
The horizontal dynamics stay `cosim.vehicles.dynamics` (`Px4Dynamics` wraps them).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.px4modes import MAIN_AUTO, SUB_LAND, SUB_LOITER, SUB_RTL, SUB_TAKEOFF, mode_name
from cosim.vehicles.dynamics import Dynamics, Setpoints
from cosim.vehicles.px4.fence import check as check_fences
from cosim.vehicles.px4.mission_flight import fly as fly_missions
from cosim.vehicles.px4.mission_transfer import tick as transfer_tick
from cosim.vehicles.px4.modes import set_mode
from cosim.vehicles.px4.parameters import CLIMB_MPS, DESCENT_MPS, DISARM_AFTER_LAND_S, LAND_MPS
from cosim.vehicles.px4.standard_modes import track_changes as track_mode_changes
from cosim.vehicles.px4.state import CLIENT, ON_GROUND_Z_M, SELF, Px4State

GRAVITY_MPS2 = 9.81
Z_GAIN_PER_S = 2.0  # the altitude loop's gain: vz = 2 · (z target − z), then limited
TOUCHDOWN_Z_M = -0.01  # landing: this close to the ground counts as down
TAKEOFF_DONE_M = 0.05  # takeoff: this close to the target altitude ends it
RTL_HOME_M = 1.0  # RTL: this close to home, land


def step(s: Px4State, sp: Setpoints, q: np.ndarray, t_s: float, dt_s: float) -> None:
    """Before the horizontal step: failsafes, modes' setpoints, altitude and heading."""
    if np.isnan(s.home_xy[:, 0]).any():
        unset = np.isnan(s.home_xy[:, 0])
        s.home_xy[unset] = q[unset]
    for i in np.flatnonzero(s.owner == CLIENT):
        if not s.client_fresh(int(i), t_s):  # PX4: offboard lost → hold
            set_mode(s, int(i), MAIN_AUTO, SUB_LOITER, t_s, q)
            s.statustext(int(i), "Offboard signal lost: hold", mav.MAV_SEVERITY_WARNING)
    transfer_tick(s, t_s)
    _fly_clients(s, sp, t_s)
    _fly_own(s, sp, q, t_s)
    fly_missions(s, sp, q, t_s, dt_s)
    _vertical(s, t_s, dt_s)
    check_fences(s, q, t_s)
    track_mode_changes(s)


def _fly_clients(s: Px4State, sp: Setpoints, t_s: float) -> None:
    """The setpoints of the vehicles clients fly: their latest, altitude and yaw too."""
    for i in np.flatnonzero(s.owner == CLIENT):
        c = s.client[int(i)]
        sp.pos[i], sp.vel[i], sp.acc[i] = c.pos[:2], c.vel[:2], c.acc[:2]
        sp.use[:, i, :] = c.use[:, :2]
        sp.t_target_s[i] = t_s
        if c.use[0, 2]:
            s.z_target_m[i] = c.pos[2]
        elif c.use[1, 2]:
            s.z_target_m[i] = s.z_m[i] + c.vel[2]  # velocity: move toward z + vz·1 s
        if c.yaw is not None:
            s.yaw_rad[i] = c.yaw


def _fly_own(s: Px4State, sp: Setpoints, q: np.ndarray, t_s: float) -> None:
    """The setpoints of the vehicles in the autopilot's own modes: hold a position (home,
    on RTL, then land there)."""
    for i in np.flatnonzero(s.owner == SELF):
        sp.pos[i] = s.hold_xy[i] if np.isfinite(s.hold_xy[i]).all() else q[i]
        sp.vel[i] = sp.acc[i] = 0.0
        sp.use[0, i, :], sp.use[1, i, :], sp.use[2, i, :] = True, False, False
        sp.t_target_s[i] = t_s
        if s.main[i] == MAIN_AUTO and s.sub[i] == SUB_LAND:
            s.z_target_m[i] = 0.0
        rtl = s.main[i] == MAIN_AUTO and s.sub[i] == SUB_RTL
        if rtl and np.hypot(*(q[i] - s.hold_xy[i])) < RTL_HOME_M:  # home or a rally point
            set_mode(s, int(i), MAIN_AUTO, SUB_LAND, t_s, q)


def _vertical(s: Px4State, t_s: float, dt_s: float) -> None:
    """Climb and descent toward z_target, landing detection and auto-disarm, the end of
    a takeoff."""
    err_m = _climb(s, dt_s)
    _touchdown(s, t_s)
    done = (s.main == MAIN_AUTO) & (s.sub == SUB_TAKEOFF) & (np.abs(err_m) < TAKEOFF_DONE_M)
    for i in np.flatnonzero(done):  # hold where the climb ended (z target kept)
        s.main[i], s.sub[i] = MAIN_AUTO, SUB_LOITER
        s.event(t_s, "mode", int(i), mode=mode_name(MAIN_AUTO, SUB_LOITER))


def _climb(s: Px4State, dt_s: float) -> np.ndarray:
    """One first-order, rate-limited altitude step (free fall if disarmed in the air);
    returns the altitude error before it."""
    on_ground = ~s.armed & (s.z_m >= 0)
    err = s.z_target_m - s.z_m
    landing = s.landing()
    vz = np.clip(Z_GAIN_PER_S * err, -CLIMB_MPS, np.where(landing, LAND_MPS, DESCENT_MPS))
    falling = ~s.armed & (s.z_m < 0)  # disarmed in the air (a kill): free fall
    vz[falling] = s.vz_mps[falling] + GRAVITY_MPS2 * dt_s
    vz[on_ground] = 0.0
    s.vz_mps = vz
    s.z_m = np.minimum(s.z_m + vz * dt_s, 0.0)
    return err


def _touchdown(s: Px4State, t_s: float) -> None:
    """Landing detection (AUTO.LAND or a mission's landing down at the ground) and PX4's
    disarm after landing."""
    landing = s.landing()
    for i in np.flatnonzero(landing & (s.z_m >= TOUCHDOWN_Z_M) & np.isposinf(s.landed_since_s)):
        s.landed_since_s[i] = t_s
    airborne = s.z_m < ON_GROUND_Z_M
    s.landed_since_s[airborne] = math.inf
    due = s.armed & ~airborne & (t_s - s.landed_since_s >= DISARM_AFTER_LAND_S)
    for i in np.flatnonzero(due & landing):
        s.armed[i] = False
        s.event(t_s, "disarmed", int(i), reason="landed")


class FlownFleet(Protocol):
    """What `Px4Dynamics` needs of the PX4 layer (`Px4Fleet`)."""

    def step(self, sp: Setpoints, q: np.ndarray, p: np.ndarray, t_s: float, dt_s: float) -> None:
        """The layer's part of a step (`step` above)."""

    def flying(self, idx: np.ndarray) -> np.ndarray:
        """Which of vehicles idx move horizontally."""


class Px4Dynamics:
    """The served vehicles' dynamics: the PX4 layer first (failsafes, its setpoints,
    altitude), then the horizontal model for the vehicles off the ground."""

    def __init__(self, inner: Dynamics, px4: FlownFleet) -> None:
        self.inner = inner
        self.px4 = px4

    def step(self, q, p, sp: Setpoints, idx: np.ndarray, t_s: float, dt_s: float) -> None:
        """One step of vehicles idx: the PX4 layer, then the inner model for those flying
        (the others stand still)."""
        self.px4.step(sp, q, p, t_s, dt_s)
        idx = np.asarray(idx)
        moving = self.px4.flying(idx)
        if moving.all():  # the swarm's usual case: no copies
            self.inner.step(q, p, sp, idx, t_s, dt_s)
            return
        p[idx[~moving]] = 0.0
        if moving.any():
            self.inner.step(q, p, sp, idx[moving], t_s, dt_s)
