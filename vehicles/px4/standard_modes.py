"""MAVLink standard modes and PROTOCOL_VERSION of a served vehicle (stub: to be written)."""

from __future__ import annotations

from collections.abc import Callable

#: MAV_CMD → handler (s, c: Command) -> Outcome
MODE_COMMANDS: dict[int, Callable] = {}
#: message id asked for with MAV_CMD_REQUEST_MESSAGE → handler (s, c) -> list[Reply]
MODE_REQUESTS: dict[int, Callable] = {}


def current_mode(s, ids, q, p, t_s: float) -> dict:
    """CURRENT_MODE: the PX4 custom mode (standard mode: to be mapped)."""
    word = s.custom_modes()[ids]
    return {"standard_mode": 0, "custom_mode": word, "intended_custom_mode": word}


def modes_monitor(s, ids, q, p, t_s: float) -> dict:
    """AVAILABLE_MODES_MONITOR: the sequence number of the mode list (constant)."""
    return {"seq": 0}


def track_changes(s) -> None:
    """Once per step: a CURRENT_MODE due at once on every link for each vehicle whose
    mode changed since the last step (stub: to be written)."""
