"""`cosim serve`'s radio ports (issue 13) on real loopback sockets, pymavlink the oracle.

Unit part: `cosim.mavlink.anyframe` (the radio's check of frames of any message) against
pymavlink. Socket part: one `cosim serve paper --companion external` subprocess with
L = 4 and a 0.2 s radio latency, its vehicles flown by this test (as clients of their
vehicle ports) to known spots — MAP 0 at the origin, MAP 1 at d1 (bump PDR ≈ 0.8), MAP 2
at d2 (≈ 0.3), MAP 3 out of reach — then 2000 frames sent into MAP 0's radio port at
100 Hz and garbage after them. What came out of each radio port is checked against the
medium's own link counters (summary.json), the SPEC's delivery probability (a binomial
99 % interval), and the configured latency + airtime (kernel receive timestamps at both
ends, --speed 1), and the garbage against the per-port drop counters.
"""

from __future__ import annotations

import math
import os
import random
import selectors
import socket
import struct
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v10 import common as mav1
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.anyframe import AnyFrameCodec, frame_reasons, split_datagram
from cosim.mavlink.codec import FrameBatch
from tests.serve_client import Client, Server, Streamer

SO_TIMESTAMPNS = 35  # Linux; SCM_TIMESTAMPNS has the same value
N_PROBES = 2000
PROBE_HZ = 100.0
LATENCY_S = 0.2
BITRATE_BPS = 1.0e6  # the default: airtime = 8 × frame length / bitrate
R_M, EPS, GAMMA = 24.0, 0.1, 0.2  # the paper's r, ε, γ (method.md §8)
SPOTS = {0: (0.0, 0.0), 1: (11.93, 0.0), 2: (0.0, 17.71), 3: (-45.0, 0.0)}  # N, E [m]


def sigma(x: float) -> float:
    return (math.sqrt(1.0 + EPS * x * x) - 1.0) / EPS


def bump_pdr(d_m: float) -> float:
    """method.md §2/§11: PDR_ij = a_ij = α_{γ,1}(‖q_i − q_j‖_σ / ‖r‖_σ)."""
    z = sigma(d_m) / sigma(R_M)
    if z < GAMMA:
        return 1.0
    return 0.5 * (1.0 + math.cos(math.pi * (z - GAMMA) / (1.0 - GAMMA))) if z < 1.0 else 0.0


# ============================================================================ unit


def _frames() -> list[bytes]:
    p = mav.MAVLink(None, srcSystem=7, srcComponent=191)
    msgs = [
        mav.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3),
        mav.MAVLink_statustext_message(6, b"hello radio", 0, 0),
        mav.MAVLink_debug_float_array_message(12, b"BEACON", 6, [1.5] * 5 + [0.0] * 53),
        mav.MAVLink_set_position_target_local_ned_message(1, 2, 1, 1, 0xC00, *[0.5] * 11),
    ]
    return [bytes(m.pack(p)) for m in msgs]


def test_any_frame_codec_accepts_what_pymavlink_accepts():
    frames = _frames()
    signer = mav.MAVLink(None, srcSystem=9, srcComponent=1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signer.signing.link_id, signer.signing.timestamp = 1, 1
    signed = bytes(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(signer))
    assert signed[2] & 1 and len(signed) == 12 + signed[1] + 13
    good = [*frames, signed]
    bad_crc = bytearray(frames[1])
    bad_crc[-1] ^= 0x55
    unknown = bytes([0xFD, 2, 0, 0, 0, 1, 1, 0xF0, 0xF0, 0xF0, 1, 2, 0x12, 0x34])
    v1 = bytes(mav1.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav1.MAVLink(None, 1, 1)))
    cut = frames[2][:-3]
    long_ = frames[0] + b"\0"
    flags = bytearray(frames[0])
    flags[2] = 2
    batch = FrameBatch.from_frames([*good, bytes(bad_crc), unknown, v1, cut, long_, bytes(flags)])
    parsed = AnyFrameCodec().parse(batch)
    assert parsed.valid.tolist() == [True] * len(good) + [False] * 6
    reasons = frame_reasons(batch, parsed.valid).tolist()
    assert reasons[len(good) :] == [
        "bad_crc", "unknown_msgid", "bad_magic", "truncated", "bad_length", "bad_flags",
    ]  # fmt: skip
    for k, f in enumerate(good):  # pymavlink agrees, and the bytes are kept as sent
        assert parsed.frame_bytes(k) == f
        assert mav.MAVLink(None).parse_buffer(f)[0].get_type() != "BAD_DATA"
    assert parsed.msgid[:4].tolist() == [0, 253, 350, 84]


