"""The UDP edge of the served vehicles: one socket per vehicle, PX4-SITL topology.

Vehicle i binds `vehicle_base_port + i`, pushes to the client port `api_base_port + i`
(where MAVSDK and PX4's offboard examples listen) and to the GCS address, and answers
any peer that speaks to it first (learned from incoming datagrams, answered from the
socket it spoke to). Incoming datagrams are decoded with pymavlink (MAVLink 2 and 1,
robust to garbage); with a signing key, frames that are unsigned, wrongly signed or
replayed are dropped and counted. Every drop is counted per vehicle; work per poll is
bounded, so a flood cannot stall the simulation clock.
"""

from __future__ import annotations

import contextlib
import logging
import selectors
import socket
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.codec import FrameBatch

log = logging.getLogger(__name__)

MAX_DATAGRAM = 2048  # bytes; a MAVLink 2 frame is at most 280
MAX_PER_POLL = 256  # datagrams read per socket per poll
MAX_PEERS = 8  # learned peers kept per vehicle
#: a session: a peer heard over at least SESSION_S that still talks (heard within
#: PEER_STALE_S; a ground station's heartbeat is 1 Hz). A full table makes room by
#: forgetting the longest-silent peer that is no session, so a flood of new source
#: addresses churns among themselves and short-lived clients but cannot push out a
#: session; with 8 sessions a newcomer is answered, not learned (`UdpEdge._peer_of`)
SESSION_S = 2.0
PEER_STALE_S = 3.0


class EdgeError(OSError):
    """A socket that cannot be opened (e.g. a port already taken); one line for the user."""


def open_udp(selector, bind: str, port: int, key: int, what: str, hint: str = "") -> socket.socket:
    """A non-blocking UDP socket bound to (bind, port), registered with `selector` under
    `key`; an `EdgeError` naming `what` (and `hint`) if it cannot be bound."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((bind, port))
    except OSError as exc:
        sock.close()
        reason = "already in use" if exc.errno == 98 else (exc.strerror or str(exc))
        raise EdgeError(f"{what} {bind}:{port} cannot be bound: {reason}{hint}") from None
    sock.setblocking(False)
    selector.register(sock, selectors.EVENT_READ, key)
    return sock


def open_all(selector, ports: list[int], open_one) -> list[socket.socket]:
    """Every port opened by open_one(port, index); if one fails, those already open are
    closed before the error goes on."""
    sockets: list[socket.socket] = []
    try:
        for i, port in enumerate(ports):
            sockets.append(open_one(port, i))
    except BaseException:
        close_udp(selector, sockets)
        raise
    return sockets


def close_udp(selector, sockets: list[socket.socket]) -> None:
    """Unregister and close `sockets` (emptied: safe to call twice)."""
    for sock in sockets:
        with contextlib.suppress(KeyError, ValueError):
            selector.unregister(sock)
        sock.close()
    sockets.clear()


@dataclass(frozen=True)
class Peer:
    """A destination of one vehicle's frames: address and link kind (api, gcs, peer)."""

    addr: tuple[str, int]
    kind: str


