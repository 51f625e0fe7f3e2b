"""A client's SET_POSITION_TARGET_LOCAL_NED to a served vehicle: PX4's offboard setpoints.

Taken in the local NED frame or the body frame (rotated by the heading, a position then
an offset from the vehicle), honouring type_mask (`cosim.mavlink.px4modes`) and
ignoring NaN fields as PX4 does; force setpoints are refused. The latest one is kept
per vehicle (`ClientSetpoint`); while the vehicle is armed in OFFBOARD, a setpoint
takes it over from its MAP controller (`cosim.vehicles.px4.modes.take_over`).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.px4modes import AXIS_BITS, FORCE_BIT, MAIN_OFFBOARD, YAW_BIT
from cosim.vehicles.px4.modes import take_over
from cosim.vehicles.px4.state import ClientSetpoint, Px4State, Reply

FRAMES = (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_NED)
_AXIS_BITS = np.array(AXIS_BITS)


def on_setpoint(s: Px4State, i: int, msg, t_s: float, q: np.ndarray) -> list[Reply]:
    """Keep a client's setpoint for vehicle i (no reply); take the vehicle over if it
    flies OFFBOARD armed."""
    if not s.for_me(i, msg):
        return []
    mask = int(msg.type_mask)
    if msg.coordinate_frame not in FRAMES or (mask & FORCE_BIT):
        s.count("setpoints refused: frame or force")
        return []
    use = (mask & _AXIS_BITS) == 0
    pos = np.array([msg.x, msg.y, msg.z], dtype=float)
    vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
    acc = np.array([msg.afx, msg.afy, msg.afz], dtype=float)
    values = np.stack([pos, vel, acc])
    finite = np.isfinite(values)
    use &= finite  # NaN fields are ignored, as PX4 does
    if msg.coordinate_frame == mav.MAV_FRAME_BODY_NED:
        values = _body_to_local(s, i, values, finite, q)
    yaw = float(msg.yaw) if not mask & YAW_BIT and math.isfinite(msg.yaw) else None
    s.client[i] = ClientSetpoint(t_s, *np.where(finite, values, 0.0), use, yaw)
    s.count("client setpoints")
    if s.main[i] == MAIN_OFFBOARD and s.armed[i]:
        take_over(s, i, t_s)
    return []


def _body_to_local(
    s: Px4State, i: int, values: np.ndarray, finite: np.ndarray, q: np.ndarray
) -> np.ndarray:
    """Body-frame (3, 3) position, velocity, acceleration rotated by vehicle i's heading;
    the position an offset from where it is."""
    c, sn = math.cos(s.yaw_rad[i]), math.sin(s.yaw_rad[i])
    rot = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    local = np.where(finite, values, 0.0) @ rot.T
    local[0, :2] += q[i]
    local[0, 2] += s.z_m[i]
    return local