def test_split_datagram_cuts_frames_and_reports_the_rest():
    frames = _frames()
    assert split_datagram(b"".join(frames)) == (frames, 0)
    assert split_datagram(b"".join(frames) + b"\xfd\x05") == (frames, 2)
    assert split_datagram(b"garbage") == ([], 7)
    assert split_datagram(frames[0][:-1]) == ([], len(frames[0]) - 1)


# ============================================================================ sockets


def _stamped_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    return s


def _recv_all(sock: socket.socket, offset_s: float) -> list[tuple[float, bytes]]:
    """Every datagram queued, with its kernel arrival time on the monotonic clock."""
    out = []
    while True:
        try:
            data, anc, _flags, _addr = sock.recvmsg(4096, 64)
        except BlockingIOError:
            return out
        t = time.monotonic()
        for level, kind, payload in anc:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                sec, nsec = struct.unpack("@ll", payload[:16])
                t = sec + nsec * 1e-9 - offset_s
        out.append((t, data))


@pytest.fixture(scope="module")
def probed(tmp_path_factory):
    """The served swarm, its vehicles at SPOTS, 2000 probes and then garbage into MAP 0's
    radio port; what every port received, when, and the server's summary."""
    server = Server(
        "paper", tmp_path_factory.mktemp("radio-ports"), duration_s=60.0, speed=1.0,
        sets=("L=4", "M=200", "k=1", f"latency_s={LATENCY_S}", "init_vel_box_mps=[0.0, 0.0]",
              "init_pos_box_m=[-30.0, 30.0]"),
        extra=("--companion", "external"),
    )  # fmt: skip
    streams = []
    socks = {i: _stamped_socket() for i in SPOTS}
    try:
        server.wait_ready()
        for i, (n, e) in SPOTS.items():  # this test flies the vehicles (a client each)
            c = Client.speak_first(server.vehicle_port(i))
            streams.append(Streamer(c, i + 1, pos=(n, e, -20.0)).start())
        packers = {i: mav.MAVLink(None, srcSystem=i + 1, srcComponent=191) for i in SPOTS}
        for i, s in socks.items():  # speak first: each radio port learns its "companion"
            hb = mav.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(packers[i])
            s.sendto(hb, ("127.0.0.1", server.radio_port(i)))
        positions = _wait_at_spots(server)
        sel = selectors.DefaultSelector()
        for i, s in socks.items():
            sel.register(s, selectors.EVENT_READ, i)
        got: dict[int, list[tuple[float, bytes]]] = {i: [] for i in SPOTS}
        sent: dict[int, float] = {}
        offset = time.time() - time.monotonic()
        period = 1.0 / PROBE_HZ
        t_next = time.monotonic()
        for k in range(N_PROBES):
            frame = mav.MAVLink_statustext_message(6, f"P{k}".encode(), 0, 0).pack(packers[0])
            sent[k] = time.monotonic()
            socks[0].sendto(frame, ("127.0.0.1", server.radio_port(0)))
            t_next += period
            while (left := t_next - time.monotonic()) > 0:
                for key, _ in sel.select(left):
                    got[key.data] += _recv_all(key.fileobj, offset)
        garbage = _send_garbage(socks[0], server.radio_port(0), packers[0])
        t_end = time.monotonic() + 1.5
        while (left := t_end - time.monotonic()) > 0:
            for key, _ in sel.select(left):
                got[key.data] += _recv_all(key.fileobj, offset)
    finally:
        for st in streams:
            st.stop()
            st.client.close()
        for s in socks.values():
            s.close()
        rc = server.stop()
    assert rc in (0, 130), f"cosim serve exit {rc}\n{server.output()}"
    return {"got": got, "sent": sent, "positions": positions, "garbage": garbage,
            "summary": server.summary(), "server": server}  # fmt: skip


