"""QGroundControl's initial connection, step by step, against `cosim serve` on real sockets.

QGC (src/Vehicle/InitialConnectStateMachine.{h,cc}) listens on the GCS port and, for a
vehicle it has heard, asks in turn for AUTOPILOT_VERSION, PROTOCOL_VERSION, the
standard modes (AVAILABLE_MODES one index at a time, StandardModes.cc), the component
metadata, every parameter, then the mission, geofence and rally points; it then
follows CURRENT_MODE and, with MAVSDK-like clients, TIMESYNC and SYSTEM_TIME. `Qgc`
below does the same with pymavlink on the GCS port of a `single` vehicle (--speed 1)
and of vehicle 3 of an 8-vehicle `paper` swarm (--speed 4), each asserting every answer
and that HEARTBEATs never pause more than 3.5 s (wall) meanwhile.

The client decodes with pymavlink's development dialect (AVAILABLE_MODES, CURRENT_MODE)
with PROTOCOL_VERSION registered (`cosim.mavlink.protocol_version`), which pymavlink
2.4.50 lacks.
"""

from __future__ import annotations

import itertools
import tempfile
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import development as dev
from pymavlink.generator import mavparse

from cosim.mavlink.protocol_version import (
    MAVLINK_MSG_ID_PROTOCOL_VERSION,
    MAVLink_protocol_version_message,
    register,
)
from cosim.vehicles.px4 import CAPABILITIES
from tests.serve_client import AUTO_TAKEOFF, Client, Server, mav

register(dev)  # the client's dialect decodes PROTOCOL_VERSION

ACCEPTED, DENIED, FAILED = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED, mav.MAV_RESULT_FAILED
FAST_S = 0.5  # every answer within this (QGC's command timeout is longer; this is ours)
MAX_HEARTBEAT_GAP_S = 3.5  # QGC declares a vehicle lost after 3.5 s without a HEARTBEAT
MAVLINK2_MAGIC = 0xFD
SWARM_VEHICLE = 3
COMPONENT_METADATA, COMPONENT_INFORMATION = 397, 395  # not in pymavlink 2.4.50's dialects
#: (name, standard mode, custom_mode word, properties) of the modes a vehicle lists
MODES = [
    ("", mav.MAV_STANDARD_MODE_POSITION_HOLD, 0x00030000, 0),
    ("", mav.MAV_STANDARD_MODE_MISSION, 0x04040000, 1),
    ("Hold", mav.MAV_STANDARD_MODE_NON_STANDARD, 0x03040000, 1),
    ("", mav.MAV_STANDARD_MODE_SAFE_RECOVERY, 0x05040000, 1),
    ("Offboard", mav.MAV_STANDARD_MODE_NON_STANDARD, 0x00060000, 1),
    ("", mav.MAV_STANDARD_MODE_TAKEOFF, 0x02040000, 1),
    ("", mav.MAV_STANDARD_MODE_LAND, 0x06040000, 1),
]
PROTOCOL_VERSION_XML = """<?xml version="1.0"?>
<mavlink><version>3</version><dialect>0</dialect><messages>
 <message id="300" name="PROTOCOL_VERSION">
  <description>Version and capability of protocol version.</description>
  <field type="uint16_t" name="version">Currently active MAVLink version</field>
  <field type="uint16_t" name="min_version">Minimum MAVLink version supported</field>
  <field type="uint16_t" name="max_version">Maximum MAVLink version supported</field>
  <field type="uint8_t[8]" name="spec_version_hash">The first 8 bytes of the git hash</field>
  <field type="uint8_t[8]" name="library_version_hash">The first 8 bytes of the git hash</field>
 </message>
</messages></mavlink>
"""


