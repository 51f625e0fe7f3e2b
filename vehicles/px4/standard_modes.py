"""MAVLink standard modes and PROTOCOL_VERSION of a served vehicle, as PX4 answers them.

What QGroundControl asks for first on connecting (its InitialConnectStateMachine), after
AUTOPILOT_VERSION:

- PROTOCOL_VERSION (MAV_CMD_REQUEST_PROTOCOL_VERSION, or REQUEST_MESSAGE 300): MAVLink
  2.0, from 1.0 to 2.0 (PX4's mavlink_main.cpp `send_protocol_version`);
- AVAILABLE_MODES (REQUEST_MESSAGE 435, param2 the 1-based mode index, 0 for all): one
  message per mode the vehicle has, in PX4's order (its nav_state numbers), with PX4's
  standard mode, custom_mode word and properties; a mode name only for the modes that
  have no standard mode, as PX4 fills it (streams/AVAILABLE_MODES.hpp);
- CURRENT_MODE (436): streamed, and due at once on every link when a vehicle's mode
  changes (`track_changes`);
- AVAILABLE_MODES_MONITOR (437): PX4 streams it only once its set of modes has changed,
  and ours never changes, so it is not streamed; asked for, it says seq 0;
- MAV_CMD_DO_SET_STANDARD_MODE (262): the standard mode's PX4 mode, through DO_SET_MODE
  (`cosim.vehicles.px4.modes.do_set_mode`); a standard mode PX4 maps to no mode FAILED.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mav
from pymavlink.dialects.v20 import development as dev

from cosim.mavlink.protocol_version import (
    HASH_LEN,
    MAVLINK_MSG_ID_PROTOCOL_VERSION,
    MAVLink_protocol_version_message,
)
from cosim.mavlink.px4modes import (
    MAIN_AUTO,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    SUB_LAND,
    SUB_LOITER,
    SUB_MISSION,
    SUB_RTL,
    SUB_TAKEOFF,
    custom_mode,
)
from cosim.vehicles.px4.modes import do_set_mode
from cosim.vehicles.px4.state import Reply

NON_STANDARD = mav.MAV_STANDARD_MODE_NON_STANDARD
ADVANCED = dev.MAV_MODE_PROPERTY_ADVANCED
#: PROTOCOL_VERSION: MAVLink 2.0 (version 200), speaks 1.0 to 2.0, as PX4 1.15
PROTOCOL_VERSION, MIN_VERSION, MAX_VERSION = 200, 100, 200
SPEC_HASH = (0,) * HASH_LEN  # PX4 leaves it zero (a TODO in its code)
#: PX4 sends 8 bytes of its MAVLink library's git hash; ours is fixed: "cosim" and 0 0 1
LIBRARY_HASH = tuple(b"cosim\x00\x00\x01")


class Mode:
    """One mode a vehicle has, as AVAILABLE_MODES describes it."""

    def __init__(self, main: int, sub: int, standard: int, name: str, advanced: bool) -> None:
        self.main, self.sub, self.standard = main, sub, standard
        self.word = int(custom_mode(main, sub))
        #: PX4 names only the modes without a standard mode (QGC names the others)
        self.mode_name = name if standard == NON_STANDARD else ""
        self.properties = ADVANCED if advanced else 0  # PX4's mode_util::isAdvanced


#: the modes a served vehicle has, in PX4's order (nav_state 2, 3, 4, 5, 14, 17, 18);
#: ADVANCED as PX4's isAdvanced (all but Altitude, Position and the external modes)
MODES = (
    Mode(MAIN_POSCTL, 0, mav.MAV_STANDARD_MODE_POSITION_HOLD, "Position", advanced=False),
    Mode(MAIN_AUTO, SUB_MISSION, mav.MAV_STANDARD_MODE_MISSION, "Mission", advanced=True),
    Mode(MAIN_AUTO, SUB_LOITER, NON_STANDARD, "Hold", advanced=True),
    Mode(MAIN_AUTO, SUB_RTL, mav.MAV_STANDARD_MODE_SAFE_RECOVERY, "Return", advanced=True),
    Mode(MAIN_OFFBOARD, 0, NON_STANDARD, "Offboard", advanced=True),
    Mode(MAIN_AUTO, SUB_TAKEOFF, mav.MAV_STANDARD_MODE_TAKEOFF, "Takeoff", advanced=True),
    Mode(MAIN_AUTO, SUB_LAND, mav.MAV_STANDARD_MODE_LAND, "Land", advanced=True),
)
#: DO_SET_STANDARD_MODE: standard mode → PX4's (main, sub), as PX4's multicopter maps it
#: (mode_util::getNavStateFromStandardMode)
TO_PX4 = {m.standard: (m.main, m.sub) for m in MODES if m.standard != NON_STANDARD}
#: standard modes PX4 maps to a mode these vehicles do not have (ALTCTL, ORBIT): PX4
#: refuses a mode it cannot enter with TEMPORARILY_REJECTED
ABSENT = (mav.MAV_STANDARD_MODE_ALTITUDE_HOLD, mav.MAV_STANDARD_MODE_ORBIT)
_WORDS = np.array([m.word for m in MODES], dtype=np.uint32)
_ORDER = np.argsort(_WORDS)
_STANDARD = np.array([m.standard for m in MODES], dtype=np.uint8)


def standard_modes(words: np.ndarray) -> np.ndarray:
    """The standard mode of each custom_mode word (NON_STANDARD for any other word)."""
    words = np.asarray(words, dtype=np.uint32)
    k = np.clip(np.searchsorted(_WORDS[_ORDER], words), 0, len(MODES) - 1)
    found = _WORDS[_ORDER][k] == words
    return np.where(found, _STANDARD[_ORDER][k], NON_STANDARD).astype(np.uint8)


# ----------------------------------------------------------------------------- streams


def current_mode(s, ids, q, p, t_s: float) -> dict:
    """CURRENT_MODE: the standard mode and PX4 custom_mode of vehicles ids; the intended
    mode is the mode itself (PX4 reports the user's intention, which differs from the
    mode only during a failsafe; these vehicles keep no separate intention)."""
    word = s.custom_modes()[ids]
    return {"standard_mode": standard_modes(word), "custom_mode": word,
            "intended_custom_mode": word}  # fmt: skip


def modes_monitor(s, ids, q, p, t_s: float) -> dict:
    """AVAILABLE_MODES_MONITOR: the sequence number of the mode list (it never changes)."""
    return {"seq": 0}


def track_changes(s) -> None:
    """Once per step: a CURRENT_MODE due at the next tick on every link kind for each
    vehicle whose mode changed since the last step, as PX4 sends it on a change.

    The stream's next instant goes back by one interval (to the last one, already past),
    so the extra message goes out now and the stream keeps its cadence; a stream turned
    off (infinite interval) stays off. The words last seen are `s.reported_modes`."""
    words = s.custom_modes()
    last, s.reported_modes = s.reported_modes, words
    changed = np.flatnonzero(words != last)
    if not len(changed):
        return
    for kind, nexts in s.streams.next_s.items():
        if "current_mode" not in nexts:
            continue
        step = s.streams.interval_s[kind]["current_mode"][changed]
        nxt = nexts["current_mode"]
        nxt[changed] = np.where(np.isfinite(step), nxt[changed] - step, nxt[changed])


# ----------------------------------------------------------------------------- requests


def _available(mode: Mode, index: int) -> dev.MAVLink_available_modes_message:
    return dev.MAVLink_available_modes_message(
        len(MODES), index, mode.standard, mode.word, mode.properties, mode.mode_name.encode()
    )


def available_modes(s, c) -> int | list[Reply]:
    """REQUEST_MESSAGE 435: param2 0 every mode (one message each), k the k-th (1-based),
    k beyond the last DENIED; as PX4, a negative k is accepted and answered by nothing."""
    if not math.isfinite(c.p[1]):
        return mav.MAV_RESULT_DENIED
    k = round(c.p[1])  # PX4: roundf(param2)
    if k > len(MODES):
        return mav.MAV_RESULT_DENIED
    if k == 0:
        return [Reply(c.i, c.link, _available(m, j)) for j, m in enumerate(MODES, start=1)]
    return [Reply(c.i, c.link, _available(MODES[k - 1], k))] if k > 0 else []


def protocol_version(s, c) -> list[Reply]:
    """PROTOCOL_VERSION (MAV_CMD_REQUEST_PROTOCOL_VERSION or REQUEST_MESSAGE 300)."""
    msg = MAVLink_protocol_version_message(
        PROTOCOL_VERSION, MIN_VERSION, MAX_VERSION, SPEC_HASH, LIBRARY_HASH
    )
    return [Reply(c.i, c.link, msg)]


def monitor(s, c) -> list[Reply]:
    """REQUEST_MESSAGE 437: AVAILABLE_MODES_MONITOR seq 0 (the list never changed)."""
    return [Reply(c.i, c.link, dev.MAVLink_available_modes_monitor_message(0))]


def set_standard_mode(s, c) -> int:
    """MAV_CMD_DO_SET_STANDARD_MODE: param1 (rounded) a standard mode; PX4's mode of it
    through DO_SET_MODE; one PX4 maps to none FAILED, one it maps to a mode absent here
    TEMPORARILY_REJECTED."""
    standard = round(c.p[0]) if math.isfinite(c.p[0]) else None
    if standard in ABSENT:
        return mav.MAV_RESULT_TEMPORARILY_REJECTED
    if standard not in TO_PX4:
        return mav.MAV_RESULT_FAILED
    main, sub = TO_PX4[standard]
    flag = float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    return do_set_mode(s, c.i, [flag, float(main), float(sub), 0.0], c.t_s, c.q)


#: MAV_CMD → handler (s, c: Command) -> Outcome
MODE_COMMANDS: dict[int, Callable] = {
    mav.MAV_CMD_REQUEST_PROTOCOL_VERSION: protocol_version,
    mav.MAV_CMD_DO_SET_STANDARD_MODE: set_standard_mode,
}
#: message id asked for with MAV_CMD_REQUEST_MESSAGE → handler (s, c) -> Outcome
#: (CURRENT_MODE is a stream: `cosim.vehicles.px4.streams` answers it)
MODE_REQUESTS: dict[int, Callable] = {
    dev.MAVLINK_MSG_ID_AVAILABLE_MODES: available_modes,
    dev.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR: monitor,
    MAVLINK_MSG_ID_PROTOCOL_VERSION: protocol_version,
}
