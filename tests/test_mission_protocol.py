"""The MAVLink mission protocol of a served vehicle over real sockets (docs/px4.md;
`cosim.vehicles.px4.mission_transfer`): uploads and downloads of a mission, a geofence and
rally points, in int and float messages, each refusing MISSION_ACK, the vehicle's retry of
a lost item and its giving up, MISSION_CLEAR_ALL and an upload of 0 items.

One `single` server for the module, at --speed SPEED: every duration the vehicle keeps
(the 0.25 s retry, the 5 s timeout) is simulated time, measured here as wall time × SPEED.
Each test talks to it through its own client (its own partner: system 255, its own port)
and leaves no transfer running.
"""

from __future__ import annotations

import time

import pytest

from cosim.vehicles.px4.mission_items import COMMANDS, NO_OP_COMMANDS, POSITIONAL_COMMANDS, check
from cosim.vehicles.px4.missions import CAPACITY, FENCE, MISSION, RALLY
from tests.serve_client import Client, mav, running

SPEED = 4.0  # simulated seconds per wall second
REPLY_S = 1.0  # wall time allowed for any reply
RETRY_S, TIMEOUT_S = 0.25, 5.0  # PX4's, simulated
ALL = mav.MAV_MISSION_TYPE_ALL
REQUESTS = ("MISSION_REQUEST_INT", "MISSION_REQUEST")
ACCEPTED = mav.MAV_MISSION_ACCEPTED


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running("single", tmp_path_factory.mktemp("missions"), speed=SPEED) as s:
        yield s


@pytest.fixture(scope="module")
def home(server) -> tuple[int, int]:
    """The vehicle's latitude and longitude [degE7], where the test plans lie."""
    with Client.speak_first(server.vehicle_port(0)) as c:
        c.send_heartbeat()
        gp = c.recv("GLOBAL_POSITION_INT", 3.0)
    assert gp is not None, "no GLOBAL_POSITION_INT"
    return gp.lat, gp.lon


@pytest.fixture
def client(server):
    """A new partner: a ground station (255, 190) speaking first from its own port."""
    with Client.speak_first(server.vehicle_port(0)) as c:
        c.send_heartbeat()
        assert c.recv("HEARTBEAT", 2.0) is not None, "no HEARTBEAT after speaking first"
        yield c


# ----------------------------------------------------------------------------- plans


def item_int(seq, frame, command, x=0, y=0, z=0.0, p=(0.0, 0.0, 0.0, 0.0), kind=MISSION):
    return mav.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, *p, x, y, z, kind)


def as_float(m):
    """The same item as a float MISSION_ITEM (frames 5 / 6 → 0 / 3, degrees)."""
    frame = {5: 0, 6: 3}.get(m.frame, m.frame)
    scale = 1e-7 if frame in (0, 3) else 1.0
    return mav.MAVLink_mission_item_message(
        1, 1, m.seq, frame, m.command, m.current, m.autocontinue,
        m.param1, m.param2, m.param3, m.param4, m.x * scale, m.y * scale, m.z, m.mission_type,
    )  # fmt: skip


def mission(home, n=5):
    """n mission items: takeoff, waypoints, a speed change, RTL."""
    lat, lon = home
    rel, msn = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_FRAME_MISSION
    items = [item_int(0, rel, mav.MAV_CMD_NAV_TAKEOFF, lat, lon, 10.0)]
    items += [
        item_int(k, rel, mav.MAV_CMD_NAV_WAYPOINT, lat + 1000 * k, lon - 700 * k, 10.0 + k,
                 p=(1.0, 2.0, 0.0, 90.0))
        for k in range(1, n - 2)
    ]  # fmt: skip
    items.append(item_int(n - 2, msn, mav.MAV_CMD_DO_CHANGE_SPEED, p=(1.0, 3.0, -1.0, 0.0)))
    items.append(item_int(n - 1, msn, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH))
    return items


def fence(home):
    """A square inclusion polygon of 4 vertices around home and an exclusion circle."""
    lat, lon = home
    g = mav.MAV_FRAME_GLOBAL  # as QGroundControl sends them: stored as GLOBAL_INT
    d = 20_000  # degE7: about 220 m
    corners = [(lat - d, lon - d), (lat - d, lon + d), (lat + d, lon + d), (lat + d, lon - d)]
    items = [
        item_int(k, g, mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, x, y,
                 p=(4.0, 0.0, 0.0, 0.0), kind=FENCE)
        for k, (x, y) in enumerate(corners)
    ]  # fmt: skip
    items.append(
        item_int(4, g, mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, lat + 9000, lon + 9000,
                 p=(20.0, 0.0, 0.0, 0.0), kind=FENCE)
    )  # fmt: skip
    return items