class Qgc:
    """A ground station on a server's GCS port (as QGC listens on 14550) talking to
    vehicle i: it sends from that port to the vehicle's port, so the vehicle answers on
    its GCS link. Every frame of the vehicle it reads is checked to be MAVLink 2 and
    every HEARTBEAT's arrival is kept."""

    def __init__(self, server: Server, i: int) -> None:
        self.client = Client.listen(server.gcs_port)
        conn = self.client.conn
        conn.mav = dev.MAVLink(conn, srcSystem=255, srcComponent=190)
        conn.mav.robust_parsing = True
        self.addr = ("127.0.0.1", server.vehicle_port(i))
        self.sysid = i + 1
        self.heartbeats: list[float] = []
        self.mavlink1 = 0  # frames of the vehicle that were not MAVLink 2
        self.t0 = time.monotonic()

    def close(self) -> None:
        self.client.close()

    def send(self, msg) -> None:
        self.client.conn.port.sendto(msg.pack(self.client.conn.mav), self.addr)

    def heartbeat(self) -> None:
        self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID,
                                                0, 0, mav.MAV_STATE_ACTIVE, 3))  # fmt: skip

    def _next(self, deadline: float):
        """The vehicle's next message before the deadline (None: none)."""
        while (left := deadline - time.monotonic()) > 0:
            m = self.client.conn.recv_match(blocking=True, timeout=min(left, 0.05))
            if m is None or m.get_type() == "BAD_DATA" or m.get_srcSystem() != self.sysid:
                continue
            self.mavlink1 += m.get_msgbuf()[0] != MAVLINK2_MAGIC
            if m.get_type() == "HEARTBEAT":
                self.heartbeats.append(time.monotonic())
            return m
        return None

    def collect(self, types: set[str], window_s: float, until=None) -> list:
        """The vehicle's messages of `types` within window_s (or until `until(got)`)."""
        got: list = []
        deadline = time.monotonic() + window_s
        while (m := self._next(deadline)) is not None:
            if m.get_type() in types:
                got.append(m)
                if until is not None and until(got):
                    break
        return got

    def recv(self, kind: str, timeout_s: float = FAST_S, cond=None):
        """The vehicle's first message of `kind` satisfying cond (None: none in time)."""
        want = (lambda m: True) if cond is None else cond
        got = self.collect({kind}, timeout_s, until=lambda g: want(g[-1]))
        return got[-1] if got and want(got[-1]) else None

    def command(self, command: int, *params: float) -> None:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(mav.MAVLink_command_long_message(self.sysid, 1, command, 0, *p))

    def request(self, command: int, *params: float, kind: str | None = None, n: int = 1):
        """A command, then (its ACK, the n messages of `kind` it brings), within FAST_S."""
        self.command(command, *params)
        n = n if kind is not None else 0

        def done(got: list) -> bool:
            acks = [m for m in got if m.get_type() == "COMMAND_ACK" and m.command == command]
            return bool(acks) and (len(got) - len(acks) >= n or acks[0].result != ACCEPTED)

        got = self.collect({"COMMAND_ACK", kind or "COMMAND_ACK"}, FAST_S, until=done)
        acks = [m for m in got if m.get_type() == "COMMAND_ACK" and m.command == command]
        assert len(acks) == 1, f"command {command}: {len(acks)} COMMAND_ACKs within {FAST_S} s"
        return acks[0], [m for m in got if m.get_type() == kind]

    def request_message(self, msgid: int, param2: float = 0.0, kind: str | None = None, n=1):
        return self.request(mav.MAV_CMD_REQUEST_MESSAGE, msgid, param2, kind=kind, n=n)

    def max_heartbeat_gap_s(self) -> float:
        """The longest wall time without a HEARTBEAT since this client started."""
        times = [self.t0, *self.heartbeats, time.monotonic()]
        return max(b - a for a, b in itertools.pairwise(times))


# ----------------------------------------------------------------------------- servers


