"""AUTO.MISSION on a served vehicle: it flies its stored mission item by item, as PX4's
navigator does.

Per step, each vehicle in AUTO.MISSION (few: a loop over them) runs its current item:
NAV_TAKEOFF climbs where it is; NAV_WAYPOINT flies to the item at the cruise speed
(MPC_XY_CRUISE, or DO_CHANGE_SPEED's), reached within its acceptance radius (param2, else
NAV_ACC_RAD) and NAV_MC_ALT_RAD, then holds param1 seconds — with no hold it passes
through at speed; NAV_LOITER_TIME holds param1 s, NAV_LOITER_UNLIM for ever, NAV_DELAY
param1 s where it is; NAV_LAND flies there and lands (the disarm follows);
NAV_RETURN_TO_LAUNCH switches to AUTO.RTL; DO_JUMP repeats (param2 times) from its
target; DO_CHANGE_SPEED sets the speed; the payload commands are no-ops.

Each reached item is announced (MISSION_ITEM_REACHED on every link); after the last the
vehicle holds where it is, still in AUTO.MISSION, the mission complete (PX4's multicopter
"Mission finished, loitering"). A mission started on the ground while armed climbs first,
to the first item's altitude or MIS_TAKEOFF_ALT, whichever is higher (PX4's vertical
takeoff). The commands and the message that move the current item are here too
(MISSION_START, DO_SET_MISSION_CURRENT, MISSION_SET_CURRENT), and MISSION_CURRENT.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.px4modes import MAIN_AUTO, SUB_LOITER, SUB_MISSION, SUB_RTL
from cosim.vehicles.px4.geo import local_xy
from cosim.vehicles.px4.missions import MISSION, Item
from cosim.vehicles.px4.modes import enter_mission, set_mode
from cosim.vehicles.px4.rally import return_target
from cosim.vehicles.px4.state import ACK, Command, Px4State, Reply

if TYPE_CHECKING:
    from cosim.vehicles.dynamics import Setpoints

APPROACH_GAIN_PER_S = 1.0  # slowing down to a stop at a waypoint: v = gain · distance
NO_MISSION_TOTAL = 65535  # MISSION_CURRENT.total without a mission (PX4: UINT16_MAX)
RELATIVE_FRAMES = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
GLOBAL_FRAMES = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT, *RELATIVE_FRAMES)
#: the navigation commands a vehicle flies to (the others are done at once)
NAV_COMMANDS = (
    mav.MAV_CMD_NAV_WAYPOINT,
    mav.MAV_CMD_NAV_TAKEOFF,
    mav.MAV_CMD_NAV_LOITER_TIME,
    mav.MAV_CMD_NAV_LOITER_UNLIM,
    mav.MAV_CMD_NAV_LAND,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mav.MAV_CMD_NAV_DELAY,
)


# ----------------------------------------------------------------------------- flying


def fly(s: Px4State, sp: Setpoints, q: np.ndarray, t_s: float, dt_s: float) -> None:
    """The setpoints of the vehicles flying their mission (after the autopilot's own)."""
    prog = s.progress
    for i in np.flatnonzero(s.in_mission() & s.armed):
        i = int(i)
        if prog.seen[i] != s.missions.version[MISSION][i]:  # a new upload: start over
            prog.seen[i] = s.missions.version[MISSION][i]
            prog.restart(i)
            items = s.missions.items(i, MISSION)
            nav = [k for k, it in enumerate(items) if it.command in NAV_COMMANDS]
            prog.last_nav[i] = nav[-1] if nav else -1
            if s.missions.count(i, MISSION) == 0:  # cleared in flight: hold where it is
                prog.finished[i] = True
                s.hold_xy[i], s.z_target_m[i] = q[i], s.z_m[i]
        if prog.finished[i]:  # complete: hold there
            _hold(sp, i, s.hold_xy[i], t_s)
            continue
        if not prog.started[i]:
            prog.started[i] = True
            prog.speed_mps[i] = s.param_values[i]["MPC_XY_CRUISE"]
            prog.takeoff_first[i] = not s.in_air[i] and not _starts_with_takeoff(s, i)
        _run(s, sp, q, i, t_s)


def _starts_with_takeoff(s: Px4State, i: int) -> bool:
    items = s.missions.items(i, MISSION)
    seq = int(s.progress.current[i])
    return seq < len(items) and items[seq].command == mav.MAV_CMD_NAV_TAKEOFF


def _run(s: Px4State, sp: Setpoints, q: np.ndarray, i: int, t_s: float) -> None:
    """Vehicle i's current item: the do-commands before it at once, then its setpoint."""
    prog, items = s.progress, s.missions.items(i, MISSION)
    if prog.takeoff_first[i]:
        z_m = min(-s.param_values[i]["MIS_TAKEOFF_ALT"], _first_z(s, q, i))
        dist_m = _steer(s, sp, q, i, q[i], z_m, stop=True)
        if dist_m < 0 or not _arrived(s, q, i, q[i], z_m, None, dist_m):
            return
        prog.takeoff_first[i] = False
    for _ in range(len(items) + 1):  # each do-command moves on; a jump loop is bounded
        seq = int(prog.current[i])
        if seq >= len(items):
            _finish(s, i, t_s, q)
            return
        item = items[seq]
        if item.command not in NAV_COMMANDS:
            _do(s, i, item)
            continue
        if not _nav(s, sp, q, i, item, t_s):
            return
        if s.main[i] != MAIN_AUTO or s.sub[i] != SUB_MISSION:  # RTL: the mission has ended
            return
    s.statustext(i, "Mission: DO_JUMP loop without a waypoint", mav.MAV_SEVERITY_CRITICAL)
    _finish(s, i, t_s, q)


def _first_z(s: Px4State, q: np.ndarray, i: int) -> float:
    """NED z of the first navigation item from the current one (0: none)."""
    for item in s.missions.items(i, MISSION)[int(s.progress.current[i]) :]:
        if item.command in NAV_COMMANDS and item.frame in GLOBAL_FRAMES:
            return min(_target(s, q, i, item)[1], 0.0)
    return 0.0


def _do(s: Px4State, i: int, item: Item) -> None:
    """A do-command: DO_CHANGE_SPEED, DO_JUMP, or a payload no-op; then the next item."""
    prog = s.progress
    if item.command == mav.MAV_CMD_DO_CHANGE_SPEED:  # param2 ≤ 0 (PX4's −1): the default
        default_mps = s.param_values[i]["MPC_XY_CRUISE"]
        prog.speed_mps[i] = item.param2 if item.param2 > 0 else default_mps
    finite = math.isfinite(item.param1) and math.isfinite(item.param2)
    if item.command == mav.MAV_CMD_DO_JUMP and finite:  # (NaN: no jump)
        key = (i, item.seq)
        left = prog.jumps.setdefault(key, int(item.param2))
        if left > 0 and 0 <= int(item.param1) < s.missions.count(i, MISSION):
            prog.jumps[key] = left - 1
            prog.go_to(i, int(item.param1))
            return
    prog.go_to(i, item.seq + 1)


def _nav(s: Px4State, sp: Setpoints, q: np.ndarray, i: int, item: Item, t_s: float) -> bool:
    """Fly toward a navigation item; True once it is done (the next item is current)."""
    prog, cmd = s.progress, item.command
    if cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        _reached(s, i, item.seq)
        prog.finished[i] = True
        set_mode(s, i, MAIN_AUTO, SUB_RTL, t_s, q)
        s.hold_xy[i], s.z_target_m[i] = return_target(s, i, q)
        return True
    xy, z = _target(s, q, i, item)
    if cmd in (mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_NAV_DELAY):
        xy = q[i]  # PX4's multicopter takeoff climbs where it is; a delay waits there
    if cmd == mav.MAV_CMD_NAV_LAND:
        return _land(s, sp, q, i, item, xy, t_s)
    holds = cmd != mav.MAV_CMD_NAV_WAYPOINT or item.param1 > 0 or _last_nav(s, i, item.seq)
    if not math.isnan(prog.hold_until_s[i]):  # reached: hold there
        _hold(sp, i, s.hold_xy[i], t_s)
        if cmd == mav.MAV_CMD_NAV_LOITER_UNLIM or t_s < prog.hold_until_s[i]:
            return False
        prog.go_to(i, item.seq + 1)
        return True
    radius_m = item.param2 if cmd == mav.MAV_CMD_NAV_WAYPOINT and item.param2 > 0 else None
    if not _arrived(s, q, i, xy, z, radius_m, _steer(s, sp, q, i, xy, z, stop=holds)):
        return False
    _reached(s, i, item.seq)
    timed = (mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_TIME, mav.MAV_CMD_NAV_DELAY)
    hold_s = item.param1 if cmd in timed else 0
    if hold_s > 0 or cmd == mav.MAV_CMD_NAV_LOITER_UNLIM:  # (a NaN hold is none)
        prog.hold_until_s[i] = t_s + (hold_s if hold_s > 0 else 0.0)
        s.hold_xy[i] = xy
        return False
    prog.go_to(i, item.seq + 1)
    return True


def _land(s, sp, q, i: int, item: Item, xy: np.ndarray, t_s: float) -> bool:
    """NAV_LAND: fly there at the current altitude, then descend (landing detection and
    the disarm after it are the flight's); done on the ground."""
    prog = s.progress
    if not prog.landing[i]:
        dist_m = _steer(s, sp, q, i, xy, s.z_m[i], stop=True)
        if dist_m < 0 or dist_m > s.param_values[i]["NAV_ACC_RAD"]:
            return False
        prog.landing[i] = True
        s.hold_xy[i] = xy
    _hold(sp, i, s.hold_xy[i], t_s)
    s.z_target_m[i] = 0.0
    if s.in_air[i]:
        return False
    _reached(s, i, item.seq)
    _finish(s, i, t_s, q)  # landed: complete (`landing` stays set: the disarm follows)
    return False


def _finish(s: Px4State, i: int, t_s: float, q: np.ndarray) -> None:
    """After the last item: the mission is complete; the vehicle holds where it is."""
    s.progress.finished[i] = True
    s.hold_xy[i] = q[i]
    s.z_target_m[i] = 0.0 if s.progress.landing[i] else s.z_m[i]  # a landing goes on down
    s.statustext(i, "Mission finished, loitering", mav.MAV_SEVERITY_INFO)
    s.event(t_s, "mission_finished", i)
    _announce(s, i)


def _reached(s: Px4State, i: int, seq: int) -> None:
    """Item seq reached: MISSION_ITEM_REACHED on every link, once."""
    if s.progress.reached[i] != seq:
        s.progress.reached[i] = seq
        s.broadcast(i, mav.MAVLink_mission_item_reached_message(seq))
        s.count("mission items reached")


def _last_nav(s: Px4State, i: int, seq: int) -> bool:
    """No navigation item follows item seq (the vehicle stops at it)."""
    return seq >= s.progress.last_nav[i]


def _target(s: Px4State, q: np.ndarray, i: int, item: Item) -> tuple[np.ndarray, float]:
    """An item's local position (x, y) and NED z; lat/lon 0 (or not global): here, and a
    NaN altitude: the current one."""
    xy = q[i].copy()
    if item.frame in GLOBAL_FRAMES and (item.x, item.y) != (0, 0):
        xy = np.array(local_xy(s.params, item.lat_deg, item.lon_deg))
    alt_m = float(item.z)
    if not math.isfinite(alt_m) or item.frame not in GLOBAL_FRAMES:
        return xy, float(s.z_m[i])
    if item.frame in RELATIVE_FRAMES:
        return xy, -alt_m
    return xy, -(alt_m - s.params.home_alt_m)


def _steer(s, sp, q, i: int, xy: np.ndarray, z_m: float, *, stop: bool) -> float:
    """Velocity setpoint toward (xy, z) at the mission speed (slowing to a stop there when
    `stop`); the horizontal distance left, or −1 while the altitude is still far off for
    a climb from the ground (no horizontal move below half the target height)."""
    s.z_target_m[i] = z_m
    delta = np.asarray(xy, dtype=float) - q[i]
    dist_m = float(np.hypot(*delta))
    speed = min(s.progress.speed_mps[i], s.param_values[i]["MPC_XY_VEL_MAX"])
    if stop:
        speed = min(speed, APPROACH_GAIN_PER_S * dist_m)
    vel = delta / dist_m * speed if dist_m > 0 else np.zeros(2)
    low = s.z_m[i] > 0.5 * z_m  # NED: still below half the target height
    sp.vel[i] = 0.0 if low else vel
    sp.pos[i], sp.acc[i] = q[i], 0.0
    sp.use[0, i, :], sp.use[1, i, :], sp.use[2, i, :] = False, True, False
    return -1.0 if low and z_m < 0 else dist_m


def _hold(sp: Setpoints, i: int, xy: np.ndarray, t_s: float) -> None:
    """Position setpoint: hold at xy."""
    sp.pos[i], sp.vel[i], sp.acc[i] = xy, 0.0, 0.0
    sp.use[0, i, :], sp.use[1, i, :], sp.use[2, i, :] = True, False, False
    sp.t_target_s[i] = t_s


def _arrived(s, q, i: int, xy, z_m: float, radius_m: float | None, dist_m: float) -> bool:
    """Within the acceptance radius horizontally and NAV_MC_ALT_RAD vertically."""
    radius_m = radius_m or s.param_values[i]["NAV_ACC_RAD"]
    alt_ok = abs(s.z_m[i] - z_m) <= s.param_values[i]["NAV_MC_ALT_RAD"]
    return 0 <= dist_m <= radius_m and alt_ok


# ----------------------------------------------------------------------------- commands


def _mission_start(s: Px4State, c: Command) -> int:
    """MAV_CMD_MISSION_START as PX4's commander: denied without a mission or with param1
    not in −1 … count − 1; else armed (home here) and in AUTO.MISSION from param1 (−1:
    the current item); param2 (the last item) is ignored, as PX4 does."""
    count, first = s.missions.count(c.i, MISSION), c.p[0]
    if count == 0:
        s.statustext(c.i, "Mission start denied! No valid mission", mav.MAV_SEVERITY_CRITICAL)
        return mav.MAV_RESULT_DENIED
    if not math.isfinite(first) or not -1 <= first < count:
        return mav.MAV_RESULT_DENIED
    if first >= 0:
        s.progress.restart(c.i, int(first))
    if not s.armed[c.i]:
        s.armed[c.i] = True
        s.home_xy[c.i] = c.q[c.i]
        s.event(c.t_s, "armed", c.i)
    return enter_mission(s, c.i, c.t_s, c.q)


def _set_current(s: Px4State, c: Command) -> int:
    """MAV_CMD_DO_SET_MISSION_CURRENT as PX4's navigator: param1 the item (−1: keep),
    param2 1 resets the jump counters; DENIED for other param2 values or a NaN item,
    FAILED for an item not in the mission."""
    count, seq = s.missions.count(c.i, MISSION), c.p[0]
    if c.p[1] not in (0.0, 1.0) or not math.isfinite(seq):
        return mav.MAV_RESULT_DENIED
    if int(seq) >= count or (seq < 0 and seq != -1):
        return mav.MAV_RESULT_FAILED
    seq_i = int(s.progress.current[c.i]) if seq == -1 else int(seq)
    if c.p[1] == 1:
        s.progress.restart(c.i, seq_i)
    else:
        s.progress.go_to(c.i, seq_i)
    _announce(s, c.i)
    return ACK


def set_current(s: Px4State, i: int, msg, link: object) -> list[Reply]:
    """MISSION_SET_CURRENT (the message): the item flown next; no reply but MISSION_CURRENT
    (PX4: STATUSTEXT when it is not in the mission)."""
    if not s.for_me(i, msg):
        return []
    if not 0 <= msg.seq < s.missions.count(i, MISSION):
        s.statustext(i, "WPM: WP CURR CMD: Not in list", mav.MAV_SEVERITY_ERROR)
        return []
    s.progress.go_to(i, int(msg.seq))
    _announce(s, i)
    return []


def _announce(s: Px4State, i: int) -> None:
    """MISSION_CURRENT due at once on every link (PX4 sends it when the current item
    changes)."""
    for due in s.streams.next_s.values():
        due["mission_current"][i] = 0.0


#: MAV_CMD → handler (s, c: Command) -> Outcome
MISSION_COMMANDS: dict[int, Callable] = {
    mav.MAV_CMD_MISSION_START: _mission_start,
    mav.MAV_CMD_DO_SET_MISSION_CURRENT: _set_current,
}
#: messages → handler (s, i, msg, link) -> replies
FLIGHT_SERVICES: dict[str, Callable] = {"MISSION_SET_CURRENT": set_current}


# ----------------------------------------------------------------------------- stream


def mission_current(s: Px4State, ids: np.ndarray, q, p, t_s: float) -> dict:
    """MISSION_CURRENT as PX4: the current item, the total (65535: no mission) and the
    state — complete, active (AUTO.MISSION), paused (AUTO.LOITER after a start), not
    started, or unknown (no mission, or another mode after a start)."""
    prog = s.progress
    total = s.missions.counts[MISSION][ids]
    mission_mode = s.in_mission()[ids]
    paused = (s.main[ids] == MAIN_AUTO) & (s.sub[ids] == SUB_LOITER)
    state = np.select(
        [total == 0, prog.finished[ids], mission_mode, paused & prog.started[ids],
         prog.reached[ids] < 0],
        [mav.MISSION_STATE_UNKNOWN, mav.MISSION_STATE_COMPLETE, mav.MISSION_STATE_ACTIVE,
         mav.MISSION_STATE_PAUSED, mav.MISSION_STATE_NOT_STARTED],
        mav.MISSION_STATE_UNKNOWN,
    )  # fmt: skip
    seq = np.minimum(prog.current[ids], np.maximum(total - 1, 0))
    return {
        "seq": seq,
        "total": np.where(total == 0, NO_MISSION_TOTAL, total),
        "mission_state": state,
        "mission_mode": 0,
    }
