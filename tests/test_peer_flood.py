"""A flood of source addresses on one vehicle port (real UDP on loopback, pymavlink frames)
cannot push out the clients that were there first and keep talking: a full table of 8
learned peers makes room only by forgetting one silent for PEER_STALE_S; a refused
newcomer is answered but not learned, and counted."""

from __future__ import annotations

import os
import socket
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav

from cosim.live import udp
from cosim.live.udp import MAX_PEERS, UdpEdge


def _heartbeat(sysid: int) -> bytes:
    link = mav.MAVLink(None, srcSystem=sysid, srcComponent=190)
    return mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(link)


@pytest.fixture
def edge():
    for base in range(34100, 36000, 37):  # a free pair of ports
        try:
            sysids = np.array([1], dtype=np.uint8)
            e = UdpEdge(sysids, "127.0.0.1", base, base + 1, None, None, None)
        except Exception:
            continue
        yield e
        e.close()
        return
    pytest.skip("no free UDP port pair")


def _clients(n: int) -> list[socket.socket]:
    out = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        out.append(s)
    return out


def _send(edge: UdpEdge, clients, sysid: int = 250) -> None:
    for c in clients:
        c.sendto(_heartbeat(sysid), ("127.0.0.1", edge.ports[0]))
    deadline = time.monotonic() + 2.0
    got = 0
    while got < len(clients) and time.monotonic() < deadline:
        got += len(edge.poll(0.05))


def test_a_flood_does_not_evict_the_first_peers(edge):
    first = _clients(3)
    flood = _clients(30)
    try:
        _send(edge, first)
        _send(edge, flood)
        learned = set(edge.learned[0])
        assert {c.getsockname() for c in first} <= learned
        assert len(learned) == MAX_PEERS
        assert edge.counters[0]["peers refused (table full)"] == 30 - (MAX_PEERS - 3)
    finally:
        for c in first + flood:
            c.close()


def test_a_silent_peer_makes_room_and_a_talking_one_stays(edge, monkeypatch):
    talking, silent = _clients(1), _clients(MAX_PEERS - 1)
    late = _clients(1)
    try:
        _send(edge, talking + silent)
        now = time.monotonic()
        for addr in edge.heard_at[0]:  # the silent ones last spoke long ago
            edge.heard_at[0][addr] = now - 2 * udp.PEER_STALE_S
        _send(edge, talking)  # it keeps talking
        _send(edge, late)
        learned = set(edge.learned[0])
        assert talking[0].getsockname() in learned and late[0].getsockname() in learned
        assert len(learned) == MAX_PEERS
        assert edge.counters[0]["peers refused (table full)"] == 0
    finally:
        for c in talking + silent + late:
            c.close()