@pytest.fixture(scope="module")
def servers(tmp_path_factory):
    """`single` at --speed 1 and an 8-vehicle `paper` at --speed 4, both with a GCS link
    (started together, so their start-ups overlap)."""
    root = tmp_path_factory.mktemp("qgc")
    started = {
        "single": Server("single", root / "single", gcs=True),
        "paper": Server("paper", root / "paper", gcs=True, speed=4.0, sets=("L=8", "M=200")),
    }
    try:
        for s in started.values():
            s.wait_ready()
        yield started
    finally:
        for s in started.values():
            s.stop()


def vehicle_of(name: str) -> int:
    return 0 if name == "single" else SWARM_VEHICLE


@pytest.fixture(scope="module")
def clients(servers):
    """One ground station per server, on its GCS port, heard by its vehicle."""
    made = {}
    try:
        for name, server in servers.items():
            made[name] = Qgc(server, vehicle_of(name))
            made[name].heartbeat()
            assert made[name].recv("HEARTBEAT", 2.0) is not None, "no HEARTBEAT on the GCS port"
        yield made
    finally:
        for c in made.values():
            c.close()


@pytest.fixture
def qgc(clients, request):
    """The ground station of one server (`request.param`), its queue emptied."""
    gcs = clients[request.param]
    gcs.client.drain()
    gcs.heartbeat()
    return gcs


BOTH = pytest.mark.parametrize("qgc", ["single", "paper"], indirect=True)
SINGLE = pytest.mark.parametrize("qgc", ["single"], indirect=True)
SWARM = pytest.mark.parametrize("qgc", ["paper"], indirect=True)


# ----------------------------------------------------------------------------- PROTOCOL_VERSION


def test_protocol_version_crc_extra_is_pymavlinks():
    """The class's CRC extra and wire layout are what pymavlink's generator makes of the
    message's definition in common.xml."""
    with tempfile.TemporaryDirectory() as tmp:
        xml = Path(tmp) / "protocol_version.xml"
        xml.write_text(PROTOCOL_VERSION_XML)
        (msg,) = mavparse.MAVXML(str(xml), mavparse.PROTOCOL_2_0).message
    cls = MAVLink_protocol_version_message
    assert msg.id == cls.id == MAVLINK_MSG_ID_PROTOCOL_VERSION
    assert msg.crc_extra == cls.crc_extra == 217
    assert [f.name for f in msg.ordered_fields] == cls.ordered_fieldnames
    assert msg.wire_length == cls.unpacker.size == 22


def test_protocol_version_round_trip():
    """Packed by one pymavlink object, decoded by another once registered."""
    packer = dev.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = MAVLink_protocol_version_message(200, 100, 200, [0] * 8, list(range(1, 9))).pack(packer)
    parser = dev.MAVLink(None)
    (m,) = parser.parse_buffer(frame)
    assert m.get_type() == "PROTOCOL_VERSION"
    assert (m.version, m.min_version, m.max_version) == (200, 100, 200)
    assert list(m.spec_version_hash) == [0] * 8
    assert list(m.library_version_hash) == list(range(1, 9))


# ----------------------------------------------------------------------------- the sequence