def rally(home):
    lat, lon = home
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    return [
        item_int(k, rel, mav.MAV_CMD_NAV_RALLY_POINT, lat + 3000 * k, lon + 2000, 15.0, kind=RALLY)
        for k in (0, 1)
    ]


FIELDS = ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3", "param4",
          "x", "y", "z", "mission_type")  # fmt: skip


def fields(m, frame=None) -> tuple:
    """An item's fields (with another frame, as the store converts it)."""
    out = dict((f, getattr(m, f)) for f in FIELDS)
    if frame is not None:
        out["frame"] = frame
    return tuple(out.values())


# ----------------------------------------------------------------------------- protocol


def count(c: Client, n: int, kind: int = MISSION) -> None:
    c.drain()
    c.send(mav.MAVLink_mission_count_message(1, 1, n, kind))


def ack_of(c: Client, kind: int | None = None, timeout_s: float = REPLY_S):
    return c.recv("MISSION_ACK", timeout_s, cond=lambda m: kind is None or m.mission_type == kind)


def upload(c: Client, items: list, kind: int = MISSION, send=None):
    """COUNT, then each requested item (`send(c, request)` if given, else the item as
    requested), until the MISSION_ACK; (ack, requests)."""
    count(c, len(items), kind)
    requests = []
    while True:
        m = c.recv(["MISSION_ACK", *REQUESTS], REPLY_S)
        assert m is not None, f"upload stalled after requests {[r.seq for r in requests]}"
        if m.get_type() == "MISSION_ACK":
            return m, requests
        requests.append(m)
        if send is not None:
            send(c, m)
        else:
            c.send(items[m.seq])


def download(c: Client, kind: int = MISSION, as_int: bool = True) -> list:
    """REQUEST_LIST, every item by MISSION_REQUEST_INT (or MISSION_REQUEST), ACK."""
    c.drain()
    c.send(mav.MAVLink_mission_request_list_message(1, 1, kind))
    mc = c.recv("MISSION_COUNT", REPLY_S)
    assert mc is not None and mc.mission_type == kind, f"MISSION_COUNT of type {kind}: {mc}"
    assert (mc.target_system, mc.target_component) == (255, 190), mc
    request = (
        mav.MAVLink_mission_request_int_message if as_int else mav.MAVLink_mission_request_message
    )
    answer = "MISSION_ITEM_INT" if as_int else "MISSION_ITEM"
    got = []
    for seq in range(mc.count):
        c.send(request(1, 1, seq, kind))
        m = c.recv(answer, REPLY_S, cond=lambda m, seq=seq: m.seq == seq)
        assert m is not None, f"no {answer} {seq} of type {kind}"
        got.append(m)
    c.send(mav.MAVLink_mission_ack_message(1, 1, ACCEPTED, kind))
    return got


def assert_ack(ack, result: int, kind: int, what: str) -> None:
    name = mav.enums["MAV_MISSION_RESULT"]
    assert ack is not None, f"{what}: no MISSION_ACK"
    assert (ack.type, ack.mission_type) == (result, kind), (
        f"{what}: MISSION_ACK {name[ack.type].name} type {ack.mission_type}, "
        f"expected {name[result].name} type {kind}"
    )


def assert_no_request(c: Client, what: str, window_s: float = 2 * RETRY_S) -> None:
    """No MISSION_REQUEST(_INT) within window_s (simulated): the upload is over."""
    got = c.capture(window_s / SPEED, list(REQUESTS))
    assert not got, f"{what}: still requested {[r.msg.seq for r in got]}"


# ----------------------------------------------------------------------------- uploads


def test_mission_upload_and_download_int(client, home):
    items = mission(home)
    ack, requests = upload(client, items)
    assert [(r.get_type(), r.seq, r.mission_type) for r in requests] == [
        ("MISSION_REQUEST_INT", k, MISSION) for k in range(5)
    ]
    assert all((r.target_system, r.target_component) == (255, 190) for r in requests)
    assert_ack(ack, ACCEPTED, MISSION, "5-item upload")
    got = download(client)
    assert [fields(m) for m in got] == [fields(m) for m in items]
    assert [m.current for m in got] == [1, 0, 0, 0, 0], "current: the mission's first item"


