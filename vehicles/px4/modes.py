"""PX4's mode transitions on the served vehicles: who flies a vehicle after each switch.

PX4's modes and their custom_mode encoding are `cosim.mavlink.px4modes`'; this is what
entering one does. OFFBOARD goes to the client whose setpoint stream is fresh, else back
to the MAP controller (in a swarm); every other mode is the autopilot's own (SELF) and
holds the current position. DO_SET_MODE's parameters are read here, once.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.px4modes import (
    AUTO_SUBS,
    MAIN_AUTO,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    SUB_MISSION,
    SUB_RTL,
    SUB_TAKEOFF,
    mode_name,
)
from cosim.vehicles.px4.missions import MISSION
from cosim.vehicles.px4.rally import return_target
from cosim.vehicles.px4.state import ACK, CLIENT, COMPANION, SELF, Px4State


def set_mode(s: Px4State, i: int, main: int, sub: int, t_s: float, q: np.ndarray) -> None:
    """Enter a mode; SELF modes hold the current horizontal position."""
    old = (int(s.main[i]), int(s.sub[i]))
    s.main[i], s.sub[i] = main, sub
    if main != MAIN_OFFBOARD:
        previous = int(s.owner[i])
        s.owner[i] = SELF
        s.hold_xy[i] = q[i]
        s.z_target_m[i] = s.z_m[i]
        if previous == CLIENT:
            s.event(t_s, "handback", i, to="autopilot", mode=mode_name(main, sub))
    if (main, sub) != old:
        s.event(t_s, "mode", i, mode=mode_name(main, sub))


def take_over(s: Px4State, i: int, t_s: float) -> None:
    """A client's fresh setpoint stream flies vehicle i (OFFBOARD, CLIENT)."""
    if s.owner[i] != CLIENT:
        s.event(t_s, "takeover", i)
        s.statustext(i, "Offboard: flown by a client", mav.MAV_SEVERITY_NOTICE)
    s.main[i], s.sub[i] = MAIN_OFFBOARD, 0
    s.owner[i] = CLIENT


def enter_offboard(s: Px4State, i: int, t_s: float, q: np.ndarray) -> int:
    """DO_SET_MODE OFFBOARD: a fresh client stream → CLIENT; none, in a swarm → back to
    the MAP controller; none and no controller → refused (PX4: TEMPORARILY_REJECTED)."""
    if s.client_fresh(i, t_s):
        take_over(s, i, t_s)
    elif s.companions:
        was = int(s.owner[i])
        s.main[i], s.sub[i] = MAIN_OFFBOARD, 0
        s.owner[i] = COMPANION
        s.z_target_m[i] = -s.params.h
        if was != COMPANION:
            s.event(t_s, "handback", i, to="controller")
            s.statustext(i, "Offboard: back to the MAP controller", mav.MAV_SEVERITY_NOTICE)
    else:
        return mav.MAV_RESULT_TEMPORARILY_REJECTED
    return ACK


def enter_mission(s: Px4State, i: int, t_s: float, q: np.ndarray) -> int:
    """AUTO.MISSION: refused without a mission (PX4: not possible); resumes at the
    current item, or starts over after a finished mission. Taking a vehicle from its MAP
    controller is a takeover (event, STATUSTEXT), as a client's."""
    if s.missions.count(i, MISSION) == 0:
        s.statustext(i, "Mission start denied! No valid mission", mav.MAV_SEVERITY_CRITICAL)
        return mav.MAV_RESULT_TEMPORARILY_REJECTED
    was = int(s.owner[i])
    if s.progress.finished[i]:
        s.progress.restart(i)
    set_mode(s, i, MAIN_AUTO, SUB_MISSION, t_s, q)
    if was == COMPANION:
        s.event(t_s, "takeover", i, by="mission")
        s.statustext(i, "Mission: flown by its mission", mav.MAV_SEVERITY_NOTICE)
    return ACK


def do_set_mode(s: Px4State, i: int, p: list[float], t_s: float, q: np.ndarray) -> int:
    """MAV_CMD_DO_SET_MODE (param1 base mode with the custom flag, param2 main, param3
    sub mode): the result code its ACK carries."""
    if not all(math.isfinite(v) for v in p[:2]):
        return mav.MAV_RESULT_DENIED
    if not int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return mav.MAV_RESULT_UNSUPPORTED
    main, sub = int(p[1]), int(p[2]) if math.isfinite(p[2]) else 0
    if main == MAIN_OFFBOARD:
        return enter_offboard(s, i, t_s, q)
    if main == MAIN_AUTO and sub == SUB_MISSION:
        return enter_mission(s, i, t_s, q)
    if main == MAIN_AUTO and sub in AUTO_SUBS:
        if sub == SUB_TAKEOFF and not s.armed[i]:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        set_mode(s, i, main, sub, t_s, q)
        if sub == SUB_TAKEOFF:
            s.z_target_m[i] = -s.param_values[i]["MIS_TAKEOFF_ALT"]
        if sub == SUB_RTL:
            s.hold_xy[i], s.z_target_m[i] = return_target(s, i, q)
        return ACK
    if main == MAIN_POSCTL:
        set_mode(s, i, main, 0, t_s, q)
        return ACK
    return mav.MAV_RESULT_UNSUPPORTED
