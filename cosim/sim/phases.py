"""The co-simulation's clock conventions: the order of same-instant events, prioritised
wake-ups, and who owns a frame (for a tlog's networks).

Simulated time is an integer count of microseconds. Events at the same instant run in a
fixed phase order, set as the simpy event priority (heap key: time, priority, insertion
id), never by dict or set order:

    MSD_MOVE → VEHICLE_STEP → FAIL → TELEMETRY → RADIO_TX → RADIO_RX
             → GROUND_TX → GROUND_RX → CONTROL → SAMPLE

i.e. vehicle step → telemetry → radio → controller, as the kernel orders its step.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import IntEnum

import numpy as np
import simpy

from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.messages import EVERY_NETWORK


class Phase(IntEnum):
    """Order of same-instant events (lower runs first)."""

    MSD_MOVE = 0
    VEHICLE_STEP = 1
    FAIL = 2  # after the step to t: a MAP fails where it is at t, as in the kernel
    TELEMETRY = 4
    RADIO_TX = 5
    RADIO_RX = 6
    GROUND_TX = 7
    GROUND_RX = 8
    CONTROL = 9
    SAMPLE = 10


def wake(env: simpy.Environment, delay_us: int, phase: Phase) -> simpy.Event:
    """An event that fires after delay_us in the given phase (a prioritised Timeout)."""
    ev = simpy.Event(env)
    ev._ok = True
    ev._value = None
    env.schedule(ev, int(phase), delay_us)
    return ev


#: A tap sees every frame batch sent on any link: (t_us, link name, batch, owner), where
#: owner[k] is the MAP frame k belongs to (its vehicle link, the beacon's or report's
#: MAP) or EVERY_NETWORK (the ground station's), so a tlog can file it by network.
FrameTap = Callable[[int, str, FrameBatch, np.ndarray], None]


def everyone(n: int) -> np.ndarray:
    """The owner of n frames of every network (the ground station's)."""
    return np.full(n, EVERY_NETWORK, dtype=np.int64)
