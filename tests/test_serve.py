"""`cosim serve` on real loopback sockets: the PX4-like vehicles as pymavlink clients see
them (issue 9). Each served scenario runs as a `python -m cosim serve` subprocess on its
own block of ports (tests/serve_client.py); every wait is bounded and every subprocess
is ended when its test or the module ends.

Time: most of these behaviours are bound by the simulated clock at --speed 1 (a climb,
a landing, a stream loss). The slow scripts therefore run as background jobs, all
started when the module starts (only those whose tests are selected), each on its own
server, and their tests re-raise what each script found. The quick checks of an idle
vehicle run in the foreground meanwhile, on a `single` server of their own.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import random
import select
import selectors
import socket
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict

import numpy as np
import pytest

from cosim.mavlink.px4modes import MAIN_OFFBOARD, MAIN_POSCTL
from tests.serve_client import (
    AUTO_LAND,
    AUTO_LOITER,
    AUTO_RTL,
    AUTO_TAKEOFF,
    OFFBOARD,
    POSCTL,
    POSITION_ONLY,
    REPO,
    VELOCITY_ONLY,
    Client,
    Job,
    Server,
    Streamer,
    allocate_block,
    mav,
    mode_name,
    rate_hz,
    run_jobs,
    running,
    udp_socket_stats,
    wait_for,
    wait_for_quiet_cpu,
)

NAN = math.nan
HOME_LAT_E7, HOME_LON_E7, HOME_ALT_MM = 473977420, 85455940, 488000  # Params defaults
SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_PREARM_CHECK
)
ACCEPTED = mav.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
SWARM = ("L=8", "M=200")
PASSPHRASE = b"correct horse battery staple"
ACK_S = 0.5  # every command's ACK within this (issue 9)


def result_name(code: int) -> str:
    names = mav.enums["MAV_RESULT"]
    return names[code].name if code in names else str(code)


def armed(hb) -> bool:
    return bool(hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)


def dist(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a, float) - np.asarray(b, float)))


def xyz(lp) -> tuple[float, float, float]:
    return (lp.x, lp.y, lp.z)


def assert_ack(ack, command: int, result: int, what: str) -> None:
    assert ack is not None, f"{what}: no COMMAND_ACK of command {command} within 1 s"
    assert ack.result == result, (
        f"{what}: COMMAND_ACK result {result_name(ack.result)}, expected {result_name(result)}"
    )


def by_type(capture) -> dict[str, list]:
    out = defaultdict(list)
    for r in capture:
        out[r.msg.get_type()].append(r)
    return out


def next_heartbeat(c: Client, what: str, timeout_s: float = 1.5):
    """The first HEARTBEAT sent after now (what was queued is dropped)."""
    c.drain()
    return wait_for(c, "HEARTBEAT", lambda m: True, timeout_s, what)


# ============================================================================ jobs

JOBS: dict[str, tuple] = {}  # name → (script, names of the tests that read it)


def job(*tests: str, quiet: bool = False):
    """Register a job script for the tests named; `quiet`: it measures the wall clock and
    runs alone after the others (`run_jobs`)."""

    def register(fn):
        JOBS[fn.__name__.removeprefix("job_")] = (fn, set(tests), quiet)
        return fn

    return register


@pytest.fixture(scope="module", autouse=True)
def jobs(request, tmp_path_factory):
    """Every job a selected test needs, started at once; stopped at the module's end."""
    selected = {getattr(item, "originalname", item.name) for item in request.session.items}
    started: dict[str, Job] = {}
    root = tmp_path_factory.mktemp("serve-jobs")
    try:
        for name, (fn, tests, quiet) in JOBS.items():
            if tests & selected:
                started[name] = Job(name, fn, root / name, quiet=quiet)
        run_jobs(list(started.values()))
        yield started
    finally:
        for j in started.values():
            j.stop()


def outcome(jobs: dict[str, Job], name: str, part: str = "main") -> None:
    jobs[name].outcome(part)


# ============================================================================ 1. idle vehicle


@pytest.fixture(scope="module")
def idle(tmp_path_factory, jobs):
    with running("single", tmp_path_factory.mktemp("idle")) as s:
        yield s


@pytest.fixture(scope="module")
def idle_capture(idle):
    """3.2 s of everything vehicle 0 of `single` pushes to its client port, at rest, once
    the other servers have started (their start-up starves this one's clock)."""
    wait_for_quiet_cpu()
    with Client.listen(idle.api_port(0)) as c:
        c.recv("HEARTBEAT", 2.0)
        c.drain()
        return c.capture(3.2)


def test_heartbeat_fields_on_the_ground(idle_capture):
    hbs = [r.msg for r in by_type(idle_capture)["HEARTBEAT"]]
    assert hbs, f"no HEARTBEAT in 3.2 s; got {Counter(r.msg.get_type() for r in idle_capture)}"
    for hb in hbs:
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1, hb
        assert hb.type == mav.MAV_TYPE_QUADROTOR, hb
        assert hb.autopilot == mav.MAV_AUTOPILOT_PX4, hb
        assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, hb
        assert not armed(hb), f"disarmed vehicle with SAFETY_ARMED set: {hb}"
        assert hb.system_status == mav.MAV_STATE_STANDBY, hb
        assert hb.custom_mode == POSCTL, f"single starts in {mode_name(hb.custom_mode)}: {hb}"


#: PX4's own custom_mode words (main mode in bits 16–23, sub mode in 24–31), as
#: QGroundControl and MAVSDK decode them
PX4_WORDS = {
    "OFFBOARD": 0x00060000,
    "POSCTL": 0x00030000,
    "AUTO.TAKEOFF": 0x02040000,
    "AUTO.LOITER": 0x03040000,
    "AUTO.RTL": 0x05040000,
    "AUTO.LAND": 0x06040000,
}


def test_mode_words_are_px4s():
    """The mode words the vehicles report and these tests expect are PX4's."""
    ours = [OFFBOARD, POSCTL, AUTO_TAKEOFF, AUTO_LOITER, AUTO_RTL, AUTO_LAND]
    assert ours == list(PX4_WORDS.values())
    assert [mode_name(word) for word in ours] == list(PX4_WORDS)


def test_stream_rates_at_rest(idle_capture):
    t = by_type(idle_capture)
    rates = {k: round(rate_hz(v), 1) for k, v in t.items()}
    hb_gaps = np.diff([r.t for r in t["HEARTBEAT"]])
    assert len(hb_gaps) >= 2 and np.all((hb_gaps > 0.8) & (hb_gaps < 1.25)), (
        f"HEARTBEAT gaps {hb_gaps} s, expected ~1 s"
    )
    assert rates.get("LOCAL_POSITION_NED", 0) >= 10, rates
    assert rates.get("ATTITUDE", 0) >= 10, rates
    assert rates.get("GLOBAL_POSITION_INT", 0) >= 5, rates
    for name in (
        "SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT", "HOME_POSITION", "BATTERY_STATUS",
    ):  # fmt: skip
        assert t[name], f"no {name} in 3.2 s; rates {rates}"
    assert 2 <= len(t["SYS_STATUS"]) <= 5, f"SYS_STATUS not ~1 Hz: {rates}"