def _wait_at_spots(server: Server, timeout_s: float = 30.0) -> dict[int, np.ndarray]:
    """Each vehicle's position once all are within 0.2 m of their spot and slow."""
    listeners = {i: Client.listen(server.api_port(i)) for i in SPOTS}
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            at = {}
            for i, c in listeners.items():
                lp = c.last("LOCAL_POSITION_NED", 1.0)
                if lp is not None:
                    at[i] = (np.array([lp.x, lp.y]), math.hypot(lp.vx, lp.vy))
            if len(at) == len(SPOTS) and all(
                np.linalg.norm(at[i][0] - SPOTS[i]) < 0.2 and at[i][1] < 0.05 for i in SPOTS
            ):
                return {i: at[i][0] for i in SPOTS}
        raise AssertionError(f"vehicles not at their spots after {timeout_s} s: {at}")
    finally:
        for c in listeners.values():
            c.close()


def _send_garbage(sock: socket.socket, port: int, packer) -> dict[str, int]:
    """Bad datagrams of each kind into a radio port; how many of each were sent."""
    rnd = random.Random(13)
    good = bytes(mav.MAVLink_statustext_message(6, b"G", 0, 0).pack(packer))
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 0xFF
    kinds = {
        "random bytes": [bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 60)))
                         for _ in range(50)],
        "cut frame": [good[: rnd.randrange(1, len(good))] for _ in range(50)],
        "bad crc": [bytes(bad_crc)] * 50,
        "unknown id": [bytes([0xFD, 2, 0, 0, 0, 1, 191, 0xF0, 0xF0, 0xF0, 1, 2, 0x12, 0x34])] * 50,
        "oversize": [good * 200] * 5,
    }  # fmt: skip
    kinds["random bytes"] = [d for d in kinds["random bytes"] if d[0] != 0xFD]
    for datagrams in kinds.values():
        for d in datagrams:
            sock.sendto(d, ("127.0.0.1", port))
            time.sleep(0.001)
    return {k: len(v) for k, v in kinds.items()}


def _probes(received: list[tuple[float, bytes]]) -> list[tuple[int, float]]:
    """(k, arrival) of the probe frames P<k> among a port's datagrams."""
    out = []
    for t, data in received:
        for m in mav.MAVLink(None).parse_buffer(data) or []:
            if m.get_type() == "STATUSTEXT" and m.text.startswith("P"):
                out.append((int(m.text[1:]), t))
    return out


def _from_map0(received: list[tuple[float, bytes]]) -> int:
    """Frames of system 1, component 191 (what this test put on the air as MAP 0)."""
    n = 0
    for _, data in received:
        for m in mav.MAVLink(None).parse_buffer(data) or []:
            n += m.get_srcSystem() == 1 and m.get_srcComponent() == 191
    return n


def _links(summary: dict) -> dict[tuple[int, int], dict[str, int]]:
    rp = summary["stats"]["radio_ports"]
    names = rp["link_fields"]
    return {(r[0], r[1]): dict(zip(names[2:], r[2:], strict=True)) for r in rp["links"]}


def test_frames_come_out_of_exactly_the_ports_the_medium_says(probed):
    links = _links(probed["summary"])
    for j in (1, 2, 3):
        delivered = links.get((0, j), {}).get("delivered", 0)
        heard = _from_map0(probed["got"][j])
        assert heard == delivered, (
            f"port {j}: {heard} frames of MAP 0 came out, the medium delivered {delivered} "
            f"(links {links.get((0, j))})"
        )
    assert links.get((0, 3), {}).get("sent", 0) == 0, "MAP 3 is out of reach: no link"
    assert not _probes(probed["got"][3]), "a probe came out of MAP 3's port (out of reach)"
    assert not _probes(probed["got"][0]), "a probe came back out of its sender's port"


