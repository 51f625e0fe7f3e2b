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

With `--centers consensus` (the default when the scenario has centers = "consensus",
`cosim serve paper-consensus`) there is no ground station: the MAPs agree on the centres
by push-sum over the beacons, with the project's own bank (`cosim.sim.agreement.
consensus_bank`, `cosim.swarm.consensus.ConsensusBank`: one for the MAPs this process
flies, their rows only). Its access point tells each MAP the positions of the MSDs it
serves (`MSDS`, at every beacon instant t, stamped t; `cosim.live.radio_ports`); once a
MAP holds all chunks of a stamp it runs its round at t_us = that stamp (a new epoch:
its estimates become its ratios and its statistics restart from those MSDs,
`local_statistics`) and beacons at once, stamped t: data[5] = epoch + 1 and data[6 : 6 +
3k] = its running totals (`CONSENSUS_FIRST` = 5, as the built-in beacons). So it beacons
once per simulated beacon period, whatever --speed, and rounds before the beacons of the
same instant reach it, as a built-in MAP does. It takes the totals of every beacon it
hears from a MAP within r (`within_range`: the position the beacon carries against its
own), and flies to its targets (`bank.targets[i]`, as a built-in MAP: the shared start,
its running ratio until its first agreement, then the agreed estimates). The shared
start comes from the seed: `--seed` must be the server's (default, as the server's: the
scenario's seed, else 0). Until its first `MSDS` a MAP beacons on the wall clock,
without consensus data.

The scenario name and `--set` overrides must be those the server runs (the law's
constants and periods come from them).

It logs (stderr) once when every port of its MAPs has been heard ("MAPs 0–7 connected:
vehicle and radio ports heard"), a warning when a port that was heard goes silent for
more than SILENT_WARN_S (once per silence), and why it ends. It ends by itself, status
0, once both ports of every MAP it flies have been silent for --quiet-exit-s (default
3 s; 0: never) after it heard them (the server stopped; until the server is first heard
it waits), or at --duration-s. Ctrl-C ends it at once with status 130 (128 + SIGINT, the
shell's convention and `cosim serve`'s own: a run cut short, not one that finished).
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
from cosim.core.params import CONSENSUS_FIRST, Params
from cosim.live.radio_ports import MSDS_NAME, MSDS_PAIRS, PAYLOAD_COMPID, USERS_NAME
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
from cosim.sim.agreement import consensus_bank, statistics_of, within_range
from cosim.swarm.law import control_pairs

log = logging.getLogger("paper_companion")

MODE_RETRY_S = 1.0
SILENT_WARN_S = 1.0  # warn when a port that was heard is silent this long
LINKS = ("vehicle", "radio")
NO_MSDS_WARN_S = 5.0  # consensus: warn if a MAP with telemetry got no MSDS this long


@dataclass
class Neighbour:
    q: np.ndarray  # x, y [m]
    p: np.ndarray  # vx, vy [m/s]
    n_users: float
    heard_s: float


@dataclass
class MsdChunks:
    """The MSDS chunks of one stamp that reached a MAP so far."""

    t_us: int
    count: int
    chunks: dict[int, np.ndarray] = field(default_factory=dict)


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
    #: consensus: the MSDS set being assembled, and whether a whole one ever came
    msds: MsdChunks | None = None
    msds_seen: bool = False
    telemetry_since_s: float | None = None
    #: per link: when it last sent us a datagram (monotonic), and is it known silent
    heard_s: dict[str, float] = field(default_factory=dict)
    silent: set[str] = field(default_factory=set)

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


def format_ids(ids: list[int]) -> str:
    """`MAP 3`, `MAPs 0–7` or `MAPs 0, 3, 5–7` (en dashes: runs of 3 or more)."""
    runs: list[list[int]] = []
    for i in sorted(set(ids)):
        if runs and i == runs[-1][-1] + 1:
            runs[-1].append(i)
        else:
            runs.append([i])
    parts = [f"{r[0]}–{r[-1]}" if len(r) > 2 else ", ".join(map(str, r)) for r in runs]
    return ("MAP " if len(ids) == 1 else "MAPs ") + ", ".join(parts)


def parse_ids(text: str) -> list[int]:
    """`0,3,5` or `0-79` or a mix."""
    ids: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        ids += list(range(int(lo), int(hi or lo) + 1))
    return ids


class Agreement:
    """centers = consensus for the MAPs of this process (module docstring): one
    `ConsensusBank` of the scenario's L rows, only theirs used, fed as the built-in
    controller feeds its own (`cosim.sim.controller`, `cosim.sim.engine`)."""

    def __init__(self, params: Params, seed: int) -> None:
        self.bank = consensus_bank(params, seed)
        self.r = params.r
        self.width = self.bank.width
        #: the simulated clock: the latest MSDS stamp [µs] (what heard totals are dated)
        self.now_us = 0
        #: totals heard since the last round: receiver, sender, epoch, receiver's x, y,
        #: sender's x, y, heard at, totals
        self._heard: list[tuple] = []

    def hear(self, m: Map, sender: int, data: list[float]) -> None:
        """A beacon that reached MAP m: kept for its next round if it carries totals, with
        m's position now and the simulated clock (the neighbour test is made at the round,
        on those)."""
        epoch_no = data[CONSENSUS_FIRST]
        if epoch_no < 1 or m.q is None:
            return
        first = CONSENSUS_FIRST + 1
        self._heard.append((m.i, sender, int(epoch_no) - 1, m.q[0], m.q[1], data[0], data[1],
                            self.now_us, data[first : first + self.width]))  # fmt: skip

    def chunk(self, m: Map, msg) -> tuple[int, np.ndarray] | None:
        """An MSDS frame of MAP m; (stamp, served positions (n, 2)) once every chunk of its
        stamp is in (a chunk of a newer stamp drops an unfinished set)."""
        data = np.asarray(msg.data, dtype=np.float64)
        index, count = int(data[0]), int(data[1])
        if not 0 <= index < count:
            m.count("bad MSDS chunks")
            return None
        part = m.msds
        if part is None or part.t_us != msg.time_usec or part.count != count:
            part = m.msds = MsdChunks(int(msg.time_usec), count)
        pairs = data[2 : 2 + 2 * MSDS_PAIRS].reshape(-1, 2)
        part.chunks[index] = pairs[~np.isnan(pairs).any(axis=1)]
        if len(part.chunks) < count:
            return None
        m.msds = None
        self.now_us = max(self.now_us, part.t_us)
        return part.t_us, np.concatenate([part.chunks[c] for c in range(count)])

    def round(self, m: Map, t_us: int, y: np.ndarray) -> tuple[int, np.ndarray]:
        """MAP m's round at t_us on the MSDs it serves (y): what it heard into the bank,
        then its push; (epoch, running totals) for its beacon."""
        self._flush()
        before = int(self.bank.epoch[m.i])
        server = np.full(len(y), m.i)
        ids = np.array([m.i])
        epochs, totals = self.bank.round(ids, t_us, statistics_of(y, lambda: server))
        if epochs[0] != before and before >= 0:
            est = np.array2string(self.bank.estimates[m.i].ravel(), precision=2)
            log.debug("MAP %d epoch %d at %.1f s: centres %s", m.i, epochs[0], t_us / 1e6, est)
        return int(epochs[0]), totals[0]

    def _flush(self) -> None:
        """The totals heard from MAPs within r (of the receiver's position when heard)."""
        if not self._heard:
            return
        cols = list(zip(*self._heard, strict=True))
        self._heard.clear()
        r, s, e = (np.array(c, dtype=np.int64) for c in cols[:3])
        own, theirs = np.column_stack(cols[3:5]), np.column_stack(cols[5:7])
        near = within_range(own, theirs, self.r)
        heard_us, totals = np.array(cols[7], dtype=np.int64), np.array(cols[8], dtype=np.float64)
        self.bank.receive(r[near], s[near], e[near], totals[near], heard_us[near])


class Companion:
    """The companions of several MAPs in one process, on one selector."""

    def __init__(self, args: argparse.Namespace) -> None:
        scenario = load(args.scenario, args.overrides)
        self.params = scenario.params
        self.law = self.params.law_record
        self.period_s = 1.0 / args.control_hz
        self.timeout_s = self.params.neighbor_timeout_s
        centers = args.centers or self.params.centers
        seed = args.seed if args.seed is not None else (scenario.seed or 0)  # as the server
        self.agreement = Agreement(self.params, seed) if centers == "consensus" else None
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
        self.quiet_exit_s = args.quiet_exit_s
        self.connected = False
        #: why run() returned: "quiet" (every port silent), "duration"
        self.ended = ""
        log.info("centres: %s (seed %d)", centers, seed)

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
        """Everything that arrived within timeout_s, each socket's frames in order."""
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
                m.heard_s[link] = time.monotonic()
                if link in m.silent:
                    m.silent.discard(link)
                    log.info("MAP %d: %s port heard again", m.i, link)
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
            if m.telemetry_since_s is None:
                m.telemetry_since_s = time.monotonic()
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
            if self.agreement is not None:
                self.agreement.hear(m, int(msg.array_id), data)
        elif name == CENTERS_NAME.decode() and msg.get_srcSystem() == GCS_SYSID:
            if self.agreement is None:
                k = int(msg.array_id)
                m.centers = np.array(data[: 2 * k], dtype=float).reshape(k, 2)
        elif name == USERS_NAME.decode() and msg.array_id == m.i:
            m.n_users = float(data[0])
        elif name == MSDS_NAME.decode() and msg.array_id == m.i and self._from_payload(m, msg):
            self._on_msds(m, msg)

    @staticmethod
    def _from_payload(m: Map, msg) -> bool:
        """Is this frame from MAP m's own access point (its system, the payload component)?"""
        ok = msg.get_srcSystem() == m.i % 254 + 1 and msg.get_srcComponent() == PAYLOAD_COMPID
        if not ok:
            m.count("MSDS from the wrong system")
        return ok

    def _on_msds(self, m: Map, msg) -> None:
        """An MSDS chunk; a whole set is a beacon instant: round, then beacon at once."""
        if self.agreement is None:
            return
        whole = self.agreement.chunk(m, msg)
        if whole is None or m.q is None:
            return
        t_us, y = whole
        m.msds_seen = True
        m.count("MSDS sets")
        self.beacon(m, t_us, self.agreement.round(m, t_us, y))

    # ------------------------------------------------------------------ acting

    def centers_of(self, m: Map) -> np.ndarray | None:
        """The centres MAP m flies to: its consensus targets (`ConsensusBank.targets`, as
        the built-in controller's: the running ratio until a first agreement, then the
        agreed estimates), or the ground's last."""
        if self.agreement is not None:
            return self.agreement.bank.targets[m.i]
        return m.centers

    def control(self, m: Map, now_s: float) -> None:
        """u from what MAP m knows, then the setpoint of the state one period later."""
        centers = self.centers_of(m)
        if m.q is None or centers is None:
            return
        fresh = [n for n in m.neighbours.values() if now_s - n.heard_s <= self.timeout_s]
        q = np.array([m.q, *(n.q for n in fresh)], dtype=float).reshape(-1, 2)
        p = np.array([m.p, *(n.p for n in fresh)], dtype=float).reshape(-1, 2)
        nu = np.array([m.n_users, *(n.n_users for n in fresh)], dtype=float)
        i = np.zeros(len(fresh), dtype=np.int64)
        j = np.arange(1, len(fresh) + 1, dtype=np.int64)
        u = control_pairs(q, p, nu, np.ascontiguousarray(centers), i, j, self.law)[0]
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

    def beacon(
        self, m: Map, t_us: int | None = None, consensus: tuple[int, np.ndarray] | None = None
    ) -> None:
        """MAP m's beacon: its state and user count, stamped t_us (default: the wall
        clock); with `consensus` = (epoch, running totals), those at data[5:]."""
        if m.q is None:
            return
        data = [0.0] * DEBUG_FLOATS
        data[0:5] = [m.q[0], m.q[1], m.p[0], m.p[1], m.n_users]
        if consensus is not None:
            epoch, totals = consensus
            data[CONSENSUS_FIRST] = epoch + 1.0
            data[CONSENSUS_FIRST + 1 : CONSENSUS_FIRST + 1 + len(totals)] = totals.tolist()
        stamp = int(time.monotonic() * 1e6) if t_us is None else int(t_us)
        m.send_radio(mav.MAVLink_debug_float_array_message(stamp, BEACON_NAME, m.i, data))
        m.count("beacons sent")

    def _clocked(self, m: Map) -> bool:
        """Does MAP m beacon on the wall clock: not once its MSDS sets clock it (consensus)."""
        return self.agreement is None or not m.msds_seen

    def _warn_no_msds(self, now_s: float) -> None:
        """Consensus: say once per MAP that its port sends no MSDS (a server without it)."""
        if self.agreement is None:
            return
        for m in self.maps:
            since = m.telemetry_since_s
            if not m.msds_seen and since is not None and now_s - since > NO_MSDS_WARN_S:
                log.warning("MAP %d: no MSDS from its radio port in %.0f s; is the server "
                            "running centers = consensus?", m.i, NO_MSDS_WARN_S)  # fmt: skip
                m.telemetry_since_s = float("inf")  # once

    # ------------------------------------------------------------------ liveness

    def _watch(self, now_s: float) -> bool:
        """Log the first time every port was heard and each port that went silent; True
        once every port has been silent for quiet_exit_s after the server was heard."""
        if not self.connected and all(len(m.heard_s) == len(LINKS) for m in self.maps):
            self.connected = True
            log.info("%s connected: vehicle and radio ports heard",
                     format_ids([m.i for m in self.maps]))  # fmt: skip
        last = 0.0
        for m in self.maps:
            for link, heard in m.heard_s.items():
                last = max(last, heard)
                if link not in m.silent and now_s - heard > SILENT_WARN_S:
                    m.silent.add(link)
                    log.warning("MAP %d: %s port silent for %.0f s", m.i, link, SILENT_WARN_S)
        return bool(last) and self.quiet_exit_s > 0 and now_s - last >= self.quiet_exit_s

    def run(self, duration_s: float) -> None:
        t0 = time.monotonic()
        self.hello()
        next_control = next_beacon = next_hello = next_watch = t0
        while True:
            now = time.monotonic()
            if now - t0 >= duration_s:
                self.ended = "duration"
                return
            if now >= next_watch:
                next_watch = now + 0.1
                if self._watch(now):
                    self.ended = "quiet"
                    return
            if now >= next_hello:  # keep the links learned (a server restarted, a lost hello)
                heard = all(m.q is not None for m in self.maps)
                next_hello = now + (5.0 if heard else 0.5)
                self.hello()
                self._warn_no_msds(now)
            if now >= next_control:
                next_control = max(next_control + self.period_s, now)
                for m in self.maps:
                    self.control(m, now)
            if now >= next_beacon:
                next_beacon = max(next_beacon + self.params.beacon_period_s, now)
                for m in self.maps:
                    if self._clocked(m):
                        self.beacon(m)
            self.read(min(next_control, next_beacon, next_watch) - time.monotonic())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="paper", help="what the server runs")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="K=V",
                    help="the server's --set overrides (repeatable)")  # fmt: skip
    ap.add_argument("--maps", default="0", help="MAP ids to fly: 0,3,5 or 0-79 (default 0)")
    ap.add_argument("--centers", choices=("ground", "consensus"), default=None,
                    help="who gives the centres (default: the scenario's centers)")  # fmt: skip
    ap.add_argument("--seed", type=int, default=None,
                    help="the server's --seed (default: the scenario's, or 0)")  # fmt: skip
    ap.add_argument("--host", default="127.0.0.1", help="the server's address")
    ap.add_argument("--vehicle-base-port", type=int, default=15540)
    ap.add_argument("--radio-base-port", type=int, default=16540)
    ap.add_argument("--control-hz", type=float, default=50.0, help="setpoint rate (50)")
    ap.add_argument("--duration-s", type=float, default=float("inf"), help="then stop")
    ap.add_argument("--quiet-exit-s", type=float, default=3.0, metavar="S",
                    help="exit once every port was silent this long after it was heard "
                         "(the server stopped; default 3; 0: never)")  # fmt: skip
    ap.add_argument("-v", "--verbose", action="store_true",
                    help="also each MAP's epochs and, at the end, its counters")  # fmt: skip
    args = ap.parse_args(argv)
    handler = logging.StreamHandler()
    handler.setFormatter(_Format())
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        handlers=[handler])  # fmt: skip
    companion = Companion(args)
    try:
        companion.run(args.duration_s)
    except KeyboardInterrupt:
        log.info("interrupted: exiting")
        companion.ended = "interrupted"
    for m in companion.maps:
        log.debug("MAP %d: %s", m.i, m.counts)
    if companion.ended == "quiet":
        log.info("exiting: the ports of %s silent for %g s", format_ids(
            [m.i for m in companion.maps]), companion.quiet_exit_s)  # fmt: skip
    elif companion.ended == "duration":
        log.info("exiting: --duration-s %g s over", args.duration_s)
    return 130 if companion.ended == "interrupted" else 0


class _Format(logging.Formatter):
    """`paper_companion: message`, warnings and worse with their level."""

    def format(self, record: logging.LogRecord) -> str:
        level = "" if record.levelno < logging.WARNING else f"{record.levelname.lower()}: "
        return f"paper_companion: {level}{record.getMessage()}"


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # before the run (importing, setting up): no traceback
        sys.exit(130)
