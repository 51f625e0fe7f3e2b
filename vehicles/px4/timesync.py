"""TIMESYNC and SYSTEM_TIME of a served vehicle (stub: to be written)."""

from __future__ import annotations

from collections.abc import Callable

#: TIMESYNC → handler (s, i, msg, link) -> replies
TIME_SERVICES: dict[str, Callable] = {}


def system_time(s, ids, q, p, t_s: float) -> dict:
    """SYSTEM_TIME: the simulated clock's boot time (unix time: to be mapped)."""
    return {"time_unix_usec": 0, "time_boot_ms": round(t_s * 1e3)}
