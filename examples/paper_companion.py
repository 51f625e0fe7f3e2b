"""The paper's MAP controller as a standalone companion program, for `cosim serve`.

Run the swarm with some (or all) MAPs left to outside companions, then this for them:

    cosim serve paper --companion external
    python examples/paper_companion.py --maps 0-79 paper

Each MAP i it flies is reached as its real companion computer would be: the vehicle
port (vehicle-base-port + i: telemetry in, SET_POSITION_TARGET_LOCAL_NED and commands
out) and the radio port (radio-base-port + i: what MAP i's radio hears, and what it
puts on the air). Per MAP it keeps, from what reached it only: its own state
(LOCAL_POSITION_NED), a neighbour table from the beacons it hears (DEBUG_FLOAT_ARRAY
`BEACON`: array_id = MAP id, data = x, y, vx, vy, N_u; entries expire after
neighbor_timeout_s), the cluster centres from the ground station (`CENTERS`, system
255) and its user count (`USERS`, from its access point). Every control period it
evaluates u = f + g + h with the project's own law (`cosim.swarm.law.control_pairs`,
no second copy of the math) and sends the state its double integrator reaches one
period later, as the built-in controller does; every beacon period it beacons its own
state. When its vehicle is not in OFFBOARD (at the start, or after a pause) it asks for
it (DO_SET_MODE), once a second until the vehicle is.

The scenario name and `--set` overrides must be those the server runs (the law's
constants and periods come from them). Ctrl-C or --duration-s ends it.
"""

from __future__ import annotations

import argparse
import logging
import os
import selectors
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout too
import contextlib

from cosim.mavlink.messages import (
    BEACON_NAME,
    CENTERS_NAME,
    COMPANION_COMPID,
    DEBUG_FLOATS,
    GCS_SYSID,
)
from cosim.mavlink.px4modes import MAIN_OFFBOARD as OFFBOARD_MAIN
from cosim.mavlink.px4modes import SETPOINT_TYPE_MASK, main_mode
from cosim.scenarios import load
from cosim.swarm.law import control_pairs

log = logging.getLogger("paper_companion")

MODE_RETRY_S = 1.0
USERS_NAME = "USERS"


@dataclass
class Neighbour:
    q: np.ndarray  # x, y [m]
    p: np.ndarray  # vx, vy [m/s]
    n_users: float
    heard_s: float


@dataclass
class Map:
    """One MAP's companion: its two links and what it knows."""

    i: int
    vehicle: socket.socket
    radio: socket.socket
    vehicle_addr: tuple[str, int]
    radio_addr: tuple[str, int]
    packer: mav.MAVLink
    q: np.ndarray | None = None
    p: np.ndarray = field(default_factory=lambda: np.zeros(2))
    n_users: float = 0.0
    centers: np.ndarray | None = None
    neighbours: dict[int, Neighbour] = field(default_factory=dict)
    offboard: bool = False
    mode_asked_s: float = -1e9
    counts: dict[str, int] = field(default_factory=dict)

    def count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    def send_vehicle(self, msg: mav.MAVLink_message) -> None:
        self.vehicle.sendto(msg.pack(self.packer), self.vehicle_addr)

    def command(self, command: int, *params: float) -> mav.MAVLink_message:
        """A COMMAND_LONG to this MAP's autopilot."""
        p = [*params, *([0.0] * (7 - len(params)))]
        return mav.MAVLink_command_long_message(self.i % 254 + 1, 1, command, 0, *p)

    def send_radio(self, msg: mav.MAVLink_message) -> None:
        self.radio.sendto(msg.pack(self.packer), self.radio_addr)


def parse_ids(text: str) -> list[int]:
    """`0,3,5` or `0-79` or a mix."""
    ids: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        ids += list(range(int(lo), int(hi or lo) + 1))
    return ids