@pytest.mark.parametrize("j", [1, 2])
def test_delivery_ratio_matches_the_bump_model(probed, j):
    """Binomial 99 % interval around the SPEC's PDR at the measured distance."""
    pos = probed["positions"]
    d = float(np.linalg.norm(pos[j] - pos[0]))
    p = bump_pdr(d)
    n_got = len({k for k, _ in _probes(probed["got"][j])})
    half = 2.576 * math.sqrt(p * (1 - p) / N_PROBES)
    assert abs(n_got / N_PROBES - p) <= half, (
        f"MAP {j} at {d:.2f} m: {n_got} of {N_PROBES} delivered ({n_got / N_PROBES:.3f}); "
        f"the bump model says {p:.3f} ± {half:.3f} (99 %)"
    )
    assert 0.2 < p < 0.9, f"the spot of MAP {j} ({d:.2f} m) does not test loss: p = {p:.3f}"


def test_latency_is_the_configured_one(probed):
    """Kernel timestamps at both ends at --speed 1: latency + airtime of the frame. The
    bulk within ±2 ms, none early (a frame out before its time would be a bug, not noise);
    a loaded machine may hold the serve loop, so late ones are bounded more loosely."""
    lat_ms = []
    for j in (1, 2):
        for k, t in _probes(probed["got"][j]):
            frame_len = 10 + 1 + len(f"P{k}") + 2  # header, severity, text, CRC (zeros cut)
            expected = LATENCY_S + 8 * frame_len / BITRATE_BPS
            lat_ms.append((t - probed["sent"][k] - expected) * 1e3)
    err = np.array(lat_ms)
    assert len(err) > 500, f"only {len(err)} probes received"
    median, within = float(np.median(err)), float(np.mean(np.abs(err) <= 2.0))
    assert abs(median) <= 2.0, f"median latency error {median:.2f} ms"
    assert within >= 0.75, (
        f"only {within:.0%} of the probes within ±2 ms of the configured latency; "
        f"percentiles 5/50/95/99: {np.percentile(err, [5, 50, 95, 99]).round(2)} ms"
    )
    assert err.min() >= -2.0, f"a probe came out {-err.min():.2f} ms early"
    assert np.percentile(err, 99) <= 60.0, f"99th percentile {np.percentile(err, 99):.1f} ms late"


def test_garbage_is_dropped_and_counted(probed):
    counters = probed["summary"]["stats"]["radio_ports"]["per_map"]["0"]
    g = probed["garbage"]
    assert counters.get("dropped: oversize datagram", 0) == g["oversize"], counters
    assert counters.get("dropped: bad_crc", 0) == g["bad crc"], counters
    assert counters.get("dropped: unknown_msgid", 0) == g["unknown id"], counters
    assert counters.get("dropped: not whole MAVLink 2 frames", 0) == (
        g["random bytes"] + g["cut frame"]
    ), counters
    assert counters["frames in"] == N_PROBES + 1, counters  # the probes and the hello
    heard = sum(
        m.get_type() == "STATUSTEXT" and m.text == "G"
        for j in (1, 2, 3)
        for _, data in probed["got"][j]
        for m in mav.MAVLink(None).parse_buffer(data) or []
    )
    assert heard == 0, f"{heard} damaged frames came out of a radio port"


def test_frame_bytes_gives_back_the_beacons_as_packed():
    """Built-in beacons leave the radio ports as the bytes their sender packed: rebuilt
    from the medium's parsed rows (frames of several truncated lengths in one batch)."""
    import numpy as np

    from cosim.core.params import Params
    from cosim.live.radio_ports import frame_bytes
    from cosim.mavlink.messages import DEBUG_ARRAY
    from cosim.sim.controller import ControllerBank

    bank = ControllerBank(Params(L=6), 6)
    bank.own_q[:] = np.arange(6) * (1.5 - 2j)
    bank.own_users[:] = [0, 3, 0, 0, 7, 1]  # zero counts: shorter frames
    bank.own_p[2] = 0.0
    batch = bank.beacons(np.arange(6), 123_456)
    assert len(set(map(len, batch.frames()))) > 1
    assert frame_bytes(DEBUG_ARRAY.parse(batch), DEBUG_ARRAY) == batch.frames()
