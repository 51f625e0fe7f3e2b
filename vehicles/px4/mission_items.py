"""Mission items on the wire and in the store: which frames and commands a served vehicle
accepts per mission type (PX4's `parse_mavlink_mission_item`, narrowed to what it flies),
and the conversion between MISSION_ITEM (float) / MISSION_ITEM_INT and the stored `Item`.

Frames: the global ones, GLOBAL (0) and GLOBAL_RELATIVE_ALT (3) in both messages,
GLOBAL_INT (5) and GLOBAL_RELATIVE_ALT_INT (6) in MISSION_ITEM_INT only (PX4 refuses them
in a float MISSION_ITEM), for positional commands; MISSION (2) for the others. The store
keeps global items in the integer frames (0 → 5, 3 → 6, x, y degE7), as PX4 keeps only
"altitude is relative"; a float download gives them back as 0 / 3 in degrees. A
non-positional item's x, y (param5, param6) are stored as integers: a float MISSION_ITEM's
are rounded.

Commands: a mission takes the commands the vehicle flies (`FLOWN_COMMANDS`) and payload
commands PX4 accepts that have nothing to move here (`NO_OP_COMMANDS`, skipped when the
mission is flown); a geofence its polygon vertices, circles and return point; rally points
only NAV_RALLY_POINT. A command PX4 knows in no set is UNSUPPORTED.

**PX4:** accepts more mission commands (NAV_LOITER_TO_ALT, ROI, VTOL, gimbal / winch /
gripper, DO_SET_HOME, DO_LAND_START, CONDITION_DELAY, …); here they are UNSUPPORTED. PX4
stores any positional command in a fence or rally upload; here a command of another
mission type is an ERROR both ways (PX4 refuses only fence and rally commands in a
mission). A float MISSION_ITEM with a non-finite or out-of-range latitude / longitude is
INVALID_PARAM5_X / INVALID_PARAM6_Y (PX4 stores it and lets the feasibility check fail);
a non-positional one's non-finite x, y (unused) are stored as 0.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mav

from cosim.vehicles.px4.missions import FENCE, MISSION, RALLY, Item

FRAME_MISSION = mav.MAV_FRAME_MISSION  # 2: no coordinates
FLOAT_FRAMES = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT)  # 0, 3
INT_FRAMES = (mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)  # 5, 6
TO_STORED_FRAME = dict(zip(FLOAT_FRAMES, INT_FRAMES, strict=True))  # 0 → 5, 3 → 6
TO_FLOAT_FRAME = dict(zip(INT_FRAMES, FLOAT_FRAMES, strict=True))  # 5 → 0, 6 → 3
DEG_E7 = 1e7  # MISSION_ITEM_INT's x, y: degrees · 1e7
INT32_MAX = 2**31 - 1

#: mission commands the vehicle flies (`cosim.vehicles.px4.mission_flight`)
FLOWN_COMMANDS = frozenset({
    mav.MAV_CMD_NAV_WAYPOINT,  # 16
    mav.MAV_CMD_NAV_LOITER_UNLIM,  # 17
    mav.MAV_CMD_NAV_LOITER_TIME,  # 19
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,  # 20 (frame MISSION only, as PX4)
    mav.MAV_CMD_NAV_LAND,  # 21
    mav.MAV_CMD_NAV_TAKEOFF,  # 22
    mav.MAV_CMD_NAV_DELAY,  # 93 (frame MISSION; MAVSDK's loiter_time_s)
    mav.MAV_CMD_DO_JUMP,  # 177
    mav.MAV_CMD_DO_CHANGE_SPEED,  # 178
})  # fmt: skip
#: payload commands PX4 accepts in a mission; stored, downloaded, and skipped in flight
NO_OP_COMMANDS = frozenset({
    mav.MAV_CMD_DO_SET_ROI_NONE,  # 197
    mav.MAV_CMD_DO_CONTROL_VIDEO,  # 200
    mav.MAV_CMD_DO_DIGICAM_CONTROL,  # 203
    mav.MAV_CMD_DO_MOUNT_CONFIGURE,  # 204
    mav.MAV_CMD_DO_MOUNT_CONTROL,  # 205
    mav.MAV_CMD_DO_SET_CAM_TRIGG_DIST,  # 206
    mav.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL,  # 214
    mav.MAV_CMD_SET_CAMERA_MODE,  # 530
    mav.MAV_CMD_SET_CAMERA_FOCUS,  # 532
    mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,  # 1000
    mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,  # 1001
    mav.MAV_CMD_IMAGE_START_CAPTURE,  # 2000
    mav.MAV_CMD_IMAGE_STOP_CAPTURE,  # 2001
    mav.MAV_CMD_DO_TRIGGER_CONTROL,  # 2003
    mav.MAV_CMD_VIDEO_START_CAPTURE,  # 2500
    mav.MAV_CMD_VIDEO_STOP_CAPTURE,  # 2501
})  # fmt: skip
MISSION_COMMANDS = FLOWN_COMMANDS | NO_OP_COMMANDS
POLYGON_COMMANDS = frozenset({
    mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,  # 5001: param1 vertex count
    mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,  # 5002
})  # fmt: skip
CIRCLE_COMMANDS = frozenset({
    mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,  # 5003: param1 radius [m]
    mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,  # 5004
})  # fmt: skip
FENCE_COMMANDS = POLYGON_COMMANDS | CIRCLE_COMMANDS | {mav.MAV_CMD_NAV_FENCE_RETURN_POINT}
RALLY_COMMANDS = frozenset({mav.MAV_CMD_NAV_RALLY_POINT})  # 5100
#: mission type → the commands an upload of it may hold
COMMANDS = {MISSION: MISSION_COMMANDS, FENCE: FENCE_COMMANDS, RALLY: RALLY_COMMANDS}
#: commands that need a global frame; every other accepted one needs frame MISSION
POSITIONAL_COMMANDS = frozenset({
    mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_NAV_LOITER_TIME,
    mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_TAKEOFF,
}) | FENCE_COMMANDS | RALLY_COMMANDS  # fmt: skip
KNOWN_COMMANDS = MISSION_COMMANDS | FENCE_COMMANDS | RALLY_COMMANDS
MIN_VERTICES = 3  # a fence polygon's vertex count (param1), PX4's feasibility check


def is_int_message(msg) -> bool:
    """The item came as MISSION_ITEM_INT (else MISSION_ITEM, float)."""
    return msg.get_type() == "MISSION_ITEM_INT"


def check(msg, mission_type: int) -> int:
    """MAV_MISSION_RESULT of one MISSION_ITEM(_INT) in an upload of `mission_type`:
    ACCEPTED, UNSUPPORTED_FRAME, UNSUPPORTED (a command not taken in its frame), ERROR
    (a command of another mission type, a polygon vertex with param1 < 3) or
    INVALID_PARAM5_X / INVALID_PARAM6_Y (a float item's coordinates)."""
    int_msg = is_int_message(msg)
    frame, command = int(msg.frame), int(msg.command)
    positional = FLOAT_FRAMES + INT_FRAMES if int_msg else FLOAT_FRAMES
    if frame in positional:
        if command not in POSITIONAL_COMMANDS:
            return mav.MAV_MISSION_UNSUPPORTED
    elif frame == FRAME_MISSION:
        if command not in KNOWN_COMMANDS - POSITIONAL_COMMANDS:
            return mav.MAV_MISSION_UNSUPPORTED
    else:
        return mav.MAV_MISSION_UNSUPPORTED_FRAME
    if command not in COMMANDS.get(mission_type, ()):
        return mav.MAV_MISSION_ERROR
    if command in POLYGON_COMMANDS and not _vertex_count_ok(msg.param1):
        return mav.MAV_MISSION_ERROR
    if not int_msg:
        return _float_coordinates(msg, frame in positional)
    return mav.MAV_MISSION_ACCEPTED


def _vertex_count_ok(param1: float) -> bool:
    """param1 rounds to at least MIN_VERTICES (PX4: (uint16)(param1 + 0.5) ≥ 3)."""
    return math.isfinite(param1) and int(param1 + 0.5) >= MIN_VERTICES


def _float_coordinates(msg, positional: bool) -> int:
    """A float item's x, y fit the store: a latitude / longitude, or int32 raw values
    (non-finite ones of a non-positional item: unused, stored as 0)."""
    x_max, y_max = (90.0, 180.0) if positional else (INT32_MAX, INT32_MAX)
    if not _fits(msg.x, x_max, positional):
        return mav.MAV_MISSION_INVALID_PARAM5_X
    if not _fits(msg.y, y_max, positional):
        return mav.MAV_MISSION_INVALID_PARAM6_Y
    return mav.MAV_MISSION_ACCEPTED


def _fits(value: float, limit: float, positional: bool) -> bool:
    if not math.isfinite(value):
        return not positional
    return abs(value) <= limit


def _raw(value: float) -> int:
    """A non-positional float x or y as the store's integer (non-finite: 0)."""
    return round(value) if math.isfinite(value) else 0


def to_item(msg) -> Item:
    """The stored form of an accepted MISSION_ITEM(_INT) (`check` passed)."""
    frame = int(msg.frame)
    if is_int_message(msg):
        x, y = int(msg.x), int(msg.y)
    elif frame in FLOAT_FRAMES:
        x, y = round(msg.x * DEG_E7), round(msg.y * DEG_E7)
    else:
        x, y = _raw(msg.x), _raw(msg.y)
    return Item(
        seq=int(msg.seq),
        frame=TO_STORED_FRAME.get(frame, frame),
        command=int(msg.command),
        current=int(msg.current),
        autocontinue=int(msg.autocontinue),
        param1=float(msg.param1),
        param2=float(msg.param2),
        param3=float(msg.param3),
        param4=float(msg.param4),
        x=x,
        y=y,
        z=float(msg.z),
        mission_type=int(msg.mission_type),
    )


def to_message(item: Item, target: tuple[int, int], current: int, as_int: bool):
    """A stored item as MISSION_ITEM_INT (as_int) or MISSION_ITEM (float frames 0 / 3,
    degrees) to `target` (system, component)."""
    p = (item.param1, item.param2, item.param3, item.param4)
    head = (*target, item.seq)
    if as_int:
        return mav.MAVLink_mission_item_int_message(
            *head, item.frame, item.command, current, item.autocontinue,
            *p, item.x, item.y, item.z, item.mission_type,
        )  # fmt: skip
    if item.frame in INT_FRAMES:
        frame, x, y = TO_FLOAT_FRAME[item.frame], item.x / DEG_E7, item.y / DEG_E7
    else:
        frame, x, y = item.frame, float(item.x), float(item.y)
    return mav.MAVLink_mission_item_message(
        *head, frame, item.command, current, item.autocontinue, *p, x, y, item.z,
        item.mission_type,
    )  # fmt: skip