class UdpEdge:
    """Sockets, peers and MAVLink parsing of n served vehicles."""

    def __init__(
        self,
        sysids: np.ndarray,
        bind: str,
        vehicle_base_port: int,
        api_base_port: int,
        gcs: tuple[str, int] | None,
        signer=None,
        verifier=None,
    ) -> None:
        self.n = len(sysids)
        self.sysids = sysids
        self.signer, self.verifier = signer, verifier
        host = "127.0.0.1" if bind in ("0.0.0.0", "") else bind
        self.ports = [vehicle_base_port + i for i in range(self.n)]
        self.api = [Peer((host, api_base_port + i), "api") for i in range(self.n)]
        self.gcs = Peer(gcs, "gcs") if gcs is not None else None
        self.learned: list[dict[tuple[str, int], Peer]] = [{} for _ in range(self.n)]
        #: when each learned peer was first and last heard (monotonic wall seconds)
        self.first_at: list[dict[tuple[str, int], float]] = [{} for _ in range(self.n)]
        self.heard_at: list[dict[tuple[str, int], float]] = [{} for _ in range(self.n)]
        self.has_peer = np.zeros(self.n, dtype=bool)  # vehicles with a learned peer
        self.counters: list[Counter[str]] = [Counter() for _ in range(self.n)]
        self.selector = selectors.DefaultSelector()
        self.sockets = open_all(self.selector, self.ports, partial(self._open, bind))
        self.packers = [mav.MAVLink(None, srcSystem=int(s), srcComponent=1) for s in sysids]
        self.taps: list[Callable[[list[bytes]], None]] = []

    def _open(self, bind: str, port: int, i: int) -> socket.socket:
        return open_udp(self.selector, bind, port, i, f"vehicle {i}: UDP port")

    def close(self) -> None:
        """Close every socket (safe to call twice)."""
        close_udp(self.selector, self.sockets)

    # ------------------------------------------------------------------ peers

    def peers(self, i: int, kind: str) -> list[Peer]:
        """The destinations of vehicle i's frames on links of `kind`."""
        if kind == "api":
            return [self.api[i]]
        if kind == "gcs":
            return [self.gcs] if self.gcs is not None else []
        return list(self.learned[i].values())

    def _peer_of(self, i: int, addr: tuple[str, int]) -> Peer:
        if addr == self.api[i].addr:
            return self.api[i]
        if self.gcs is not None and addr == self.gcs.addr:
            return self.gcs
        peers, heard, now = self.learned[i], self.heard_at[i], time.monotonic()
        peer = peers.get(addr)
        if peer is None:
            if len(peers) >= MAX_PEERS and not self._forget_one(i, now):
                # full of sessions: this one is answered, not learned
                self.counters[i]["peers refused (table full)"] += 1
                return Peer(addr, "peer")
            peer = peers[addr] = Peer(addr, "peer")
            self.first_at[i][addr] = now
            self.has_peer[i] = True
            log.info("vehicle %d: new peer %s:%d", i, *addr)
        heard[addr] = now
        return peer

    def _forget_one(self, i: int, now: float) -> bool:
        """Forget vehicle i's longest-silent peer that is no session (`SESSION_S`);
        whether there was one."""
        heard, first = self.heard_at[i], self.first_at[i]
        loose = [a for a in heard if not (heard[a] - first[a] >= SESSION_S and
                                          now - heard[a] < PEER_STALE_S)]  # fmt: skip
        if not loose:
            return False
        addr = min(loose, key=heard.__getitem__)
        silent_s = now - heard.pop(addr)
        del first[addr], self.learned[i][addr]
        log.debug("vehicle %d: forgot peer %s:%d (silent %.1f s)", i, *addr, silent_s)
        return True

    # ------------------------------------------------------------------ in

    def poll(self, timeout_s: float) -> list[tuple[int, Peer, mav.MAVLink_message]]:
        """Messages that arrived within timeout_s (decoded, checked); drops are counted."""
        out = []
        for key, _ in self.selector.select(max(timeout_s, 0.0)):
            i = key.data
            for _ in range(MAX_PER_POLL):
                try:
                    data, addr = key.fileobj.recvfrom(MAX_DATAGRAM + 1)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP port unreachable reported on a later recv
                    self.counters[i]["socket errors"] += 1
                    continue
                out.extend(self._decode(i, data, addr))
        return out

    def _decode(self, i: int, data: bytes, addr) -> list[tuple[int, Peer, mav.MAVLink_message]]:
        c = self.counters[i]
        c["datagrams"] += 1
        if len(data) > MAX_DATAGRAM:
            c["dropped: oversize datagram"] += 1
            return []
        parser = mav.MAVLink(None)  # a datagram holds whole frames: nothing carries over
        parser.robust_parsing = True
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input even when robust
            c["dropped: undecodable"] += 1
            return []
        if parser.buf_len() > 0:
            c["dropped: truncated frame"] += 1
        out = []
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                c["dropped: bad data or checksum"] += 1
                continue
            if kind.startswith("UNKNOWN_"):  # pymavlink cannot check an unknown id's CRC
                c["dropped: unknown message id"] += 1
                continue
            if self.verifier is not None:
                reason = self.verifier.check(bytes(msg.get_msgbuf()))
                if reason is not None:
                    c[f"dropped: {reason}"] += 1
                    if c[f"dropped: {reason}"] == 1:  # logged once per vehicle and reason
                        log.warning("vehicle %d: %s from %s:%d dropped: %s (counted from now "
                                    "on)", i, msg.get_type(), *addr, reason)  # fmt: skip
                    continue
            c["accepted"] += 1
            out.append((i, self._peer_of(i, addr), msg))
        if out and self.taps:
            frames = [bytes(m.get_msgbuf()) for _, _, m in out]
            for tap in self.taps:
                tap(frames)
        return out

    # ------------------------------------------------------------------ out

    def send_frames(
        self, i: int, peers: list[Peer], frames: list[bytes], joined: bool = False
    ) -> None:
        """Send frames (unsigned) of vehicle i to peers, signed when a key is set; `joined`:
        all in one datagram (as PX4 fills a datagram with several messages)."""
        if not peers or not frames:
            return
        if self.signer is not None:
            frames = self.signer.sign_many(frames)
        sock = self.sockets[i]
        for datagram in [b"".join(frames)] if joined else frames:
            for peer in peers:
                try:
                    sock.sendto(datagram, peer.addr)
                except OSError:  # nobody listening (ICMP), a full buffer: UDP drops it
                    self.counters[i]["send errors"] += 1
        for tap in self.taps:
            tap(frames)

    def send(self, batch: FrameBatch, link: np.ndarray) -> None:
        """`cosim.vehicles.transport.Transport`: frame k to every peer of vehicle link[k]."""
        for frame, i in zip(batch.frames(), np.asarray(link).tolist(), strict=True):
            peers = [p for kind in ("api", "gcs", "peer") for p in self.peers(i, kind)]
            self.send_frames(i, peers, [frame])

    def pack(self, i: int, msg: mav.MAVLink_message, seq: int) -> bytes:
        """One message of vehicle i as a MAVLink 2 frame with the given sequence number."""
        packer = self.packers[i]
        packer.seq = seq & 0xFF
        return bytes(msg.pack(packer))
