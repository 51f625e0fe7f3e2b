"""PX4's flight modes and setpoint masks as MAVLink carries them, defined once.

HEARTBEAT.custom_mode and DO_SET_MODE carry a PX4 mode as a main mode in bits 16–23 and
a sub mode in bits 24–31 (PX4's own numbering); SET_POSITION_TARGET_LOCAL_NED's
type_mask sets a bit for each value to ignore. The served vehicles report these modes,
the links to outside autopilots and the examples ask for them, and the MAP controllers
send the setpoint mask: all read them from here.
"""

from __future__ import annotations

import numpy as np

# ----------------------------------------------------------------------------- modes

MAIN_SHIFT, SUB_SHIFT = 16, 24  # bit offsets of the main and sub mode in custom_mode
MODE_BYTE = 0xFF
MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD = 3, 4, 6
SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 2, 3, 4, 5, 6
#: the sub modes of AUTO a client may switch to with DO_SET_MODE
AUTO_SUBS = (SUB_LOITER, SUB_LAND, SUB_RTL, SUB_TAKEOFF, SUB_MISSION)
_AUTO_NAMES = {
    SUB_TAKEOFF: "AUTO.TAKEOFF",
    SUB_LOITER: "AUTO.LOITER",
    SUB_MISSION: "AUTO.MISSION",
    SUB_RTL: "AUTO.RTL",
    SUB_LAND: "AUTO.LAND",
}


def custom_mode(main: np.ndarray | int, sub: np.ndarray | int = 0) -> np.ndarray:
    """PX4's custom_mode word of (main, sub) modes (uint32, element-wise)."""
    main_bits = np.asarray(main, dtype=np.uint32) << MAIN_SHIFT
    return main_bits | (np.asarray(sub, dtype=np.uint32) << SUB_SHIFT)


def main_mode(word: int) -> int:
    """The PX4 main mode of a custom_mode word."""
    return (int(word) >> MAIN_SHIFT) & MODE_BYTE


def sub_mode(word: int) -> int:
    """The PX4 sub mode of a custom_mode word."""
    return (int(word) >> SUB_SHIFT) & MODE_BYTE


def mode_name(main: int, sub: int) -> str:
    """PX4's name of a (main, sub) mode, as MAVProxy shows it."""
    if main == MAIN_OFFBOARD:
        return "OFFBOARD"
    if main == MAIN_POSCTL:
        return "POSCTL"
    if main == MAIN_AUTO:
        return _AUTO_NAMES.get(sub, f"AUTO.{sub}")
    return f"MODE {main}.{sub}"


# ----------------------------------------------------------------------------- type_mask

#: type_mask bits (set = ignore) of x, y, z per group: position, velocity, acceleration
AXIS_BITS = ((1, 2, 4), (8, 16, 32), (64, 128, 256))
#: the x and y bits of each group (what the horizontal dynamics read)
POS_BITS, VEL_BITS, ACC_BITS = (g[:2] for g in AXIS_BITS)
FORCE_BIT = 512  # acceleration values are forces (refused, as PX4 does)
YAW_BIT, YAW_RATE_BIT = 1024, 2048  # yaw, yaw rate ignored
#: the MAP controllers' setpoints (0xC00): position, velocity and acceleration used,
#: yaw and yaw rate ignored
SETPOINT_TYPE_MASK = YAW_BIT | YAW_RATE_BIT