def test_float_upload_answered_with_mission_request(client, home):
    """A partner sending float MISSION_ITEMs is asked with MISSION_REQUEST from then on
    (the first request, before it spoke, is MISSION_REQUEST_INT); the items come back
    as MISSION_ITEM in their float frames, and as MISSION_ITEM_INT in the int ones."""
    items = mission(home, 4)
    floats = [as_float(m) for m in items]
    ack, requests = upload(client, floats)
    assert_ack(ack, ACCEPTED, MISSION, "float upload")
    kinds = [r.get_type() for r in requests]
    assert kinds == ["MISSION_REQUEST_INT"] + ["MISSION_REQUEST"] * 3, kinds
    ack, requests = upload(client, floats)
    assert_ack(ack, ACCEPTED, MISSION, "second float upload")
    assert [r.get_type() for r in requests] == ["MISSION_REQUEST"] * 4, "float mode kept"
    got = download(client, as_int=False)
    assert [m.frame for m in got] == [m.frame for m in floats]
    for m, sent in zip(got, floats, strict=True):
        assert (m.command, m.param1, m.param2, m.z) == (
            sent.command,
            sent.param1,
            sent.param2,
            sent.z,
        )
        assert m.x == pytest.approx(sent.x, abs=1e-5) and m.y == pytest.approx(sent.y, abs=1e-5)
    got_int = download(client)
    assert [m.frame for m in got_int] == [m.frame for m in items], "stored in the int frames"
    for m, sent in zip(got_int, items, strict=True):
        assert abs(m.x - sent.x) <= 50 and abs(m.y - sent.y) <= 50, (m, sent)  # float32 degrees


def test_fence_upload_and_download(client, home):
    items = fence(home)
    ack, requests = upload(client, items, FENCE)
    assert_ack(ack, ACCEPTED, FENCE, "fence upload")
    assert [(r.seq, r.mission_type) for r in requests] == [(k, FENCE) for k in range(5)]
    got = download(client, FENCE)
    assert [fields(m) for m in got] == [fields(m, mav.MAV_FRAME_GLOBAL_INT) for m in items]
    assert all(m.current == 0 for m in got)


def test_rally_upload_and_download(client, home):
    items = rally(home)
    ack, _ = upload(client, items, RALLY)
    assert_ack(ack, ACCEPTED, RALLY, "rally upload")
    assert [fields(m) for m in download(client, RALLY)] == [fields(m) for m in items]


# ----------------------------------------------------------------------------- refusals


def test_count_too_large_no_space(client):
    count(client, CAPACITY[MISSION] + 1)
    assert_ack(ack_of(client), mav.MAV_MISSION_NO_SPACE, MISSION, "COUNT over capacity")
    assert_no_request(client, "after NO_SPACE")


def test_unknown_mission_type_invalid(client):
    count(client, 2, kind=7)
    assert_ack(ack_of(client), mav.MAV_MISSION_INVALID, 7, "COUNT of mission_type 7")


@pytest.mark.parametrize(
    ("frame", "command", "result"),
    [
        (mav.MAV_FRAME_LOCAL_NED, mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_MISSION_UNSUPPORTED_FRAME),
        (mav.MAV_FRAME_MISSION, mav.MAV_CMD_DO_SET_SERVO, mav.MAV_MISSION_UNSUPPORTED),
        (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_RALLY_POINT, mav.MAV_MISSION_ERROR),
    ],
    ids=["local-frame", "do-set-servo", "rally-point-in-mission"],
)
def test_refused_item_ends_upload(client, home, frame, command, result):
    items = mission(home, 3)
    bad = item_int(1, frame, command, *home, 10.0)
    ack, requests = upload(client, [items[0], bad, items[2]])
    assert [r.seq for r in requests] == [0, 1]
    assert_ack(ack, result, MISSION, f"item 1 frame {frame} command {command}")
    assert_no_request(client, "after a refused item")
    client.send(items[2])  # no transfer now
    assert_ack(ack_of(client), mav.MAV_MISSION_ERROR, MISSION, "an item without a transfer")


def test_fence_polygon_of_two_vertices_error(client, home):
    items = fence(home)[:2]
    items = [
        item_int(k, m.frame, m.command, m.x, m.y, p=(2.0, 0, 0, 0), kind=FENCE)
        for k, m in enumerate(items)
    ]
    ack, _ = upload(client, items, FENCE)
    assert_ack(ack, mav.MAV_MISSION_ERROR, FENCE, "a polygon vertex of a 2-vertex polygon")