def initial_connect(q: Qgc) -> list[str]:
    """QGC's InitialConnectStateMachine against q's vehicle, each answer asserted; the
    steps and their answers, for the record."""
    log = []
    q.t0, q.heartbeats, q.mavlink1 = time.monotonic(), [], 0
    # 1. AUTOPILOT_VERSION (REQUEST_MESSAGE 148)
    ack, (av,) = q.request_message(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, kind="AUTOPILOT_VERSION")
    assert ack.result == ACCEPTED
    need = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)  # fmt: skip
    need |= CAPABILITIES & (mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                            | mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)  # fmt: skip
    assert av.capabilities & need == need, f"capabilities 0x{av.capabilities:X}"
    log.append(f"AUTOPILOT_VERSION: ACK ACCEPTED, capabilities 0x{av.capabilities:X}")
    # 2. PROTOCOL_VERSION (REQUEST_MESSAGE 300; older QGC: MAV_CMD_REQUEST_PROTOCOL_VERSION)
    for cmd, params in ((mav.MAV_CMD_REQUEST_MESSAGE, (MAVLINK_MSG_ID_PROTOCOL_VERSION,)),
                        (mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, (1,))):  # fmt: skip
        ack, (pv,) = q.request(cmd, *params, kind="PROTOCOL_VERSION")
        assert ack.result == ACCEPTED
        assert (pv.version, pv.min_version, pv.max_version) == (200, 100, 200)
        assert list(pv.spec_version_hash) == [0] * 8
    log.append("PROTOCOL_VERSION: ACK ACCEPTED, version 200, min 100, max 200")
    # 3. standard modes, one index at a time until mode_index == number_modes
    got, k = [], 1
    while True:
        ack, (m,) = q.request_message(dev.MAVLINK_MSG_ID_AVAILABLE_MODES, k, kind="AVAILABLE_MODES")
        assert ack.result == ACCEPTED and m.mode_index == k
        got.append(m)
        if m.mode_index >= m.number_modes:
            break
        k += 1
    assert [(m.mode_name, m.standard_mode, m.custom_mode, m.properties) for m in got] == MODES
    ack, _ = q.request_message(dev.MAVLINK_MSG_ID_AVAILABLE_MODES, len(MODES) + 1)
    assert ack.result == DENIED, "a mode index beyond the last"
    log.append(f"AVAILABLE_MODES 1..{len(got)}: one each, ACK ACCEPTED; index {len(got) + 1}: "
               "ACK DENIED")  # fmt: skip
    # 4. component information: COMPONENT_METADATA, then COMPONENT_INFORMATION; one ACK each
    for msgid in (COMPONENT_METADATA, COMPONENT_INFORMATION):
        ack, _ = q.request_message(msgid)
        assert ack.result != ACCEPTED
        log.append(f"REQUEST_MESSAGE {msgid}: ACK {mav.enums['MAV_RESULT'][ack.result].name}")
    # 5. every parameter; a gap re-read by index (and index 0 re-read: the path is used)
    q.heartbeat()
    q.send(mav.MAVLink_param_request_list_message(q.sysid, 1))
    values = q.collect({"PARAM_VALUE"}, 2.0, until=lambda g: len(g) >= g[0].param_count)
    assert values, "no PARAM_VALUE after PARAM_REQUEST_LIST"
    count = values[0].param_count
    have = {v.param_index for v in values}
    for index in [*sorted(set(range(count)) - have), 0]:
        q.send(mav.MAVLink_param_request_read_message(q.sysid, 1, b"", index))
        v = q.recv("PARAM_VALUE", cond=lambda m, index=index: m.param_index == index)
        assert v is not None, f"parameter {index} not re-read"
        have.add(v.param_index)
    assert have == set(range(count))
    log.append(f"PARAM_REQUEST_LIST: {count} PARAM_VALUE, indices 0..{count - 1}")
    # 6.–8. mission, geofence, rally points
    for mission_type in (mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE,
                         mav.MAV_MISSION_TYPE_RALLY):  # fmt: skip
        log.append(download(q, mission_type))
    assert q.mavlink1 == 0, "the vehicle sent MAVLink 1 frames"
    gap = q.max_heartbeat_gap_s()
    assert gap < MAX_HEARTBEAT_GAP_S, f"{gap:.2f} s without a HEARTBEAT"
    return log


