"""Paced running as a kind of simpy environment: the simulated clock held to speed × the
wall clock, as `simpy.rt.RealtimeEnvironment` holds it to real time.

The one conversion between the wall clock (monotonic seconds) and simulated
microseconds lives here (`sim_us`, `wall_s`). Unlike simpy's real-time environment,
which sleeps inside `step`, `run_paced` advances in slices and hands the time until the
next slice is due to a `listen` callback — the edges wait on their sockets there — so
datagrams are read while the simulation would otherwise sleep. The wall clock is read
only here and at the edges; the simulation inside stays on its own clock.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import simpy

from cosim.core.clock import US

log = logging.getLogger(__name__)

LAG_WARN_S = 0.25  # simulated seconds behind the wall clock (per unit of speed) before a warning
MAX_LISTEN_S = 0.02  # longest wait for datagrams between two simulation slices


class Stopped(KeyboardInterrupt):
    """Paced running stopped from another thread (`PacedEnvironment.stop`): raised like
    Ctrl-C, so every output is closed and the summary says why."""

    reason = "stopped"


class PacedEnvironment(simpy.Environment):
    """A simpy environment (integer µs) whose `run_paced` never runs ahead of speed × wall time."""

    def __init__(self, speed: float, wall_s: Callable[[], float] = time.monotonic) -> None:
        super().__init__()
        if not speed > 0 or speed == float("inf"):
            raise ValueError(f"speed {speed}: must be a positive finite number")
        self.speed = speed
        self._wall_s = wall_s
        self.wall0_s = wall_s()  # set again when paced running starts
        self.max_lag_s = 0.0  # most simulated seconds behind speed × wall time so far
        self.lag_warned = False
        self._stop = threading.Event()

    def stop(self) -> None:
        """Ask `run_paced` (in any thread) to stop at its next slice: it raises `Stopped`."""
        self._stop.set()

    def sim_us(self, t_wall_s: float) -> int:
        """The simulated µs a wall-clock instant (monotonic s) maps to."""
        return round((t_wall_s - self.wall0_s) * self.speed * US)

    def wall_s(self, t_us: int) -> float:
        """The wall-clock instant (monotonic s) at which simulated t_us is due."""
        return self.wall0_s + t_us / US / self.speed

    def elapsed_s(self) -> float:
        """Wall seconds since paced running started."""
        return self._wall_s() - self.wall0_s

    def run_paced(
        self,
        until: simpy.Event,
        slice_us: int,
        listen: Callable[[float], None],
        next_stop: Callable[[int], int] = lambda next_us: next_us,
    ) -> None:
        """Run until `until` fires, in slices of slice_us, each once it is due on the wall
        clock. Between slices `listen(timeout_s)` waits at most timeout_s for input and
        handles it; `next_stop(slice_end_us)` may stop the clock earlier (an event that must
        run at its own instant). Behind the wall clock it runs as fast as the CPU allows."""
        self.wall0_s = self._wall_s()
        next_us = slice_us
        while not until.triggered:
            if self._stop.is_set():
                raise Stopped()
            stop_us = next_stop(next_us)
            due_s = self.wall_s(stop_us)
            listen(min(max(due_s - self._wall_s(), 0.0), MAX_LISTEN_S))
            if self._wall_s() < due_s:
                continue  # keep listening until the slice is due
            self.run(until=stop_us)
            if stop_us == next_us:
                next_us += slice_us
            self._check_lag()

    def _check_lag(self) -> None:
        """Track how far behind the wall clock the simulation is; warn once."""
        behind_s = self.elapsed_s() * self.speed - self.now / US
        self.max_lag_s = max(self.max_lag_s, behind_s)
        if behind_s > LAG_WARN_S * max(self.speed, 1.0) and not self.lag_warned:
            self.lag_warned = True
            log.warning(
                "falling behind the wall clock: %.2f s of simulated time late at %gx; "
                "continuing as fast as the CPU allows (try a lower --speed)",
                behind_s,
                self.speed,
            )
