"""An outside MAVLink autopilot as one of the swarm's vehicles (`cosim serve --vehicle`).

PX4 or ArduPilot SITL, or hardware through a telemetry radio, reached with a pymavlink
connection string. Its MAP controller commands it over that link and reads its state
from it: LOCAL_POSITION_NED (x north, y east) plus `origin_m` (where its local frame
lies in the swarm frame) is the MAP's position for the radio model, coverage and
metrics. Until the vehicle flies the way the controller needs, the link asks for it and
retries every `RETRY_S` until the autopilot acknowledges: arm, then OFFBOARD (PX4,
custom main mode 6, once the setpoint stream has run `STREAM_LEAD_S`, as PX4 requires)
or GUIDED (ArduPilot, `MAV_AUTOPILOT_ARDUPILOTMEGA`, copter mode 4) and a takeoff to
the swarm's altitude. Losing its HEARTBEAT for `HEARTBEAT_LOSS_S` marks the link lost; its return
marks it back (the serve loop turns both into MAP failure and revival).

This is the wall-clock edge: the link's timing (heartbeat loss, retries) is on the
monotonic clock the caller passes in, as the vehicle's own clock is.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.px4modes import MAIN_OFFBOARD as PX4_OFFBOARD
from cosim.mavlink.px4modes import SETPOINT_TYPE_MASK as TYPE_MASK_PVA
from cosim.mavlink.px4modes import main_mode

log = logging.getLogger(__name__)

HEARTBEAT_LOSS_S = 3.0  # no HEARTBEAT for this long: the vehicle is lost
RETRY_S = 1.0  # an unacknowledged request is sent again after this long
SETTLE_S = 2.5  # an acknowledged one, if the HEARTBEAT does not show it after this long
HEARTBEAT_PERIOD_S = 1.0  # our own HEARTBEAT to the vehicle (companion computer)
SETPOINT_MIN_GAP_S = 0.05  # setpoints forwarded at most at 20 Hz (PX4 needs > 2 Hz)
STREAM_LEAD_S = 0.2  # requests wait until the setpoint stream has run this long (again)
STREAM_GAP_S = 0.5  # a longer gap between setpoints: the stream stopped (PX4: < 2 Hz)
MAX_MESSAGES_PER_POLL = 500
ARDUPILOT_GUIDED = 4  # ArduCopter custom mode


class ExternalError(ValueError):
    """A connection string pymavlink cannot open (one line for the user)."""


@dataclass
class ExternalVehicle:
    """The link to one outside autopilot: its state as it reports it, requests, counts."""

    url: str
    origin_m: np.ndarray  # (2,) north, east of its local origin in the swarm frame
    altitude_m: float  # the swarm's flying height h (z = −h)
    source_system: int  # our system id on the link (the MAP's)
    commanded: bool = True  # False: an outside companion commands it; only read it
    counters: Counter = field(default_factory=Counter)

    def __post_init__(self) -> None:
        os.environ.setdefault("MAVLINK20", "1")  # before mavutil picks its dialect: MAVLink 2
        from pymavlink import mavutil  # only a run with an outside vehicle needs it

        try:
            self.conn = mavutil.mavlink_connection(
                self.url, source_system=self.source_system,
                source_component=mav.MAV_COMP_ID_ONBOARD_COMPUTER, dialect="common",
                autoreconnect=True,
            )  # fmt: skip
        except Exception as exc:  # pymavlink raises many kinds for a bad string or port
            raise ExternalError(f"--vehicle {self.url!r}: cannot open: {exc}") from None
        self.conn.mav.robust_parsing = True
        self.sysid: int | None = None  # the autopilot's, from its first HEARTBEAT
        self.compid = 1
        self.autopilot = None  # MAV_AUTOPILOT_* of its HEARTBEAT
        self.armed = False
        self.custom_mode = 0
        self.pos_m: np.ndarray | None = None  # swarm frame (north, east)
        self.vel_mps = np.zeros(2)
        self.z_m = 0.0
        self.last_hb_s = -math.inf
        self.connected = False  # heard within HEARTBEAT_LOSS_S
        self.pending: dict[int, float] = {}  # command → when it was sent, until its ACK
        self.acked: dict[int, float] = {}  # command → when it was last acknowledged
        self.next_hb_s = -math.inf
        self.last_sp_s = -math.inf
        self.stream_since_s = math.inf  # the stream's start since the link was (re)gained
        self.setpoints_sent = 0

    # ------------------------------------------------------------------ in

    def poll(self, now_s: float) -> str | None:
        """Read what arrived; 'lost' or 'back' when the link's state changed, else None."""
        for _ in range(MAX_MESSAGES_PER_POLL):
            try:
                msg = self.conn.recv_match(blocking=False)
            except (OSError, ValueError, TypeError) as exc:
                self.counters["read errors"] += 1
                log.debug("external vehicle %s: %s", self.url, exc)
                break
            if msg is None:
                break
            self._on(msg, now_s)
        if now_s - self.last_hb_s > HEARTBEAT_LOSS_S and self.connected:
            self.connected = False
            self.pending.clear()
            self.stream_since_s = math.inf
            return "lost"
        if now_s - self.last_hb_s <= HEARTBEAT_LOSS_S and not self.connected:
            self.connected = True
            return "back"
        return None

    def _on(self, msg, now_s: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters["bad data"] += 1
            return
        src = msg.get_srcSystem()
        if kind == "HEARTBEAT" and msg.get_srcComponent() == 1 and self.sysid in (None, src):
            if msg.type in (mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER):
                return
            if self.sysid is None:
                log.info("external vehicle %s: system %d, autopilot %d", self.url, src,
                         msg.autopilot)  # fmt: skip
            self.sysid, self.autopilot = src, msg.autopilot
            self.conn.target_system, self.conn.target_component = src, 1
            self.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            self.custom_mode = int(msg.custom_mode)
            self.last_hb_s = now_s
            self.counters["heartbeats"] += 1
        elif src != self.sysid:
            return
        elif kind == "LOCAL_POSITION_NED":
            self.pos_m = self.origin_m + np.array([msg.x, msg.y])
            self.vel_mps = np.array([msg.vx, msg.vy])
            self.z_m = float(msg.z)
            self.counters["positions"] += 1
        elif kind == "COMMAND_ACK" and int(msg.command) in self.pending:
            self.counters[f"ack {int(msg.command)} result {int(msg.result)}"] += 1
            if msg.result == mav.MAV_RESULT_ACCEPTED:
                self.pending.pop(int(msg.command))
                self.acked[int(msg.command)] = now_s

    # ------------------------------------------------------------------ state

    @property
    def ardupilot(self) -> bool:
        return self.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA

    def in_control_mode(self) -> bool:
        """In OFFBOARD (PX4) or GUIDED (ArduPilot), as its last HEARTBEAT said."""
        if self.ardupilot:
            return self.custom_mode == ARDUPILOT_GUIDED
        return main_mode(self.custom_mode) == PX4_OFFBOARD

    def ready(self) -> bool:
        """Connected, with a position: it can stand for its MAP."""
        return self.connected and self.pos_m is not None

    # ------------------------------------------------------------------ out

    def tick(self, now_s: float) -> None:
        """Our HEARTBEAT (1 Hz) and, if we command it, the requests it still needs."""
        if now_s >= self.next_hb_s:
            self.next_hb_s = now_s + HEARTBEAT_PERIOD_S
            self._send(lambda m: m.heartbeat_send(
                mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                mav.MAV_STATE_ACTIVE))  # fmt: skip
        if self.commanded and self.connected and self._streaming(now_s):
            self._requests(now_s)

    def _streaming(self, now_s: float) -> bool:
        """The setpoint stream runs, and has for STREAM_LEAD_S since the link was gained or
        regained: PX4 accepts OFFBOARD only then, so a request sent before would be refused
        and wait a whole RETRY_S."""
        fresh = now_s - self.last_sp_s < STREAM_GAP_S
        return fresh and now_s - self.stream_since_s >= STREAM_LEAD_S

    def _requests(self, now_s: float) -> None:
        """What the controller needs of the autopilot, in order; one request at a time."""
        if self.ardupilot:  # GUIDED before arming, then take off to h
            if not self.in_control_mode():
                self._request(mav.MAV_CMD_DO_SET_MODE, now_s, 1, ARDUPILOT_GUIDED)
            elif not self.armed:
                self._request(mav.MAV_CMD_COMPONENT_ARM_DISARM, now_s, 1)
            elif -self.z_m < 0.5 * self.altitude_m and mav.MAV_CMD_NAV_TAKEOFF not in self.acked:
                self._request(mav.MAV_CMD_NAV_TAKEOFF, now_s, 0, 0, 0, 0, 0, 0, self.altitude_m)
            return
        if not self.armed:  # PX4: arm, then OFFBOARD (the setpoint stream runs already)
            self._request(mav.MAV_CMD_COMPONENT_ARM_DISARM, now_s, 1)
        elif not self.in_control_mode():
            self._request(mav.MAV_CMD_DO_SET_MODE, now_s, 1, PX4_OFFBOARD)

    def _request(self, command: int, now_s: float, *params: float) -> None:
        """Send a COMMAND_LONG unless the same one is waiting for its ACK (then resend it
        after RETRY_S, with the next confirmation number) or was acknowledged less than
        SETTLE_S ago (the next HEARTBEAT shows the result)."""
        sent = self.pending.get(command)
        if sent is not None and now_s - sent < RETRY_S:
            return
        if now_s - self.acked.get(command, -math.inf) < SETTLE_S:
            return
        confirmation = self.counters[f"sent {command}"] % 256
        self.pending[command] = now_s
        self.counters[f"sent {command}"] += 1
        p = [*params, *([0.0] * (7 - len(params)))]
        self._send(lambda m: m.command_long_send(self.sysid or 0, self.compid, command,
                                                 confirmation, *p))  # fmt: skip

    def send_setpoint(
        self, pos_m: np.ndarray, vel_mps: np.ndarray, acc_mps2: np.ndarray, t_ms: int, now_s: float
    ) -> bool:
        """A SET_POSITION_TARGET_LOCAL_NED in the vehicle's own frame (pos − origin, z = −h),
        at most every SETPOINT_MIN_GAP_S; True if sent."""
        if self.sysid is None or now_s - self.last_sp_s < SETPOINT_MIN_GAP_S:
            return False
        restarts = math.isinf(self.stream_since_s) or now_s - self.last_sp_s >= STREAM_GAP_S
        if self.connected and restarts:  # (a lost link set it to inf: the lead again)
            self.stream_since_s = now_s
        self.last_sp_s = now_s
        x, y = (np.asarray(pos_m, dtype=float) - self.origin_m).tolist()
        vx, vy = np.asarray(vel_mps, dtype=float).tolist()
        ax, ay = np.asarray(acc_mps2, dtype=float).tolist()
        self._send(lambda m: m.set_position_target_local_ned_send(
            t_ms & 0xFFFFFFFF, self.sysid, self.compid, mav.MAV_FRAME_LOCAL_NED, TYPE_MASK_PVA,
            x, y, -self.altitude_m, vx, vy, 0.0, ax, ay, 0.0, 0.0, 0.0))  # fmt: skip
        self.setpoints_sent += 1
        return True

    def _send(self, write) -> None:
        try:
            write(self.conn.mav)
        except OSError:  # nobody listening yet (udpin before the first datagram), ICMP
            self.counters["send errors"] += 1

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()

    def stats(self) -> dict:
        return {
            "url": self.url,
            "sysid": self.sysid,
            "autopilot": self.autopilot,
            "connected": self.connected,
            "armed": self.armed,
            "custom_mode": self.custom_mode,
            "setpoints_sent": self.setpoints_sent,
            **dict(sorted(self.counters.items())),
        }