def download(q: Qgc, mission_type: int) -> str:
    """QGC's download of one mission type: REQUEST_LIST, each item by MISSION_REQUEST_INT,
    then MISSION_ACK ACCEPTED (also after a COUNT of 0)."""
    q.send(mav.MAVLink_mission_request_list_message(q.sysid, 1, mission_type))
    count = q.recv("MISSION_COUNT", cond=lambda m: m.mission_type == mission_type)
    assert count is not None, f"no MISSION_COUNT of type {mission_type}"
    for seq in range(count.count):
        q.send(mav.MAVLink_mission_request_int_message(q.sysid, 1, seq, mission_type))
        item = q.recv("MISSION_ITEM_INT", cond=lambda m, seq=seq: m.seq == seq)
        assert item is not None and item.mission_type == mission_type, f"item {seq}"
    q.send(mav.MAVLink_mission_ack_message(q.sysid, 1, mav.MAV_MISSION_ACCEPTED, mission_type))
    return f"MISSION_REQUEST_LIST type {mission_type}: MISSION_COUNT {count.count}, MISSION_ACK"


@BOTH
def test_initial_connect_sequence(qgc):
    for line in initial_connect(qgc):
        print(line)


@BOTH
def test_all_modes_at_once(qgc):
    """param2 0: every mode, one message each, before nothing else is asked."""
    ack, modes = qgc.request_message(dev.MAVLINK_MSG_ID_AVAILABLE_MODES, 0,
                                     kind="AVAILABLE_MODES", n=len(MODES))  # fmt: skip
    assert ack.result == ACCEPTED
    assert [m.mode_index for m in modes] == list(range(1, len(MODES) + 1))
    assert {m.number_modes for m in modes} == {len(MODES)}
    assert [m.mode_name for m in modes] == [name for name, *_ in MODES]


@SWARM
def test_modes_monitor_on_request_only(qgc):
    """AVAILABLE_MODES_MONITOR is not streamed (the list never changes: in 1.2 s at
    --speed 4, any PX4 rate would show it), but answered when asked for."""
    streamed = qgc.collect({"AVAILABLE_MODES_MONITOR", "CURRENT_MODE"}, 1.2)
    assert not [m for m in streamed if m.get_type() == "AVAILABLE_MODES_MONITOR"]
    ack, (m,) = qgc.request_message(dev.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR,
                                    kind="AVAILABLE_MODES_MONITOR")  # fmt: skip
    assert ack.result == ACCEPTED and m.seq == 0


@SWARM
def test_swarm_vehicle_current_mode_is_offboard(qgc):
    m = qgc.recv("CURRENT_MODE", 1.0)
    assert m is not None, "no CURRENT_MODE in 1 s (0.5 Hz at --speed 4)"
    assert (m.standard_mode, m.custom_mode) == (mav.MAV_STANDARD_MODE_NON_STANDARD, 0x00060000)


# ----------------------------------------------------------------------------- mode changes


@SINGLE
def test_unmapped_standard_modes_failed(qgc):
    """PX4: a standard mode it maps to no mode is FAILED; ALTITUDE_HOLD (PX4's ALTCTL,
    which these vehicles lack) is TEMPORARILY_REJECTED."""
    for standard in (mav.MAV_STANDARD_MODE_NON_STANDARD, mav.MAV_STANDARD_MODE_CRUISE, 99):
        ack, _ = qgc.request(mav.MAV_CMD_DO_SET_STANDARD_MODE, standard)
        assert ack.result == FAILED, f"standard mode {standard}"
    ack, _ = qgc.request(mav.MAV_CMD_DO_SET_STANDARD_MODE, mav.MAV_STANDARD_MODE_ALTITUDE_HOLD)
    assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED


