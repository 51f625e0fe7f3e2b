"""TIMESYNC and SYSTEM_TIME of a served vehicle: its clock as clients read it.

A served vehicle's clock is the simulated clock, which under `cosim serve --speed S`
runs S times faster than the wall clock. What it tells clients about time is mapped
back to the wall clock (`TimeBase`), so that a client's time synchronisation stays
stable at any speed:

- TIMESYNC (PX4's `Timesync::handle_message`): a request (tc1 = 0) is answered at once
  with tc1 = the vehicle's clock in ns, ts1 echoed; PX4's clock is its boot time, ours
  the simulated time / S (wall seconds since the run started). A reply (tc1 ≠ 0) is
  PX4's answer to its own requests, which these vehicles never send: ignored, counted.
- SYSTEM_TIME: time_unix_usec = the wall clock's unix time at the run's start +
  simulated time / S, time_boot_ms = the simulated time (as every time_boot_ms here).

`cosim serve` sets the run's `TimeBase` on the PX4 layer (`s.time_base`) when the run
starts; until then (`NO_WALL`, and outside a serve) the unix time starts at 0, the
speed is 1 and the TIMESYNC clock reads 0.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

from cosim.vehicles.px4.state import Reply

NS, US, MS = 1e9, 1e6, 1e3


@dataclass(frozen=True)
class TimeBase:
    """How a vehicle's clock maps to the wall clock: the unix time [s] at which the
    simulated clock read 0, the run's speed (simulated s per wall s), and the simulated
    clock now [s] (read when a TIMESYNC request is answered)."""

    unix_start_s: float = 0.0
    speed: float = 1.0
    now_s: Callable[[], float] = lambda: 0.0

    def wall_s(self, t_s: float) -> float:
        """Wall seconds since the run's start at simulated time t_s."""
        return t_s / self.speed


NO_WALL = TimeBase()  # outside `cosim serve`


def timesync(s, i: int, msg, link: object) -> list[Reply]:
    """TIMESYNC: a request (tc1 0) answered with tc1 = the vehicle's clock [ns] (never 0,
    which would read as a request), ts1 echoed; a reply ignored and counted."""
    if msg.tc1 != 0:
        s.count("timesync replies ignored")
        return []
    base = s.time_base
    tc1 = max(1, round(base.wall_s(base.now_s()) * NS))
    s.count("timesync requests answered")
    return [Reply(i, link, mav.MAVLink_timesync_message(tc1, int(msg.ts1)))]


def system_time(s, ids, q, p, t_s: float) -> dict:
    """SYSTEM_TIME: the wall clock's unix time the simulated t_s maps to, and t_s itself."""
    base = s.time_base
    unix_us = round((base.unix_start_s + base.wall_s(t_s)) * US)
    return {"time_unix_usec": unix_us, "time_boot_ms": round(t_s * MS)}


#: TIMESYNC → handler (s, i, msg, link) -> replies
TIME_SERVICES: dict[str, Callable] = {"TIMESYNC": timesync}