def test_second_partner_denied_while_busy(client, server, home):
    items = mission(home, 3)
    count(client, 3)
    assert client.recv("MISSION_REQUEST_INT", REPLY_S, cond=lambda m: m.seq == 0) is not None
    with Client.speak_first(server.vehicle_port(0), source_system=250) as other:
        count(other, 2)
        assert_ack(ack_of(other), mav.MAV_MISSION_DENIED, MISSION, "a second partner's COUNT")
        other.send(mav.MAVLink_mission_clear_all_message(1, 1, ALL))
        assert_ack(ack_of(other), mav.MAV_MISSION_DENIED, ALL, "a second partner's CLEAR_ALL")
    client.send(items[0])  # the first partner's upload goes on
    for seq in (1, 2):
        r = client.recv("MISSION_REQUEST_INT", REPLY_S, cond=lambda m, seq=seq: m.seq == seq)
        assert r is not None, f"no request {seq} after the second partner"
        client.send(items[seq])
    assert_ack(ack_of(client), ACCEPTED, MISSION, "the first partner's upload")


def test_out_of_order_item_invalid_sequence(client, home):
    items = mission(home, 3)
    count(client, 3)
    assert client.recv("MISSION_REQUEST_INT", REPLY_S, cond=lambda m: m.seq == 0) is not None
    client.send(items[2])
    assert_ack(ack_of(client), mav.MAV_MISSION_INVALID_SEQUENCE, MISSION, "item 2 for item 0")
    r = client.recv("MISSION_REQUEST_INT", REPLY_S)
    assert r is not None and r.seq == 0, f"item 0 asked again: {r}"
    client.drain()
    ack, _ = upload(client, items)
    assert_ack(ack, ACCEPTED, MISSION, "the upload after the refusal")


def test_download_request_past_the_end_invalid_sequence(client, home):
    items = rally(home)
    assert_ack(upload(client, items, RALLY)[0], ACCEPTED, RALLY, "rally upload")
    client.send(mav.MAVLink_mission_request_list_message(1, 1, RALLY))
    mc = client.recv("MISSION_COUNT", REPLY_S)
    assert mc is not None and mc.count == 2, mc
    client.send(mav.MAVLink_mission_request_int_message(1, 1, 2, RALLY))
    assert_ack(ack_of(client), mav.MAV_MISSION_INVALID_SEQUENCE, RALLY, "request of item 2 of 2")
    # outside a download: an item that exists is read, one past the end refused
    client.send(mav.MAVLink_mission_request_int_message(1, 1, 1, RALLY))
    m = client.recv("MISSION_ITEM_INT", REPLY_S)
    assert m is not None and fields(m) == fields(items[1]), f"single-item read: {m}"
    client.send(mav.MAVLink_mission_request_int_message(1, 1, 2, RALLY))
    assert_ack(ack_of(client), mav.MAV_MISSION_INVALID_SEQUENCE, RALLY, "item 2 of 2, no download")


def test_last_item_again_reacked(client, home):
    """The last item repeated after the upload (its ACK lost) is ACKed ACCEPTED again."""
    items = rally(home)
    assert_ack(upload(client, items, RALLY)[0], ACCEPTED, RALLY, "rally upload")
    client.send(items[1])
    assert_ack(ack_of(client), ACCEPTED, RALLY, "the last item again")
    client.send(items[0])
    assert_ack(ack_of(client), mav.MAV_MISSION_ERROR, RALLY, "an older item after the upload")


# ----------------------------------------------------------------------------- time


def test_lost_item_re_requested_after_250_ms(client, home):
    items = mission(home, 4)
    seen: list[tuple[float, int]] = []
    ignored = []

    def send(c, r):
        seen.append((time.monotonic(), r.seq))
        if r.seq == 2 and not ignored:
            ignored.append(r)  # lost: the vehicle must ask again
            return
        c.send(items[r.seq])

    ack, _ = upload(client, items, send=send)
    assert_ack(ack, ACCEPTED, MISSION, "upload with a lost item")
    assert [seq for _, seq in seen] == [0, 1, 2, 2, 3], seen
    gap_s = (seen[3][0] - seen[2][0]) * SPEED
    assert 0.8 * RETRY_S <= gap_s <= 1.6 * RETRY_S, f"item 2 asked again after {gap_s:.3f} s"


def test_item_repeated_across_a_retry_ignored(client, home):
    """A client answering both the request and its retry (the item crossed the retry)
    sends the item twice: the repeat is ignored, without a refusing ACK (which would end
    a MAVSDK or QGroundControl upload)."""
    items = mission(home, 4)
    held = []

    def send(c, r):
        if r.seq == 2 and not held:
            held.append(r)  # answered late, after the retry
            return
        c.send(items[r.seq])
        if r.seq == 2:
            c.send(items[2])

    ack, requests = upload(client, items, send=send)
    assert_ack(ack, ACCEPTED, MISSION, "upload with an item sent twice")
    assert [r.seq for r in requests] == [0, 1, 2, 2, 3]