@SINGLE
def test_current_mode_at_once_on_a_change(qgc):
    """Arm, DO_SET_STANDARD_MODE TAKEOFF: CURRENT_MODE TAKEOFF within 0.5 s, though its
    stream was slowed to once a minute; then back to Position and the default rate."""
    ack, _ = qgc.request(mav.MAV_CMD_SET_MESSAGE_INTERVAL, dev.MAVLINK_MSG_ID_CURRENT_MODE, 60e6)
    assert ack.result == ACCEPTED
    qgc.collect(set(), 0.3)  # the one sent as the interval changed
    ack, _ = qgc.request(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == ACCEPTED
    ack, _ = qgc.request(mav.MAV_CMD_DO_SET_STANDARD_MODE, mav.MAV_STANDARD_MODE_TAKEOFF)
    t_ack = time.monotonic()
    assert ack.result == ACCEPTED
    m = qgc.recv("CURRENT_MODE", FAST_S, lambda m: m.standard_mode == mav.MAV_STANDARD_MODE_TAKEOFF)
    assert m is not None, f"no CURRENT_MODE TAKEOFF within {FAST_S} s of the ACK"
    assert m.custom_mode == m.intended_custom_mode == AUTO_TAKEOFF
    assert time.monotonic() - t_ack < FAST_S
    ack, _ = qgc.request(mav.MAV_CMD_DO_SET_STANDARD_MODE, mav.MAV_STANDARD_MODE_POSITION_HOLD)
    assert ack.result == ACCEPTED
    m = qgc.recv("CURRENT_MODE", FAST_S)
    assert m is not None and m.standard_mode == mav.MAV_STANDARD_MODE_POSITION_HOLD
    ack, _ = qgc.request(mav.MAV_CMD_SET_MESSAGE_INTERVAL, dev.MAVLINK_MSG_ID_CURRENT_MODE, 0)
    assert ack.result == ACCEPTED


# ----------------------------------------------------------------------------- time


@SWARM
def test_timesync_offset_stable_at_speed_4(qgc):
    """TIMESYNC requests every 0.1 s for 2 s: ts1 echoed, tc1 on the wall clock's rate
    (simulated time / 4), so the estimated offset varies by less than 20 ms."""
    offsets, sent = [], set()
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        ts1 = time.monotonic_ns()
        sent.add(ts1)
        qgc.send(mav.MAVLink_timesync_message(0, ts1))
        r = qgc.recv("TIMESYNC", 0.1, lambda m, ts1=ts1: m.ts1 == ts1)
        if r is not None:
            offsets.append(r.tc1 - (ts1 + time.monotonic_ns()) / 2)
    assert len(offsets) >= 15, f"{len(offsets)} TIMESYNC answers to {len(sent)} requests"
    spread_ms = (max(offsets) - min(offsets)) / 1e6
    assert spread_ms < 20.0, f"offset estimate varies by {spread_ms:.1f} ms"


@SWARM
def test_timesync_reply_ignored(qgc):
    qgc.send(mav.MAVLink_timesync_message(123456789, 987654321))
    assert qgc.recv("TIMESYNC", 0.3) is None


@BOTH
def test_system_time_is_the_wall_clock(qgc):
    """PX4's GCS link sends no SYSTEM_TIME until asked (its "normal" mode; MAVSDK's api
    link gets it at 1 Hz); once asked for, its unix time is within 1 s of the client's
    clock (at --speed 4 too), its time_boot_ms the simulated clock."""
    assert qgc.recv("SYSTEM_TIME", 1.5) is None
    ack, _ = qgc.request(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_SYSTEM_TIME, 1e6)
    assert ack.result == ACCEPTED
    m = qgc.recv("SYSTEM_TIME", 2.0)
    assert m is not None, "no SYSTEM_TIME in 2 s"
    assert abs(m.time_unix_usec / 1e6 - time.time()) < 1.0, m
    later = qgc.recv("SYSTEM_TIME", 2.0)
    wall_s = (later.time_unix_usec - m.time_unix_usec) / 1e6
    boot_s = (later.time_boot_ms - m.time_boot_ms) / 1e3
    speed = 4.0 if qgc.sysid == SWARM_VEHICLE + 1 else 1.0
    assert boot_s == pytest.approx(wall_s * speed, rel=0.05)


@SINGLE
def test_request_autopilot_capabilities(qgc):
    """MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (520, QGroundControl 4.x): AUTOPILOT_VERSION."""
    ack, got = qgc.request(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1, kind="AUTOPILOT_VERSION")
    assert ack.result == ACCEPTED and len(got) == 1 and got[0].capabilities == CAPABILITIES