class Companion:
    """The companions of several MAPs in one process, on one selector."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.params = load(args.scenario, args.overrides).params
        self.law = self.params.law_record
        self.period_s = 1.0 / args.control_hz
        self.timeout_s = self.params.neighbor_timeout_s
        self.selector = selectors.DefaultSelector()
        self.maps: list[Map] = []
        for i in parse_ids(args.maps):
            m = Map(
                i,
                self._socket(),
                self._socket(),
                (args.host, args.vehicle_base_port + i),
                (args.host, args.radio_base_port + i),
                mav.MAVLink(None, srcSystem=i % 254 + 1, srcComponent=COMPANION_COMPID),
            )
            self.selector.register(m.vehicle, selectors.EVENT_READ, (m, "vehicle"))
            self.selector.register(m.radio, selectors.EVENT_READ, (m, "radio"))
            self.maps.append(m)
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True

    @staticmethod
    def _socket() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("0.0.0.0", 0))
        s.setblocking(False)
        return s

    # ------------------------------------------------------------------ links

    def hello(self) -> None:
        """Speak first on every link (the ports learn us), and trim the telemetry: local
        position at the control rate, no attitude or global position."""
        intervals_us = {
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: round(self.period_s * 1e6),
            mav.MAVLINK_MSG_ID_ATTITUDE: -1,
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: -1,
        }
        for m in self.maps:
            hb = mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                mav.MAV_STATE_ACTIVE, 3,
            )  # fmt: skip
            m.send_vehicle(hb)
            m.send_radio(hb)
            for msgid, interval in intervals_us.items():
                m.send_vehicle(m.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, interval))

    def read(self, timeout_s: float) -> None:
        """Everything that arrived within timeout_s."""
        for key, _ in self.selector.select(max(0.0, timeout_s)):
            m, link = key.data
            while True:
                try:
                    data = key.fileobj.recv(4096)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # the server is not there (yet)
                    m.count("socket errors")
                    break
                try:
                    msgs = self.parser.parse_buffer(data) or []
                except Exception:  # pymavlink raises on some garbage
                    msgs = []
                for msg in msgs:
                    (self._on_vehicle if link == "vehicle" else self._on_radio)(m, msg)

    def _on_vehicle(self, m: Map, msg) -> None:
        kind = msg.get_type()
        if msg.get_srcSystem() != m.i % 254 + 1 or msg.get_srcComponent() != 1:
            return
        if kind == "LOCAL_POSITION_NED":
            m.q, m.p = np.array([msg.x, msg.y]), np.array([msg.vx, msg.vy])
        elif kind == "HEARTBEAT":
            m.offboard = main_mode(msg.custom_mode) == OFFBOARD_MAIN

    def _on_radio(self, m: Map, msg) -> None:
        if msg.get_type() != "DEBUG_FLOAT_ARRAY":
            return
        name, data = msg.name, msg.data
        if name == BEACON_NAME.decode() and msg.array_id != m.i:
            if msg.get_srcSystem() != msg.array_id % 254 + 1:
                m.count("beacons from the wrong system")
                return
            m.neighbours[int(msg.array_id)] = Neighbour(
                np.array(data[0:2]), np.array(data[2:4]), float(data[4]), time.monotonic()
            )
            m.count("beacons heard")
        elif name == CENTERS_NAME.decode() and msg.get_srcSystem() == GCS_SYSID:
            k = int(msg.array_id)
            m.centers = np.array(data[: 2 * k], dtype=float).reshape(k, 2)
        elif name == USERS_NAME and msg.array_id == m.i:
            m.n_users = float(data[0])

    # ------------------------------------------------------------------ acting

    def control(self, m: Map, now_s: float) -> None:
        """u from what MAP m knows, then the setpoint of the state one period later."""
        if m.q is None or m.centers is None:
            return
        fresh = [n for n in m.neighbours.values() if now_s - n.heard_s <= self.timeout_s]
        q = np.array([m.q, *(n.q for n in fresh)], dtype=float).reshape(-1, 2)
        p = np.array([m.p, *(n.p for n in fresh)], dtype=float).reshape(-1, 2)
        nu = np.array([m.n_users, *(n.n_users for n in fresh)], dtype=float)
        i = np.zeros(len(fresh), dtype=np.int64)
        j = np.arange(1, len(fresh) + 1, dtype=np.int64)
        u = control_pairs(q, p, nu, np.ascontiguousarray(m.centers), i, j, self.law)[0]
        T = self.period_s
        pos, vel = m.q + T * m.p + 0.5 * T * T * u, m.p + T * u
        m.send_vehicle(
            mav.MAVLink_set_position_target_local_ned_message(
                int(now_s * 1e3) & 0xFFFFFFFF,
                m.i % 254 + 1,
                1,
                mav.MAV_FRAME_LOCAL_NED,
                SETPOINT_TYPE_MASK,
                pos[0],
                pos[1],
                -self.params.h,
                vel[0],
                vel[1],
                0.0,
                u[0],
                u[1],
                0.0,
                0.0,
                0.0,
            )
        )
        m.count("setpoints")
        if not m.offboard and now_s - m.mode_asked_s >= MODE_RETRY_S:
            m.mode_asked_s = now_s
            mode = (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD_MAIN)
            m.send_vehicle(m.command(mav.MAV_CMD_DO_SET_MODE, *mode))
            m.count("offboard requests")

    def beacon(self, m: Map) -> None:
        if m.q is None:
            return
        data = [0.0] * DEBUG_FLOATS
        data[0:5] = [m.q[0], m.q[1], m.p[0], m.p[1], m.n_users]
        m.send_radio(
            mav.MAVLink_debug_float_array_message(
                int(time.monotonic() * 1e6), BEACON_NAME, m.i, data
            )
        )
        m.count("beacons sent")

    def run(self, duration_s: float) -> None:
        t0 = time.monotonic()
        self.hello()
        next_control = next_beacon = next_hello = t0
        while (now := time.monotonic()) - t0 < duration_s:
            if now >= next_hello:  # keep the links learned (a server restarted, a lost hello)
                heard = all(m.q is not None for m in self.maps)
                next_hello = now + (5.0 if heard else 0.5)
                self.hello()
            if now >= next_control:
                next_control = max(next_control + self.period_s, now)
                for m in self.maps:
                    self.control(m, now)
            if now >= next_beacon:
                next_beacon = max(next_beacon + self.params.beacon_period_s, now)
                for m in self.maps:
                    self.beacon(m)
            self.read(min(next_control, next_beacon) - time.monotonic())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="paper", help="what the server runs")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="K=V",
                    help="the server's --set overrides (repeatable)")  # fmt: skip
    ap.add_argument("--maps", default="0", help="MAP ids to fly: 0,3,5 or 0-79 (default 0)")
    ap.add_argument("--host", default="127.0.0.1", help="the server's address")
    ap.add_argument("--vehicle-base-port", type=int, default=15540)
    ap.add_argument("--radio-base-port", type=int, default=16540)
    ap.add_argument("--control-hz", type=float, default=50.0, help="setpoint rate (50)")
    ap.add_argument("--duration-s", type=float, default=float("inf"), help="then stop")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="paper_companion: %(message)s")  # fmt: skip
    companion = Companion(args)
    with contextlib.suppress(KeyboardInterrupt):
        companion.run(args.duration_s)
    for m in companion.maps:
        log.info("MAP %d: %s", m.i, m.counts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