def test_upload_given_up_after_5_s(client, home):
    items = mission(home, 3)
    before = [fields(m) for m in download(client)]
    count(client, 3)
    assert client.recv("MISSION_REQUEST_INT", REPLY_S, cond=lambda m: m.seq == 0) is not None
    client.send(items[0])
    t0 = time.monotonic()
    got = client.capture(
        1.4 * TIMEOUT_S / SPEED, ["MISSION_REQUEST_INT", "MISSION_ACK", "STATUSTEXT"]
    )
    texts = [
        r for r in got if r.msg.get_type() == "STATUSTEXT" and r.msg.text == "Operation timeout"
    ]
    acks = [r for r in got if r.msg.get_type() == "MISSION_ACK"]
    repeats = [r for r in got if r.msg.get_type() == "MISSION_REQUEST_INT"]
    assert texts and texts[0].msg.severity == mav.MAV_SEVERITY_CRITICAL, "no 'Operation timeout'"
    assert len(acks) == 1, f"MISSION_ACKs: {[a.msg for a in acks]}"
    assert_ack(acks[0].msg, mav.MAV_MISSION_OPERATION_CANCELLED, MISSION, "giving up")
    given_up_s = (acks[0].t - t0) * SPEED
    assert 0.9 * TIMEOUT_S <= given_up_s <= 1.2 * TIMEOUT_S, f"gave up after {given_up_s:.2f} s"
    assert all(r.msg.seq == 1 for r in repeats), "item 1 asked again"
    assert TIMEOUT_S / RETRY_S - 4 <= len(repeats) <= TIMEOUT_S / RETRY_S + 1, len(repeats)
    assert [fields(m) for m in download(client)] == before, "the stored mission unchanged"


# ----------------------------------------------------------------------------- clearing


def test_clear_all(client, home):
    assert_ack(upload(client, mission(home))[0], ACCEPTED, MISSION, "mission upload")
    assert_ack(upload(client, rally(home), RALLY)[0], ACCEPTED, RALLY, "rally upload")
    client.drain()
    client.send(mav.MAVLink_mission_clear_all_message(1, 1, RALLY))
    assert_ack(ack_of(client), ACCEPTED, RALLY, "CLEAR_ALL rally")
    assert download(client, RALLY) == [] and len(download(client)) == 5
    client.send(mav.MAVLink_mission_clear_all_message(1, 1, ALL))
    assert_ack(ack_of(client), ACCEPTED, ALL, "CLEAR_ALL of every type")
    assert all(download(client, kind) == [] for kind in (MISSION, FENCE, RALLY))


def test_count_zero_clears(client, home):
    assert_ack(upload(client, fence(home), FENCE)[0], ACCEPTED, FENCE, "fence upload")
    count(client, 0, FENCE)
    assert_ack(ack_of(client), ACCEPTED, FENCE, "COUNT 0")
    assert_no_request(client, "after COUNT 0")
    assert download(client, FENCE) == []


# ----------------------------------------------------------------------------- tables


def test_every_listed_command_accepted_in_its_frame_only():
    """No socket: each type's commands pass `check` in their frame class (global for
    positional ones, MISSION for the others) and fail in the other one; a float item in
    an int frame, and RTL in a global frame, are refused as PX4 refuses them."""
    g, msn = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_FRAME_MISSION
    for kind, commands in COMMANDS.items():
        for cmd in commands:
            right, wrong = (g, msn) if cmd in POSITIONAL_COMMANDS else (msn, g)
            m = item_int(0, right, cmd, 473_977_420, 85_455_940, 10.0, p=(4.0, 0, 0, 0), kind=kind)
            assert check(m, kind) == ACCEPTED, (kind, cmd)
            m = item_int(0, wrong, cmd, kind=kind)
            assert check(m, kind) == mav.MAV_MISSION_UNSUPPORTED, (kind, cmd, "wrong frame")
    assert mav.MAV_CMD_NAV_DELAY in COMMANDS[MISSION]  # MAVSDK's loiter_time_s
    assert NO_OP_COMMANDS.issubset(COMMANDS[MISSION])
    rtl = item_int(0, g, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert check(rtl, MISSION) == mav.MAV_MISSION_UNSUPPORTED
    wp = as_float(item_int(0, g, mav.MAV_CMD_NAV_WAYPOINT, 473_977_420, 85_455_940, 10.0))
    assert check(wp, MISSION) == ACCEPTED
    wp.frame = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert check(wp, MISSION) == mav.MAV_MISSION_UNSUPPORTED_FRAME
    wp.frame, wp.x = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, float("nan")
    assert check(wp, MISSION) == mav.MAV_MISSION_INVALID_PARAM5_X
