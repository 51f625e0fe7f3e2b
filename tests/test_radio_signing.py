"""Radio ports with a signing key (real UDP on loopback, pymavlink signing as the oracle):
an outside companion's unsigned or badly signed frames are refused and counted, signed
ones go on the air without their signature, and what comes out of a port is signed so
that pymavlink, holding the key, accepts it."""

from __future__ import annotations

import os
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav

from cosim.live.radio_ports import RadioPorts
from cosim.mavlink.signing import Signer, Verifier

KEY = bytes(range(32))


def _beacon(link: mav.MAVLink) -> bytes:
    data = [1.0, 2.0, 0.0, 0.0, 3.0] + [0.0] * 53
    return mav.MAVLink_debug_float_array_message(1000, b"BEACON", 0, data).pack(link)


def _link(key: bytes | None) -> mav.MAVLink:
    link = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    if key is not None:
        link.signing.secret_key = key
        link.signing.link_id = 3
        link.signing.timestamp = int(time.time() * 1e5)
        link.signing.sign_outgoing = True
    return link


@pytest.fixture
def ports():
    for base in range(36100, 38000, 41):
        try:
            signer = Signer(KEY, link_id=1)
            p = RadioPorts(1, "127.0.0.1", base, signer, Verifier(KEY, signer=signer))
        except Exception:
            continue
        yield p
        p.close()
        return
    pytest.skip("no free UDP port")


def _poll(ports: RadioPorts) -> list[bytes]:
    deadline, got = time.monotonic() + 1.0, []
    while time.monotonic() < deadline and not got:
        got = [f for _i, _t, frames in ports.poll() for f in frames]
        time.sleep(0.01)
    return got


def test_unsigned_and_badly_signed_frames_are_refused(ports):
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        client.sendto(_beacon(_link(None)), ("127.0.0.1", ports.ports[0]))
        client.sendto(_beacon(_link(bytes(32))), ("127.0.0.1", ports.ports[0]))  # other key
        assert _poll(ports) == []
        c = ports.counters[0]
        assert c["dropped: unsigned"] == 1 and c["dropped: bad signature"] == 1
        assert not ports.listening[0]  # nobody was learned as its companion
    finally:
        client.close()


def test_a_signed_frame_goes_on_the_air_unsigned_and_what_comes_out_is_signed(ports):
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.settimeout(1.0)
    try:
        signed = _beacon(_link(KEY))
        client.sendto(signed, ("127.0.0.1", ports.ports[0]))
        (frame,) = _poll(ports)
        assert frame[2] & 0x01 == 0 and len(frame) == len(signed) - 13  # unsigned on the air
        assert ports.listening[0]
        ports.send(0, [frame])  # e.g. a delivered beacon, out of the port again
        out, _ = client.recvfrom(600)
        assert out[2] & 0x01  # signed
        receiver = mav.MAVLink(None)
        receiver.signing.secret_key = KEY
        receiver.signing.timestamp = 0
        msg = receiver.parse_char(out)
        assert msg is not None and msg.get_type() == "DEBUG_FLOAT_ARRAY" and msg.name == "BEACON"
    finally:
        client.close()
