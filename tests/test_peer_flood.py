"""A flood of source addresses on one vehicle port (real UDP on loopback, pymavlink frames)
cannot push out the sessions that were there first (peers heard over SESSION_S that
still talk): a full table of 8 makes room by forgetting the longest-silent peer that is
no session, so flood addresses churn among themselves and short-lived clients come and
go; with 8 sessions a newcomer is answered but not learned, and counted."""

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


def _as_sessions(edge: UdpEdge, clients) -> None:
    """Make these clients' peers sessions: first heard SESSION_S + 1 s ago."""
    for c in clients:
        edge.first_at[0][c.getsockname()] -= udp.SESSION_S + 1.0


def test_a_flood_does_not_evict_the_sessions_there_first(edge):
    first = _clients(3)
    flood = _clients(30)
    try:
        _send(edge, first)
        _as_sessions(edge, first)
        _send(edge, first)  # they still talk
        _send(edge, flood)
        learned = set(edge.learned[0])
        assert {c.getsockname() for c in first} <= learned
        assert len(learned) == MAX_PEERS
        assert flood[-1].getsockname() in learned  # the flood churned among itself
        assert edge.counters[0]["peers refused (table full)"] == 0
    finally:
        for c in first + flood:
            c.close()


def test_a_table_full_of_sessions_refuses_a_newcomer_and_keeps_answering(edge):
    sessions, late = _clients(MAX_PEERS), _clients(2)
    try:
        _send(edge, sessions)
        _as_sessions(edge, sessions)
        _send(edge, sessions)
        _send(edge, late)
        assert set(edge.learned[0]) == {c.getsockname() for c in sessions}
        assert edge.counters[0]["peers refused (table full)"] == 2
    finally:
        for c in sessions + late:
            c.close()


def test_short_lived_clients_one_after_another_are_all_served(edge):
    """A test suite's clients: each a new port, a few frames, gone — the 20th is learned."""
    for _ in range(20):
        (c,) = _clients(1)
        try:
            _send(edge, [c])
            assert c.getsockname() in edge.learned[0]
        finally:
            c.close()
    assert edge.counters[0]["peers refused (table full)"] == 0


def test_a_silent_session_makes_room(edge):
    sessions, late = _clients(MAX_PEERS), _clients(1)
    try:
        _send(edge, sessions)
        _as_sessions(edge, sessions)
        old = sessions[0].getsockname()
        edge.heard_at[0][old] -= udp.PEER_STALE_S + 1.0  # it stopped talking
        _send(edge, late)
        learned = set(edge.learned[0])
        assert late[0].getsockname() in learned and old not in learned
    finally:
        for c in sessions + late:
            c.close()