def test_status_messages_at_rest(idle_capture):
    t = {k: v[-1].msg for k, v in by_type(idle_capture).items()}
    ss = t["SYS_STATUS"]
    for f in ("present", "enabled", "health"):
        value = getattr(ss, f"onboard_control_sensors_{f}")
        assert value & SENSORS == SENSORS, (
            f"SYS_STATUS sensors {f} = {value:#x} lacks {SENSORS & ~value:#x}"
        )
    ess = t["EXTENDED_SYS_STATE"]
    assert ess.landed_state == mav.MAV_LANDED_STATE_ON_GROUND, ess
    gps = t["GPS_RAW_INT"]
    assert gps.fix_type == mav.GPS_FIX_TYPE_3D_FIX, gps
    assert abs(gps.lat - HOME_LAT_E7) < 100 and abs(gps.lon - HOME_LON_E7) < 100, gps
    gp = t["GLOBAL_POSITION_INT"]
    assert abs(gp.alt - HOME_ALT_MM) < 100 and abs(gp.relative_alt) < 100, gp
    home = t["HOME_POSITION"]
    assert abs(home.latitude - HOME_LAT_E7) < 100 and abs(home.altitude - HOME_ALT_MM) < 100, home
    assert t["BATTERY_STATUS"].battery_remaining > 0, t["BATTERY_STATUS"]


