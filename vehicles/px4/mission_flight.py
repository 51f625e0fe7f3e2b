"""AUTO.MISSION of a served vehicle (stub: to be written)."""

from __future__ import annotations

from collections.abc import Callable

#: MAV_CMD → handler (s, c: Command) -> Outcome
MISSION_COMMANDS: dict[int, Callable] = {}


def mission_current(s, ids, q, p, t_s: float) -> dict:
    """MISSION_CURRENT: no mission."""
    return {"seq": 0, "total": 0, "mission_state": 1, "mission_mode": 0}


def fly(s, sp, q, t_s: float, dt_s: float) -> None:
    """The setpoints of the vehicles flying their mission."""
