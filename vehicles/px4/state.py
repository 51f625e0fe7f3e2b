"""What the PX4 layer knows of each served vehicle: arming, mode, owner, altitude, heading.

One array per quantity over the n vehicles (`Px4State`), read and written by the layer's
parts (modes, commands, offboard setpoints, flight, streams), plus what they report:
events (the run's event log), counters and the STATUSTEXTs to send. Who flies a
vehicle (`owner`): its MAP controller (COMPANION), a client whose setpoint stream
lasts (CLIENT), or the autopilot itself (SELF: hold, takeoff, land, RTL, on the ground).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.core.params import Params
from cosim.mavlink.px4modes import (
    MAIN_AUTO,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    SUB_LAND,
    SUB_MISSION,
    custom_mode,
)
from cosim.vehicles.px4.missions import FenceState, MissionProgress, MissionStore
from cosim.vehicles.px4.parameters import initial_values

log = logging.getLogger(__name__)

COMPANION, CLIENT, SELF = 0, 1, 2  # who flies the vehicle
ACK = mav.MAV_RESULT_ACCEPTED
ON_GROUND_Z_M = -0.05  # NED z above this (and not climbing): on the ground
STATUSTEXT_LEN = 50  # STATUSTEXT.text: char[50]


@dataclass
class ClientSetpoint:
    """The last setpoint a client sent one vehicle, in the local NED frame."""

    t_s: float
    pos: np.ndarray  # x, y, z [m]
    vel: np.ndarray  # [m/s]
    acc: np.ndarray  # [m/s²]
    use: np.ndarray  # (3, 3) bool: position, velocity, acceleration per axis
    yaw: float | None


@dataclass
class Command:
    """One COMMAND_LONG or COMMAND_INT to vehicle i, its parameters as floats."""

    i: int
    msg: mav.MAVLink_message
    p: list[float]  # param1–param4
    p7: float  # param7 (COMMAND_INT: z)
    link: object
    t_s: float
    q: np.ndarray


@dataclass
class Reply:
    """A message one vehicle sends back over the link a request came on."""

    vehicle: int
    link: object  # the peer that asked (the UDP edge's address)
    msg: mav.MAVLink_message


@dataclass
class Px4State:
    """PX4 state of n served vehicles: arming, mode, owner, altitude, heading, parameters."""

    params: Params
    n: int
    sysids: np.ndarray
    airborne: bool  # the scenario's start: in the air, armed, OFFBOARD (else on the ground)
    companions: bool  # MAP controllers exist (a swarm scenario)
    events: list[dict] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    _texts: list = field(default_factory=list)  # (vehicle, message) to send on every link
    _outbox: list = field(default_factory=list)  # Replies made outside a request's handling

    def __post_init__(self) -> None:
        """The start: in the air in OFFBOARD (`airborne`) or disarmed on the ground."""
        n, h = self.n, self.params.h
        self.armed = np.full(n, self.airborne)
        self.main = np.full(n, MAIN_OFFBOARD if self.airborne else MAIN_POSCTL, dtype=np.uint32)
        self.sub = np.zeros(n, dtype=np.uint32)
        self.owner = np.full(n, COMPANION if self.airborne and self.companions else SELF)
        self.z_m = np.full(n, -h if self.airborne else 0.0)  # NED: down is positive
        self.vz_mps = np.zeros(n)
        self.z_target_m = self.z_m.copy()
        self.yaw_rad = np.zeros(n)
        #: when the vehicle touched down (+inf: in the air); auto-disarm 2 s later
        self.landed_since_s = np.full(n, math.inf if self.airborne else 0.0)
        self.hold_xy = np.full((n, 2), np.nan)
        self.home_xy = np.full((n, 2), np.nan)  # set at the first step (the start position)
        self.client: list[ClientSetpoint | None] = [None] * n
        #: each vehicle's parameter values, name → value (`cosim.vehicles.px4.services`)
        self.param_values = initial_values(self.sysids, self.params.offboard_loss_s)
        #: the mission, geofence and rally points each vehicle stores
        self.missions = MissionStore(n)
        self.fences = FenceState(n)
        self.progress = MissionProgress(n)

    # ------------------------------------------------------------------ views

    @property
    def in_air(self) -> np.ndarray:
        """Vehicles off the ground (z above −5 cm or climbing)."""
        return (self.z_m < ON_GROUND_Z_M) | (self.vz_mps < 0)

    def custom_modes(self) -> np.ndarray:
        """Each vehicle's PX4 custom_mode word, as its HEARTBEAT reports it."""
        return custom_mode(self.main, self.sub)

    def in_mission(self) -> np.ndarray:
        """Vehicles in AUTO.MISSION."""
        return (self.main == MAIN_AUTO) & (self.sub == SUB_MISSION)

    def landing(self) -> np.ndarray:
        """Vehicles landing: in AUTO.LAND, or on a mission's NAV_LAND descent."""
        auto_land = (self.main == MAIN_AUTO) & (self.sub == SUB_LAND)
        return auto_land | (self.in_mission() & self.progress.landing)

    def taken_over(self) -> np.ndarray:
        """Vehicles a client or a mission flies (their MAP controller's setpoints are
        refused)."""
        return (self.owner == CLIENT) | self.in_mission()

    def blocked(self) -> np.ndarray:
        """Vehicles that refuse their MAP controller's setpoints (not flown by it)."""
        return self.owner != COMPANION

    def flying(self, idx: np.ndarray) -> np.ndarray:
        """Which of the vehicles idx move horizontally (armed and off the ground), as a mask."""
        return self.armed[idx] & (self.z_m[idx] < ON_GROUND_Z_M)

    def client_fresh(self, i: int, t_s: float) -> bool:
        """Vehicle i's client setpoint stream is younger than COM_OF_LOSS_T."""
        c = self.client[i]
        return c is not None and t_s - c.t_s <= self.param_values[i]["COM_OF_LOSS_T"]

    def for_me(self, i: int, msg) -> bool:
        """A request addresses vehicle i (its system or all, the autopilot or all); else
        counted as a wrong target."""
        sys_ok = msg.target_system in (0, int(self.sysids[i]))
        comp_ok = getattr(msg, "target_component", 0) in (0, 1)
        if not (sys_ok and comp_ok):
            self.count("wrong target")
        return sys_ok and comp_ok

    # ------------------------------------------------------------------ reports

    def count(self, key: str, n: int = 1) -> None:
        """Add n to counter `key` (`stats["px4"]`)."""
        self.counters[key] = self.counters.get(key, 0) + n

    def event(self, t_s: float, kind: str, i: int, **info) -> None:
        """Log an event of vehicle i into the run's events."""
        self.events.append({"t_s": t_s, "kind": kind, "maps": [int(i)], **info})

    def statustext(self, i: int, text: str, severity: int) -> None:
        """Queue a STATUSTEXT of vehicle i for every link."""
        msg = mav.MAVLink_statustext_message(severity, text.encode()[:STATUSTEXT_LEN], 0, 0)
        self.broadcast(i, msg)
        log.info("vehicle %d: %s", i, text)

    def broadcast(self, i: int, msg: mav.MAVLink_message) -> None:
        """Queue a message of vehicle i for every link (STATUSTEXT, MISSION_ITEM_REACHED)."""
        self._texts.append((i, msg))

    def texts(self) -> list[tuple[int, mav.MAVLink_message]]:
        """The messages queued for every link since the last call (`broadcast`)."""
        out, self._texts = self._texts, []
        return out

    def send_later(self, reply: Reply) -> None:
        """Queue a reply made outside a request's handling (a mission item re-requested
        after a timeout), sent on its link at the next tick."""
        self._outbox.append(reply)

    def outbox(self) -> list[Reply]:
        """The replies queued with `send_later` since the last call."""
        out, self._outbox = self._outbox, []
        return out