def test_push_port_and_several_speak_first_clients(idle):
    """A listener on the push port and two clients that speak first, all at once; each
    request answered on the link it came from."""
    with (
        Client.listen(idle.api_port(0)) as push,
        Client.speak_first(idle.vehicle_port(0), source_component=191) as a,
        Client.speak_first(idle.vehicle_port(0), source_component=192) as b,
    ):
        a.send_heartbeat()
        b.send_heartbeat()
        for name, c in (("push", push), ("a", a), ("b", b)):
            hb = c.recv("HEARTBEAT", 2.0)
            assert hb is not None and hb.get_srcSystem() == 1, f"client {name}: no HEARTBEAT"
        push.drain()
        b.drain()
        a.drain()
        a.command_long(1, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert a.recv("COMMAND_ACK", 1.0) is not None, "client a: no ACK of its own command"
        assert a.recv("AUTOPILOT_VERSION", 1.0) is not None, "client a: no AUTOPILOT_VERSION"
        others = [m.msg for c in (push, b) for m in c.capture(0.3, ["COMMAND_ACK"])]
        assert not others, f"an ACK meant for client a went to another link: {others}"
        # the push link is answered too (MAVSDK on udpin:14540 speaks over it)
        ack = push.command(1, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
        assert_ack(ack, mav.MAV_CMD_REQUEST_MESSAGE, ACCEPTED, "REQUEST_MESSAGE on the push link")


@pytest.fixture(scope="module")
def client(idle):
    with Client.speak_first(idle.vehicle_port(0)) as c:
        c.send_heartbeat()
        assert c.recv("HEARTBEAT", 2.0) is not None, "no HEARTBEAT after speaking first"
        yield c


def test_request_message_answered(client):
    for msgid, name in (
        (mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION"),
        (mav.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION"),
    ):
        client.drain()
        t0 = time.monotonic()
        client.command_long(1, mav.MAV_CMD_REQUEST_MESSAGE, msgid, NAN, NAN, NAN, NAN, NAN, NAN)
        got = client.capture(0.7, ["COMMAND_ACK", name])
        acks = [r for r in got if r.msg.get_type() == "COMMAND_ACK"]
        replies = [r for r in got if r.msg.get_type() == name]
        assert len(acks) == 1 and acks[0].msg.result == ACCEPTED, (
            f"REQUEST_MESSAGE {name}: ACKs {[a.msg for a in acks]}"
        )
        assert replies and replies[0].t - t0 < ACK_S, f"REQUEST_MESSAGE {name}: no {name} in 0.5 s"
        assert replies[0].msg.get_srcSystem() == 1, replies[0].msg


def test_autopilot_version_capabilities(client):
    client.drain()
    client.command_long(1, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    av = client.recv("AUTOPILOT_VERSION", 1.0)
    assert av is not None, "no AUTOPILOT_VERSION"
    for cap in ("MAVLINK2", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_INT"):
        bit = getattr(mav, f"MAV_PROTOCOL_CAPABILITY_{cap}")
        assert av.capabilities & bit, f"AUTOPILOT_VERSION lacks capability {cap}: {av}"


def test_unknown_command_unsupported_once(client):
    for kind in ("COMMAND_LONG", "COMMAND_INT"):
        client.drain()
        t0 = time.monotonic()
        if kind == "COMMAND_LONG":
            client.command_long(1, 31010, 1, 2, 3, 4, 5, 6, 7)
        else:
            client.command_int(1, 31010, 1, 2, 3, 4, 5, 6, 7.0)
        acks = client.acks(31010, 0.7)
        assert len(acks) == 1, f"{kind} 31010: {len(acks)} ACKs, expected exactly one"
        assert acks[0].msg.result == UNSUPPORTED, f"{kind}: {acks[0].msg}"
        assert acks[0].t - t0 < ACK_S, f"{kind}: ACK after {acks[0].t - t0:.2f} s"
        ack = acks[0].msg
        assert (ack.target_system, ack.target_component) == (255, 190), ack


# commands harmless to a disarmed vehicle on the ground, NaN where a client may send it
HARMLESS = [
    (mav.MAV_CMD_REQUEST_MESSAGE, (mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, NAN, NAN, NAN, NAN)),
    (mav.MAV_CMD_SET_MESSAGE_INTERVAL, (mav.MAVLINK_MSG_ID_BATTERY_STATUS, 0, NAN, NAN, NAN)),
    (mav.MAV_CMD_DO_SET_MODE, (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAIN_POSCTL, NAN, NAN, NAN)),
    (mav.MAV_CMD_COMPONENT_ARM_DISARM, (0, NAN, NAN, NAN, NAN)),  # disarm a disarmed vehicle
    (mav.MAV_CMD_NAV_TAKEOFF, (NAN, NAN, NAN, NAN, NAN)),  # disarmed: refused
    (31011, (NAN, NAN, NAN, NAN, NAN)),
    (mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (NAN, NAN, NAN, NAN, NAN)),
    # second batch: the same commands with NaN where the vehicle needs a number
    (mav.MAV_CMD_SET_MESSAGE_INTERVAL, (NAN, NAN, NAN, NAN, NAN)),
    (mav.MAV_CMD_REQUEST_MESSAGE, (NAN, NAN, NAN, NAN, NAN)),
    (mav.MAV_CMD_DO_SET_MODE, (NAN, NAN, NAN, NAN, NAN)),
    (mav.MAV_CMD_COMPONENT_ARM_DISARM, (NAN, NAN, NAN, NAN, NAN)),
]


@pytest.mark.parametrize("kind", ["COMMAND_LONG", "COMMAND_INT"])
def test_every_command_one_ack_within_half_a_second(idle, client, kind):
    """Distinct commands sent at once (NaN parameters too): one ACK each, each in 0.5 s."""
    first: dict = {}
    second: dict = {}
    for cmd, p in HARMLESS:
        (second if cmd in first else first)[cmd] = p  # one per command id in a batch
    for batch in (first, second):
        client.drain()
        t0 = time.monotonic()
        for cmd, p in batch.items():
            if kind == "COMMAND_LONG":
                client.command_long(1, cmd, *p, NAN, NAN)
            else:
                client.command_int(1, cmd, *p[:4], 0, 0, p[4])
        got = client.capture(0.8, "COMMAND_ACK")
        per = defaultdict(list)
        for r in got:
            per[r.msg.command].append(r)
        for cmd in batch:
            acks = per.get(cmd, [])
            assert len(acks) == 1, (
                f"{kind} {cmd} (params {batch[cmd]}): {len(acks)} ACKs in 0.8 s, expected one; "
                f"all ACKs: {[(r.msg.command, result_name(r.msg.result)) for r in got]}"
            )
            assert acks[0].t - t0 < ACK_S, f"{kind} {cmd}: ACK after {acks[0].t - t0:.2f} s"
        assert set(per) <= set(batch), f"ACKs of commands never sent: {set(per) - set(batch)}"
    idle._check_alive("after commands with NaN parameters")
    hb = next_heartbeat(client, "a heartbeat after the commands")
    assert not armed(hb) and hb.custom_mode == POSCTL, f"state changed by the batch: {hb}"


def test_retries_each_acked_once(client):
    """A client resending (confirmation 0, 1, 2): one ACK per message, no more."""
    client.drain()
    t0 = time.monotonic()
    for confirmation in (0, 1, 2):
        client.command_long(
            1, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION,
            confirmation=confirmation,
        )  # fmt: skip
        time.sleep(0.05)
    acks = client.acks(mav.MAV_CMD_REQUEST_MESSAGE, 0.8)
    assert len(acks) == 3, f"3 sends (confirmation 0, 1, 2): {len(acks)} ACKs"
    assert all(a.msg.result == ACCEPTED for a in acks), [a.msg for a in acks]
    assert acks[-1].t - t0 < 0.1 + ACK_S, f"last ACK after {acks[-1].t - t0:.2f} s"


def test_target_ids(client):
    """Commands for another system or component get no ACK; broadcast (0) gets one."""
    client.drain()
    client.command_long(77, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
    client.send(
        mav.MAVLink_command_long_message(
            1, 42, mav.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0
        )
    )
    client.command_long(0, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    acks = client.acks(mav.MAV_CMD_REQUEST_MESSAGE, 0.7)
    assert len(acks) == 1, (
        f"target 77, target component 42, broadcast: {len(acks)} ACKs, expected 1 (broadcast)"
    )


def test_set_message_interval_changes_rate(client):
    """GLOBAL_POSITION_INT 10 Hz → 2 Hz, ATTITUDE → off (-1), then both back (0)."""
    gpi, att = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_ATTITUDE
    try:
        client.drain()
        before = by_type(client.capture(1.0, ["GLOBAL_POSITION_INT", "ATTITUDE"]))
        r_gpi0 = rate_hz(before["GLOBAL_POSITION_INT"])
        assert 8 <= r_gpi0 <= 12, f"GLOBAL_POSITION_INT at {r_gpi0:.1f} Hz before, expected 10"
        a1 = client.command(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 500_000)
        a2 = client.command(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1)
        assert_ack(a1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, ACCEPTED, "interval 500 ms")
        assert_ack(a2, mav.MAV_CMD_SET_MESSAGE_INTERVAL, ACCEPTED, "interval -1 (off)")
        client.capture(0.3)
        after = by_type(client.capture(2.1, ["GLOBAL_POSITION_INT", "ATTITUDE"]))
        r_gpi1 = rate_hz(after["GLOBAL_POSITION_INT"])
        assert 1.5 <= r_gpi1 <= 2.6, f"GLOBAL_POSITION_INT at {r_gpi1:.1f} Hz after 500 ms"
        assert not after["ATTITUDE"], f"{len(after['ATTITUDE'])} ATTITUDE after interval -1"
        a3 = client.command(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 0)
        a4 = client.command(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0)
        assert_ack(a3, mav.MAV_CMD_SET_MESSAGE_INTERVAL, ACCEPTED, "interval 0 (default)")
        assert_ack(a4, mav.MAV_CMD_SET_MESSAGE_INTERVAL, ACCEPTED, "interval 0 (default)")
        client.capture(0.6)  # GLOBAL_POSITION_INT's old schedule is at most 0.5 s away
        back = by_type(client.capture(1.0, ["GLOBAL_POSITION_INT", "ATTITUDE"]))
        r_gpi2, r_att2 = rate_hz(back["GLOBAL_POSITION_INT"]), rate_hz(back["ATTITUDE"])
        assert 8 <= r_gpi2 <= 12, f"GLOBAL_POSITION_INT at {r_gpi2:.1f} Hz after interval 0"
        assert r_att2 >= 10, (
            f"ATTITUDE at {r_att2:.1f} Hz 0.6 s after interval 0 (default) following -1 "
            "(off): a stream turned off never resumes (vehicles/px4/streams.py Streams.due sets "
            "its next time to inf; set_interval changes interval_s but not next_s)"
        )
    finally:
        client.command_long(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 0)
        client.command_long(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0)


def test_param_request_list(client):
    client.drain()
    client.send(mav.MAVLink_param_request_list_message(1, 1))
    pvs = [r.msg for r in client.capture(0.7, "PARAM_VALUE")]
    assert pvs, "no PARAM_VALUE after PARAM_REQUEST_LIST"
    count = pvs[0].param_count
    indices = sorted(p.param_index for p in pvs)
    assert indices == list(range(count)), f"param_count {count}, indices {indices}"
    values = {p.param_id: p.param_value for p in pvs}
    assert values.get("MAV_SYS_ID") == 1.0, values


def test_mission_request_list_empty(client):
    client.drain()
    client.send(mav.MAVLink_mission_request_list_message(1, 1, mav.MAV_MISSION_TYPE_MISSION))
    mc = client.recv("MISSION_COUNT", 1.0)
    assert mc is not None, "no MISSION_COUNT after MISSION_REQUEST_LIST"
    assert mc.count == 0 and (mc.target_system, mc.target_component) == (255, 190), mc


def test_ftp_requests_are_refused_at_once(client):
    """MAVFTP is not offered: an OpenFileRO (MAVProxy's parameter download) gets a NAK
    with FileNotFound, the next sequence number and the request's opcode, so ground
    stations fall back to PARAM_REQUEST_LIST without waiting for a timeout."""
    client.drain()
    request = [7, 0, 3, 4, 0, 0, 0, 0, 0, 0, 0, 0] + [0] * 239  # seq 7, session 3, open RO
    client.send(mav.MAVLink_file_transfer_protocol_message(0, 1, 1, request))
    nak = client.recv("FILE_TRANSFER_PROTOCOL", 1.0)
    assert nak is not None, "no FILE_TRANSFER_PROTOCOL answer to an FTP request"
    head = list(nak.payload[:13])
    assert head[:6] == [8, 0, 3, 129, 1, 4] and head[12] == 10, head  # NAK, FileNotFound


def test_truncated_datagram_does_not_swallow_next_command(idle, client):
    """UDP carries whole frames: a datagram cut short by one client must not eat the next
    datagram of another (issue 9: truncated frames are dropped and counted, the vehicle
    keeps answering commands)."""
    packer = mav.MAVLink(None, srcSystem=255, srcComponent=77)
    frame = mav.MAVLink_command_long_message(
        1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0
    ).pack(packer)
    missed = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as bad:
        for cut in (10, 20, len(frame) - 1):
            bad.sendto(frame[:cut], ("127.0.0.1", idle.vehicle_port(0)))
            time.sleep(0.05)
            client.drain()
            client.command_long(1, 31012)
            if len(client.acks(31012, 0.6)) != 1:
                missed.append(cut)
    for _ in range(3):  # whatever happened, leave the vehicle's parser in sync
        client.command_long(1, 31013)
        client.acks(31013, 0.2)
    assert not missed, (
        f"{len(missed)} of 3 commands unanswered, each sent after another client's datagram "
        f"holding the first {missed} of {len(frame)} bytes of a frame: the vehicle parses "
        "datagrams as one byte stream (cosim/live/udp.py UdpEdge._decode keeps pymavlink's "
        "buffer across datagrams and peers)"
    )


def test_unknown_message_id_dropped(idle):
    """Random bytes that happen to parse as a frame of an unknown message id (whose checksum
    cannot be checked without its CRC_EXTRA) are garbage to PX4, whose parser fails their
    checksum: no peer learned from them, no telemetry sent back."""
    frames = [
        bytes([0xFD, 4, 0, 0, k, 200, 1, 0xF0, 0xF0, 0xF0, 1, 2, 3, 4, 0x5A, k]) for k in range(5)
    ]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        for f in frames:
            raw.sendto(f, ("127.0.0.1", idle.vehicle_port(0)))
        raw.settimeout(0.6)
        try:
            data = raw.recv(65536)
        except TimeoutError:
            data = None
    assert data is None, (
        f"the vehicle answered a socket that sent only frames of unknown message id 0xF0F0F0 "
        f"with made-up checksums ({len(data)} bytes back): cosim/live/udp.py UdpEdge._decode "
        "accepts pymavlink's MAVLink_unknown and learns the sender as a peer"
    )


# ============================================================================ 2. single: flying


class FlightLog:
    """What a client saw of one vehicle: heartbeats, LOCAL_POSITION_NED, landed state."""

    def __init__(self) -> None:
        self.t_ms: list[int] = []
        self.z: list[float] = []
        self.rel_alt: list[int] = []
        self.landed: list[int] = []
        self.hb: list[tuple[int | None, object]] = []  # (last time_boot_ms, heartbeat)
        self.mode: int | None = None
        self.armed: bool | None = None
        self.first_disarmed_ms: int | None = None

    @property
    def zlast(self):
        return self.z[-1] if self.z else None

    def modes(self) -> list[int]:
        out = []
        for _, hb in self.hb:
            if not out or out[-1] != hb.custom_mode:
                out.append(hb.custom_mode)
        return out

    def add(self, m) -> None:
        kind = m.get_type()
        if kind == "LOCAL_POSITION_NED":
            self.t_ms.append(m.time_boot_ms)
            self.z.append(m.z)
        elif kind == "GLOBAL_POSITION_INT":
            self.rel_alt.append(m.relative_alt)
        elif kind == "EXTENDED_SYS_STATE":
            self.landed.append(m.landed_state)
        elif kind == "HEARTBEAT":
            t = self.t_ms[-1] if self.t_ms else None
            self.hb.append((t, m))
            self.mode, self.armed = m.custom_mode, armed(m)
            if not self.armed and self.first_disarmed_ms is None:
                self.first_disarmed_ms = t

    def describe(self) -> str:
        return (
            f"modes {[mode_name(m) for m in self.modes()]}, armed {self.armed}, z {self.zlast}, "
            f"landed states {self.landed[-5:]}"
        )


def record_until(c: Client, done, timeout_s: float) -> FlightLog:
    """Record HEARTBEAT, position and landed state until done(log) after a HEARTBEAT or
    EXTENDED_SYS_STATE."""
    log = FlightLog()
    deadline = time.monotonic() + timeout_s
    types = ["HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE"]
    while time.monotonic() < deadline:
        m = c.recv(types, 0.5)
        if m is None:
            continue
        log.add(m)
        if m.get_type() in ("HEARTBEAT", "EXTENDED_SYS_STATE") and done(log):
            return log
    raise AssertionError(f"not done within {timeout_s} s: {log.describe()}")


def start_client(s: Server, i: int = 0, **kw) -> Client:
    c = Client.speak_first(s.vehicle_port(i), **kw)
    c.send_heartbeat()
    assert c.recv("HEARTBEAT", 2.0) is not None, f"vehicle {i}: no HEARTBEAT after speaking"
    return c


@job("test_arm_takeoff_land_auto_disarm")
def job_landing(job: Job) -> None:
    s = job.server("single")
    s.wait_ready()
    with job.part("main"), start_client(s) as c:
        hb = next_heartbeat(c, "a heartbeat at start")
        assert not armed(hb), f"not disarmed at start: {hb}"
        t0 = time.monotonic()
        ack = c.arm(1)
        assert_ack(ack, mav.MAV_CMD_COMPONENT_ARM_DISARM, ACCEPTED, "arm")
        assert time.monotonic() - t0 < ACK_S, "arm ACK later than 0.5 s"
        hb = wait_for(c, "HEARTBEAT", armed, 1.5, "SAFETY_ARMED in the heartbeat after arm")
        assert hb.system_status == mav.MAV_STATE_ACTIVE, f"armed but not ACTIVE: {hb}"
        assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, hb

        # takeoff as MAVSDK sends it: every parameter NaN → MIS_TAKEOFF_ALT (2.5 m)
        ack = c.command(1, mav.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
        assert_ack(ack, mav.MAV_CMD_NAV_TAKEOFF, ACCEPTED, "takeoff")
        log = record_until(
            c, lambda g: g.mode == AUTO_LOITER and g.zlast is not None and g.zlast < -2.4, 8.0
        )
        modes = log.modes()
        assert AUTO_TAKEOFF in modes and modes.index(AUTO_TAKEOFF) < modes.index(AUTO_LOITER), (
            f"modes after takeoff: {[mode_name(m) for m in modes]}"
        )
        assert abs(log.zlast + 2.5) < 0.15, f"z after takeoff {log.zlast:.2f} (NED, up < 0)"
        assert max(log.rel_alt) > 2000, f"GLOBAL_POSITION_INT relative_alt max {max(log.rel_alt)}"
        in_air = {mav.MAV_LANDED_STATE_IN_AIR, mav.MAV_LANDED_STATE_TAKEOFF}
        assert in_air & set(log.landed), f"landed states in flight: {log.landed}"

        ack = c.command(1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN)
        assert_ack(ack, mav.MAV_CMD_NAV_LAND, ACCEPTED, "land")
        log = record_until(
            c, lambda g: g.armed is False and g.landed[-1:] == [mav.MAV_LANDED_STATE_ON_GROUND],
            14.0,
        )  # fmt: skip
        assert AUTO_LAND in log.modes(), f"modes after land: {log.describe()}"
        assert mav.MAV_LANDED_STATE_LANDING in log.landed, f"landing: {log.landed}"
        assert log.zlast > -0.05, f"z {log.zlast:.3f} m when disarmed and ON_GROUND"
        touchdown = next(t for t, z in zip(log.t_ms, log.z, strict=True) if z > -0.05)
        disarm = log.first_disarmed_ms
        delay_s = (disarm - touchdown) / 1e3
        assert 1.5 <= delay_s <= 3.5, (
            f"disarmed {delay_s:.2f} s after touchdown (z > -5 cm at t = {touchdown} ms, "
            f"first disarmed HEARTBEAT at t ≈ {disarm} ms); PX4's COM_DISARM_LAND is 2 s "
            "(vehicles/px4/flight.py _touchdown: landed_since_s = -inf while airborne makes "
            "t - landed_since_s infinite, so it disarms as soon as z > -5 cm)"
        )
        hb = next_heartbeat(c, "a heartbeat after landing")
        assert hb.system_status == mav.MAV_STATE_STANDBY and not armed(hb), hb


def test_arm_takeoff_land_auto_disarm(jobs):
    outcome(jobs, "landing")


@job("test_takeoff_altitude_param7_is_amsl")
def job_amsl(job: Job) -> None:
    """PX4 reads MAV_CMD_NAV_TAKEOFF param7 as altitude AMSL (QGroundControl sends home
    altitude + the climb): home 488 m AMSL, param7 = 492 m → hold about 4 m up."""
    s = job.server("single")
    s.wait_ready()
    with job.part("main"), start_client(s) as c:
        assert_ack(c.arm(1), mav.MAV_CMD_COMPONENT_ARM_DISARM, ACCEPTED, "arm")
        home = c.last("GLOBAL_POSITION_INT").alt / 1e3  # on the ground: home altitude
        ack = c.command(1, mav.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, home + 4.0)
        assert_ack(ack, mav.MAV_CMD_NAV_TAKEOFF, ACCEPTED, "takeoff to 4 m")
        try:
            log = record_until(c, lambda g: g.mode == AUTO_LOITER, 5.0)
        except AssertionError as exc:
            lp = c.last("LOCAL_POSITION_NED")
            raise AssertionError(
                f"takeoff with param7 = {home + 4.0:.1f} m AMSL (home {home:.1f} m): {exc}; "
                f"now z = {lp.z:.1f} m, climbing at {-lp.vz:.1f} m/s (vehicles/px4/commands.py "
                "_takeoff: param7 taken as a height above home)"
            ) from None
        assert abs(log.zlast + 4.0) < 0.3, f"takeoff to 4 m above home held at z = {log.zlast}"


def test_takeoff_altitude_param7_is_amsl(jobs):
    outcome(jobs, "amsl")


@job("test_offboard_refused_without_setpoints_then_flown")
def job_offboard(job: Job) -> None:
    s = job.server("single")
    s.wait_ready()
    with job.part("main"), start_client(s) as c:
        assert_ack(c.arm(1), mav.MAV_CMD_COMPONENT_ARM_DISARM, ACCEPTED, "arm")
        assert_ack(c.offboard(1), mav.MAV_CMD_DO_SET_MODE, TEMP_REJECTED, "offboard, armed")
        hb = next_heartbeat(c, "a heartbeat after the refusal")
        assert hb.custom_mode != OFFBOARD, f"OFFBOARD refused but shown: {hb}"

        lp = c.last("LOCAL_POSITION_NED")
        target = (lp.x + 3.0, lp.y - 2.0, -2.5)
        with Streamer(c, 1, pos=target, type_mask=POSITION_ONLY) as stream:
            time.sleep(0.3)
            assert_ack(c.offboard(1), mav.MAV_CMD_DO_SET_MODE, ACCEPTED, "offboard, streaming")
            hb = next_heartbeat(c, "a heartbeat after offboard")
            assert hb.custom_mode == OFFBOARD, f"heartbeat after the accepted switch: {hb}"
            lp = wait_for(
                c, "LOCAL_POSITION_NED", lambda m: dist(xyz(m), target) < 0.5, 8.0,
                f"LOCAL_POSITION_NED within 0.5 m of the target {target}",
            )  # fmt: skip
            stream.stop()
            t_stop = time.monotonic()
        held = lp
        # the stream stops: hold (AUTO.LOITER) after offboard_loss_s, said in a STATUSTEXT
        text = c.recv("STATUSTEXT", 3.0)
        assert text is not None, "no STATUSTEXT within 3 s of the setpoint stream stopping"
        loss_s = time.monotonic() - t_stop
        assert 0.7 <= loss_s <= 1.8, f"STATUSTEXT {loss_s:.2f} s after the last setpoint (1 s)"
        hb = next_heartbeat(c, "a heartbeat after the loss")
        assert hb.custom_mode == AUTO_LOITER, (
            f"after the stream stopped: {mode_name(hb.custom_mode)} ({text.text!r})"
        )
        c.capture(0.5)
        lp = c.last("LOCAL_POSITION_NED")
        assert dist(xyz(lp), xyz(held)) < 0.5, f"drifted from {xyz(held)} to {xyz(lp)} in hold"

        # velocity setpoints (MAVSDK's 0x9C7 mask): it moves at that velocity
        vel = (1.0, -0.5, 0.0)
        with Streamer(c, 1, vel=vel, type_mask=VELOCITY_ONLY):
            time.sleep(0.3)
            assert_ack(c.offboard(1), mav.MAV_CMD_DO_SET_MODE, ACCEPTED, "offboard, velocity")
            c.capture(1.2)  # the speed settles
            got = [r.msg for r in c.capture(1.5, "LOCAL_POSITION_NED")]
        assert len(got) > 10, "no LOCAL_POSITION_NED while flying at a velocity"
        dt = (got[-1].time_boot_ms - got[0].time_boot_ms) / 1e3
        v = tuple((b - a) / dt for a, b in zip(xyz(got[0]), xyz(got[-1]), strict=True))
        assert dist(v, vel) < 0.15, f"moved at {v} m/s, setpoint {vel} m/s"
        mean_v = (np.mean([m.vx for m in got]), np.mean([m.vy for m in got]))
        assert dist(mean_v, vel[:2]) < 0.1, f"LOCAL_POSITION_NED vx, vy {mean_v}, set {vel}"


def test_offboard_refused_without_setpoints_then_flown(jobs):
    outcome(jobs, "offboard")


# ============================================================================ 3. swarm


@job("test_swarm_heartbeats_offboard_and_one_gcs_port", "test_two_vehicles_flown_independently")
def job_swarm(job: Job) -> None:
    s = job.server("paper", sets=SWARM, gcs=True)
    s.wait_ready()
    with job.part("heartbeats"):
        swarm_heartbeats(s)
    with job.part("two vehicles"):
        two_vehicles(s)


def swarm_heartbeats(s: Server) -> None:
    with Client.listen(s.gcs_port) as gcs, Client.listen(s.api_port(2)) as api:
        got = gcs.capture(2.3, ["HEARTBEAT", "LOCAL_POSITION_NED"])
        mine = api.capture(1.0, ["HEARTBEAT", "LOCAL_POSITION_NED"])
    hbs = {r.msg.get_srcSystem(): r.msg for r in got if r.msg.get_type() == "HEARTBEAT"}
    assert sorted(hbs) == list(range(1, 9)), f"system ids on the GCS port: {sorted(hbs)}"
    for sysid, hb in hbs.items():
        assert hb.custom_mode == OFFBOARD and armed(hb), f"system {sysid} at start: {hb}"
        assert hb.system_status == mav.MAV_STATE_ACTIVE, f"system {sysid}: {hb}"
    lpn = defaultdict(list)
    for r in got:
        if r.msg.get_type() == "LOCAL_POSITION_NED":
            lpn[r.msg.get_srcSystem()].append(r)
    for sysid in range(1, 9):
        hz = rate_hz(lpn[sysid])
        assert 5 <= hz <= 10.8, f"system {sysid} LOCAL_POSITION_NED on the GCS link: {hz:.1f} Hz"
        assert abs(lpn[sysid][-1].msg.z + 20.0) < 1.0, f"not at h = 20 m: {lpn[sysid][-1].msg}"
    assert {r.msg.get_srcSystem() for r in mine} == {3}, "push port of MAP 2 carries others"
    assert rate_hz([r for r in mine if r.msg.get_type() == "LOCAL_POSITION_NED"]) >= 10


def two_vehicles(s: Server) -> None:
    with start_client(s, 1) as c1, start_client(s, 5) as c5, start_client(s, 0) as c0:
        p1, p5 = c1.last("LOCAL_POSITION_NED"), c5.last("LOCAL_POSITION_NED")
        assert p1.get_srcSystem() == 2 and p5.get_srcSystem() == 6, (p1, p5)
        t1 = (p1.x + 12.0, p1.y + 4.0, -23.0)
        t5 = (p5.x - 6.0, p5.y - 12.0, -18.0)
        try:
            with Streamer(c1, 2, pos=t1), Streamer(c5, 6, pos=t5):
                deadline = time.monotonic() + 9.0
                d1 = d5 = math.inf
                while time.monotonic() < deadline and (d1 >= 0.5 or d5 >= 0.5):
                    m1, m5 = c1.last("LOCAL_POSITION_NED"), c5.last("LOCAL_POSITION_NED")
                    d1, d5 = dist(xyz(m1), t1), dist(xyz(m5), t5)
                    time.sleep(0.2)
                assert d1 < 0.5 and d5 < 0.5, (
                    f"after 9 s: MAP 1 {d1:.2f} m from its target, MAP 5 {d5:.2f} m from its"
                )
                h1 = next_heartbeat(c1, "MAP 1 heartbeat")
                h5 = next_heartbeat(c5, "MAP 5 heartbeat")
                assert h1.custom_mode == OFFBOARD and h5.custom_mode == OFFBOARD, (h1, h5)
                h0 = next_heartbeat(c0, "MAP 0 heartbeat")
                m0 = c0.last("LOCAL_POSITION_NED")
                assert h0.custom_mode == OFFBOARD and abs(m0.z + 20.0) < 1.0, (
                    f"MAP 0 (not taken over) left its controller: {h0} {m0}"
                )
        finally:  # back to their controllers
            time.sleep(1.2)
            for c, sysid in ((c1, 2), (c5, 6)):
                c.set_mode(sysid, 6)


def test_swarm_heartbeats_offboard_and_one_gcs_port(jobs):
    outcome(jobs, "swarm", "heartbeats")


def test_two_vehicles_flown_independently(jobs):
    outcome(jobs, "swarm", "two vehicles")


@job("test_takeover_and_handback_of_map3")
def job_takeover(job: Job) -> None:
    s = job.server("paper", sets=SWARM)
    s.wait_ready()
    with job.part("main"):
        takeover(s)


def takeover(s: Server) -> None:
    with start_client(s, 3) as c, start_client(s, 4) as o:
        hb = next_heartbeat(c, "MAP 3 heartbeat")
        assert hb.get_srcSystem() == 4 and hb.custom_mode == OFFBOARD, hb
        lp0 = c.last("LOCAL_POSITION_NED")
        target = (lp0.x + 15.0, lp0.y - 10.0, -25.0)
        o0 = o.last("LOCAL_POSITION_NED")
        with Streamer(c, 4, pos=target):
            lp = wait_for(
                c, "LOCAL_POSITION_NED", lambda m: dist(xyz(m), target) < 0.5, 10.0,
                f"MAP 3 within 0.5 m of the client's target {target}",
            )  # fmt: skip
            hb = next_heartbeat(c, "MAP 3 heartbeat while taken over")
            assert hb.custom_mode == OFFBOARD, f"taken over but shows {hb}"
            o1 = o.last("LOCAL_POSITION_NED")
            ho = next_heartbeat(o, "MAP 4 heartbeat")
            assert ho.custom_mode == OFFBOARD and armed(ho), f"MAP 4 disturbed: {ho}"
            assert dist(xyz(o0), xyz(o1)) > 0.5 or math.hypot(o1.vx, o1.vy) > 0.1, (
                f"MAP 4 stopped flocking: {o0} → {o1}"
            )
        text = c.recv("STATUSTEXT", 3.0)
        assert text is not None, "no STATUSTEXT after the client's stream stopped"
        hb = next_heartbeat(c, "a heartbeat after the loss")
        assert hb.custom_mode == AUTO_LOITER, f"after the stream: {mode_name(hb.custom_mode)}"
        held = c.last("LOCAL_POSITION_NED")
        assert dist(xyz(held), xyz(lp)) < 1.0, f"hold drifted: {xyz(lp)} → {xyz(held)}"

        ack = c.command(4, mav.MAV_CMD_DO_SET_MODE, 1, MAIN_OFFBOARD, 0, NAN, NAN, NAN, NAN)
        assert_ack(ack, mav.MAV_CMD_DO_SET_MODE, ACCEPTED, "OFFBOARD without a stream (hand back)")
        hb = next_heartbeat(c, "a heartbeat after the hand-back")
        assert hb.custom_mode == OFFBOARD, hb
        c.capture(2.0)
        after = c.last("LOCAL_POSITION_NED")
        assert dist(xyz(after), xyz(held)) > 1.0, (
            f"handed back but not moving under the swarm law: {xyz(held)} → {xyz(after)}"
        )
    rc = s.stop()
    assert rc == 130, f"SIGINT: exit code {rc}\n{s.output()}"
    summary = s.summary()
    assert summary.get("interrupted") is True, "summary.json of a Ctrl-C'd run not marked"
    events = [e for e in summary["events"] if 3 in e.get("maps", [])]
    kinds = [e["kind"] for e in events]
    assert "takeover" in kinds, f"no takeover event of MAP 3: {events}"
    t_take = next(e["t_s"] for e in events if e["kind"] == "takeover")
    backs = [e for e in events if e["kind"] == "handback"]
    assert any(e.get("to") == "controller" for e in backs), f"no hand-back to controller: {events}"
    t_loss = min(e["t_s"] for e in backs)
    t_back = max(e["t_s"] for e in backs if e.get("to") == "controller")
    rows = s.metrics()
    during = [r for r in rows if t_take + 0.15 < r["t_s"] < t_loss - 0.15]
    assert during, f"no metrics rows between takeover {t_take} and loss {t_loss}"
    assert all(r["maps_taken_over"] == 1 for r in during), [r["maps_taken_over"] for r in during]
    assert sum(r["setpoints_refused"] for r in during) > 0, "MAP 3's controller never refused"
    others = [r for r in rows if r["t_s"] < t_take - 0.15 or r["t_s"] > t_back + 0.15]
    assert all(r["maps_taken_over"] == 0 for r in others), "maps_taken_over ≠ 0 outside"


def test_takeover_and_handback_of_map3(jobs):
    outcome(jobs, "takeover")


# ============================================================================ 4. robustness


def flood_datagrams(seed: int, n: int = 10_000) -> tuple[list[tuple[str, bytes]], Counter]:
    """n (kind, datagram) for vehicle 0 (system 1): random bytes, truncated frames, bad
    CRCs (MAVLink 2 and 1), some oversize and some well formed for another system; the
    last one a truncated frame."""
    rng = random.Random(seed)
    packer = mav.MAVLink(None, srcSystem=200, srcComponent=1)

    def frame() -> bytes:
        kind = rng.randrange(3)
        if kind == 0:  # would arm the vehicle if it got through
            msg = mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        elif kind == 1:
            msg = mav.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, 1, POSITION_ONLY, 50, 50, -50, 0, 0, 0, 0, 0, 0, 0, 0
            )
        else:
            msg = mav.MAVLink_command_long_message(1, 1, 31020, 0, 0, 0, 0, 0, 0, 0, 0)
        return bytes(msg.pack(packer, force_mavlink1=rng.random() < 0.2))

    out, kinds = [], Counter()
    for _ in range(n - 1):
        r = rng.random()
        if r < 0.3:
            kind, data = "random", rng.randbytes(rng.randint(1, 280))
            if rng.random() < 0.3:
                data = bytes([rng.choice((0xFD, 0xFE))]) + data
        elif r < 0.6:
            f = frame()
            kind, data = "truncated", f[: rng.randint(1, len(f) - 1)]
        elif r < 0.9:
            f = bytearray(frame())
            crc_byte = rng.random() < 0.5
            pos = len(f) - 1 - rng.randrange(2) if crc_byte else rng.randrange(10, len(f) - 2)
            f[pos] ^= 1 << rng.randrange(8)
            kind, data = "bad crc", bytes(f)
        elif r < 0.95:
            kind, data = "oversize", rng.randbytes(rng.randint(2049, 4000))
        else:  # well formed, for system 99: acted on by nobody
            msg = mav.MAVLink_command_long_message(99, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            kind, data = "wrong target", bytes(msg.pack(packer))
        kinds[kind] += 1
        out.append((kind, data))
    f = frame()
    out.append(("truncated", f[: len(f) // 2]))
    kinds["truncated"] += 1
    return out, kinds


class Listener(threading.Thread):
    """Records (wall time, message) of a client in the background."""

    def __init__(self, client: Client) -> None:
        super().__init__(daemon=True)
        self.client, self.got, self.stop_ = client, [], threading.Event()

    def run(self) -> None:
        while not self.stop_.is_set():
            m = self.client.conn.recv_match(blocking=True, timeout=0.1)
            if m is not None:
                self.got.append((time.monotonic(), m))

    def times(self, kind: str, t0: float, t1: float) -> list[float]:
        return [t for t, m in self.got if m.get_type() == kind and t0 <= t <= t1]


def _readable(sock: socket.socket) -> bool:
    return bool(select.select([sock], [], [], 0.0)[0])


@job("test_flood_of_bad_datagrams", "test_flood_counted_in_summary", quiet=True)
def job_flood(job: Job) -> None:
    datagrams, kinds = flood_datagrams(seed=9)
    s = job.server("single", duration_s=8.0)
    s.wait_ready()
    port = s.vehicle_port(0)
    kernel = {}
    with job.part("main"):
        push = Client.listen(s.api_port(0))
        listener = Listener(push)
        listener.start()
        try:
            with start_client(s) as c:
                time.sleep(1.0)
                kernel["before"] = udp_socket_stats(port)
                with (
                    socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as bad,
                    socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other,
                ):
                    bad.setblocking(False)
                    other.setblocking(False)
                    t_flood0 = time.monotonic()
                    for k in range(0, len(datagrams), 50):  # 10 000 in about 2 s
                        for kind, d in datagrams[k : k + 50]:
                            with contextlib.suppress(BlockingIOError):
                                (other if kind == "wrong target" else bad).sendto(
                                    d, ("127.0.0.1", port)
                                )
                        time.sleep(0.01)
                    t_flood1 = time.monotonic()
                    deadline = time.monotonic() + 2.0  # until the vehicle read them all
                    while (q := udp_socket_stats(port)) and q[0] and time.monotonic() < deadline:
                        time.sleep(0.01)
                    kernel["after"] = q
                    c.drain()
                    t0 = time.monotonic()
                    c.command_long(1, 31021)
                    acks = c.acks(31021, 0.8)
                    if len(acks) != 1:  # a second try: a lost command or a dead endpoint?
                        c.command_long(1, 31022)
                        retry = c.acks(31022, 0.8)
                    answered_flooder = _readable(bad)
                assert q is not None and q[0] == 0, f"{q[0]} bytes still queued 2 s after"
                assert len(acks) == 1 and acks[0].t - t0 < ACK_S, (
                    f"after the flood: {len(acks)} ACKs of one command"
                    + (f", after {acks[0].t - t0:.2f} s" if acks else "")
                    + (f"; a second command then got {len(retry)}" if len(acks) != 1 else "")
                    + " (the flood ends with a truncated frame: see "
                    "test_truncated_datagram_does_not_swallow_next_command)"
                )
                assert not answered_flooder, (
                    "the vehicle sent frames to the socket that sent only garbage: it learned "
                    "it as a peer from random bytes that pymavlink parsed as a message of an "
                    "unknown id, whose checksum it cannot check (cosim/live/udp.py "
                    "UdpEdge._decode accepts MAVLink_unknown; see test_unknown_message_id_dropped)"
                )
                time.sleep(1.0)
                hb = next_heartbeat(c, "a heartbeat after the flood")
                assert not armed(hb), f"a bad frame armed the vehicle: {hb}"
        finally:
            listener.stop_.set()
            listener.join(2)
            push.close()
        hb_t = listener.times("HEARTBEAT", t_flood0 - 1.0, t_flood1 + 1.0)
        gaps = np.diff(hb_t)
        assert len(hb_t) >= 3 and gaps.max() < 1.3, f"heartbeat gaps around the flood: {gaps}"
        lp_before = len(listener.times("LOCAL_POSITION_NED", t_flood0 - 1.0, t_flood0))
        lp_during = len(listener.times("LOCAL_POSITION_NED", t_flood0, t_flood1))
        rate_during = lp_during / (t_flood1 - t_flood0)
        assert rate_during >= 0.9 * lp_before, (
            f"LOCAL_POSITION_NED {rate_during:.0f} Hz during the flood, {lp_before} Hz before"
        )
    rc = s.wait_exit(30.0)
    with job.part("summary"):
        assert "after" in kernel, "the flood was not sent (see test_flood_of_bad_datagrams)"
        assert rc == 0, f"exit code {rc}\n{s.output()}"
        stats = s.summary()["stats"]
        udp, px4 = stats["udp"], stats["px4"]
        n = len(datagrams)
        lost = kernel["after"][1] - kernel["before"][1]  # dropped by the kernel, never read
        assert lost <= 0.2 * n, (
            f"the kernel dropped {lost} of {n} datagrams: the vehicle did not keep up with "
            f"5000 datagrams/s; counted {udp}"
        )
        received = n - lost
        assert udp.get("datagrams", 0) >= received, f"{received} received, counted: {udp}"
        drops = sum(v for k, v in udp.items() if k.startswith("dropped"))
        bad_received = received - kinds["wrong target"]
        assert drops >= 0.95 * bad_received, (
            f"{drops} drops counted for about {bad_received} bad datagrams read ({dict(kinds)}, "
            f"{lost} lost in the kernel): {udp}; a truncated frame left in pymavlink's buffer "
            "is never counted, and unknown message ids count as accepted (cosim/live/udp.py "
            "UdpEdge._decode)"
        )
        wrong = px4.get("wrong target", 0)
        assert wrong >= 0.95 * kinds["wrong target"] * received / n, (
            f"of {kinds['wrong target']} well-formed frames for system 99 in the flood, "
            f"{wrong} were decoded (counted 'wrong target'): the others were swallowed by the "
            "garbage before them (pymavlink's buffer kept across datagrams); px4 counters: "
            f"wrong target {wrong}, {sum(k.startswith('ignored UNKNOWN') for k in px4)} "
            "'ignored UNKNOWN_<id>' keys (one per random message id: unbounded)"
        )
        assert udp.get("dropped: oversize datagram", 0) >= 0.8 * kinds["oversize"], (udp, kinds)


def test_flood_of_bad_datagrams(jobs):
    outcome(jobs, "flood")


def test_flood_counted_in_summary(jobs):
    outcome(jobs, "flood", "summary")


# ============================================================================ 5. signing


@job("test_signing_obeys_signed_ignores_others", "test_signing_refusals_counted")
def job_signing(job: Job) -> None:
    keyfile = job.root / "key.txt"
    keyfile.parent.mkdir(parents=True, exist_ok=True)
    keyfile.write_bytes(PASSPHRASE + b"\n")
    key = hashlib.sha256(PASSPHRASE).digest()
    s = job.server("single", duration_s=9.0, signing_key=keyfile)
    s.wait_ready(key=key)
    sent = Counter()
    with job.part("main"):
        good = Client.speak_first(s.vehicle_port(0), source_component=191)
        good.conn.setup_signing(key, sign_outgoing=True)
        wrong = Client.speak_first(s.vehicle_port(0), source_component=192)
        wrong.conn.setup_signing(hashlib.sha256(b"not the key").digest(), sign_outgoing=True)
        plain = Client.speak_first(s.vehicle_port(0), source_component=193)
        try:
            good.send_heartbeat()
            assert good.recv("HEARTBEAT", 2.0) is not None, "signed client: no HEARTBEAT"
            for name, c in (("unsigned", plain), ("wrongly signed", wrong)):
                c.drain()
                c.command_long(1, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
                c.command_long(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                for _ in range(10):
                    c.setpoint(1, pos=(5.0, 5.0, -5.0))
                    time.sleep(0.02)
                sent[name] += 12
                got = c.capture(0.5, ["COMMAND_ACK", "AUTOPILOT_VERSION"])
                assert not got, f"{name} commands answered: {[r.msg for r in got]}"
            hb = next_heartbeat(good, "a heartbeat to the signed client")
            assert not armed(hb), f"armed by an unsigned or wrongly signed command: {hb}"
            assert_ack(good.arm(1), mav.MAV_CMD_COMPONENT_ARM_DISARM, ACCEPTED, "signed arm")
            # the other setpoints were not taken: offboard has no stream to switch to
            with (
                Streamer(plain, 1, pos=(5.0, 5.0, -5.0)) as st_plain,
                Streamer(wrong, 1, pos=(5.0, 5.0, -5.0)) as st_wrong,
            ):
                time.sleep(0.4)
                ack = good.set_mode(1, 6)
            sent["unsigned"] += st_plain.sent
            sent["wrongly signed"] += st_wrong.sent
            assert_ack(
                ack, mav.MAV_CMD_DO_SET_MODE, TEMP_REJECTED,
                "offboard while only unsigned and wrongly signed setpoints arrive",
            )  # fmt: skip
            # a replayed signed frame is refused
            frame = mav.MAVLink_command_long_message(1, 1, 31030, 0, 0, 0, 0, 0, 0, 0, 0).pack(
                good.conn.mav
            )
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
                for _ in range(2):
                    raw.sendto(frame, ("127.0.0.1", s.vehicle_port(0)))
                    time.sleep(0.2)
            # signed setpoints are obeyed
            lp0 = good.last("LOCAL_POSITION_NED")
            target = (lp0.x + 2.0, lp0.y, -3.0)
            with Streamer(good, 1, pos=target):
                time.sleep(0.3)
                ack = good.set_mode(1, 6)
                assert_ack(ack, mav.MAV_CMD_DO_SET_MODE, ACCEPTED, "signed offboard")
                wait_for(
                    good, "LOCAL_POSITION_NED", lambda m: dist(xyz(m), target) < 1.0, 4.0,
                    f"signed setpoints: within 1 m of {target}",
                )  # fmt: skip
        finally:
            for c in (good, wrong, plain):
                c.close()
    rc = s.wait_exit(30.0)
    with job.part("summary"):
        assert rc == 0, f"exit code {rc}\n{s.output()}"
        udp = s.summary()["stats"]["udp"]
        assert udp.get("dropped: unsigned", 0) >= sent["unsigned"], (udp, dict(sent))
        assert udp.get("dropped: bad signature", 0) >= sent["wrongly signed"], (udp, dict(sent))
        assert udp.get("dropped: replayed or old timestamp", 0) >= 1, udp


def test_signing_obeys_signed_ignores_others(jobs):
    outcome(jobs, "signing")


def test_signing_refusals_counted(jobs):
    outcome(jobs, "signing", "summary")


# ============================================================================ 6. pacing

PACING_S = 10.0


@job("test_pacing", quiet=True)
def job_pacing(job: Job) -> None:
    """Two `single` servers at --speed 1 and 5: LOCAL_POSITION_NED time_boot_ms against
    the wall clock over PACING_S."""
    servers = {speed: job.server("single", f"speed-{speed:g}", speed=speed) for speed in (1, 5)}
    clients = {}
    samples: dict[int, list[tuple[float, int]]] = {1: [], 5: []}
    with job.part("main"):
        try:
            for speed, s in servers.items():
                s.wait_ready()
                c = clients[speed] = Client.listen(s.api_port(0))
                c.recv("HEARTBEAT", 2.0)  # the vehicle now answers this push link
                # fewer frames to parse: LOCAL_POSITION_NED at 20 Hz (simulated), no ATTITUDE
                c.command_long(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 50_000)
                c.command_long(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1)
            time.sleep(0.5)
            sel = selectors.DefaultSelector()
            for speed, c in clients.items():
                c.drain()  # nothing queued before the measurement starts
                sel.register(c.conn.port, selectors.EVENT_READ, speed)
            t_end = time.monotonic() + PACING_S
            while time.monotonic() < t_end and not job.abort.is_set():
                for key, _ in sel.select(0.1):
                    c = clients[key.data]
                    while (m := c.conn.recv_match(blocking=False)) is not None:
                        if m.get_type() == "LOCAL_POSITION_NED":
                            samples[key.data].append((time.monotonic(), m.time_boot_ms))
        finally:
            for c in clients.values():
                c.close()
        for speed, tol in ((1, 0.02), (5, 0.05)):
            got = samples[speed]
            assert len(got) > 50, f"--speed {speed}: {len(got)} LOCAL_POSITION_NED"
            wall = np.array([w for w, _ in got])
            sim = np.array([t for _, t in got]) / 1e3
            span = wall[-1] - wall[0]
            assert span > 0.9 * PACING_S, f"--speed {speed}: measured over {span:.1f} s only"
            slope = np.polyfit(wall - wall[0], sim, 1)[0]
            ratio = (sim[-1] - sim[0]) / span
            for name, value in (("least squares", slope), ("end to end", ratio)):
                assert abs(value / speed - 1) <= tol, (
                    f"--speed {speed}: simulated time ran at {value:.3f}x the wall clock "
                    f"({name}) over {span:.1f} s; allowed {speed}x ±{tol:.0%}\n"
                    f"{servers[speed].output()}"
                )


def test_pacing(jobs):
    outcome(jobs, "pacing")


# ============================================================================ 8. bad input

BAD_INPUT = {  # case → (extra arguments, what the one line must name)
    "port taken": ((), "{port}"),
    "gcs nonsense": (("--gcs", "nonsense"), "--gcs"),
    "speed 0": (("--speed", "0"), "--speed"),
    "L=300": (("--set", "L=300"), "254"),
    "missing key": (("--signing-key", "{missing}"), "{missing}"),
}


@job("test_bad_input_one_line_exit_2")
def job_bad_input(job: Job) -> None:
    """Every bad command line at once."""
    job.root.mkdir(parents=True, exist_ok=True)
    base = allocate_block()
    fmt = {"port": str(base + 3), "missing": str(job.root / "no-such-key")}
    procs = {}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", base + 3))  # MAP 3's port of `paper L=8`
        try:
            for k, (name, (args, _)) in enumerate(BAD_INPUT.items()):
                argv = [
                    sys.executable, "-m", "cosim", "serve", "paper", "--set", "L=8",
                    "--set", "M=200", "--duration-s", "2",
                    "--vehicle-base-port", str(base + 10 * k), "--api-base-port", str(base + 60),
                    "--radio-base-port", str(base + 100 + 10 * k),
                    "--gcs", "none", "--out", str(job.root / str(k)), "--no-figures",
                    *[a.format(**fmt) for a in args],
                ]  # fmt: skip
                procs[name] = (argv, subprocess.Popen(
                    argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                    stdin=subprocess.DEVNULL,
                ))  # fmt: skip
            for name, (argv, p) in procs.items():
                try:
                    so, se = p.communicate(timeout=90)
                except subprocess.TimeoutExpired:
                    p.kill()
                    so, se = p.communicate()
                with job.part(name):
                    check_bad_input(name, argv, p.returncode, so.decode(), se.decode(), fmt)
        finally:
            for _, p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.wait()


def check_bad_input(case, argv, rc, stdout, stderr, fmt) -> None:
    needle = BAD_INPUT[case][1].format(**fmt)
    lines = [ln for ln in stderr.splitlines() if ln.strip() and "WARNING" not in ln]
    report = f"{' '.join(argv[2:])}\nexit {rc}\nstderr:\n{stderr}\nstdout:\n{stdout[-2000:]}"
    assert rc == 2, f"{case}: exit code {rc}, expected 2\n{report}"
    assert len(lines) == 1 and lines[0].startswith("cosim: error:"), (
        f"{case}: not one line\n{report}"
    )
    assert "Traceback" not in stderr, report
    assert needle in lines[0], f"{case}: the error does not name {needle!r}\n{report}"


@pytest.mark.parametrize("case", list(BAD_INPUT))
def test_bad_input_one_line_exit_2(jobs, case):
    outcome(jobs, "bad_input", case)
