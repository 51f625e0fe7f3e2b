"""`cosim serve`'s radio ports: each MAP's UDP window onto the simulated D2D radio.

MAP i binds `radio_base_port + i`; whoever speaks to it first is learned as its
companion (as the vehicle ports learn their clients). A datagram arriving there holds
MAVLink 2 frames that MAP i puts on the air: each goes through the same radio model as
the built-in beacons (loss model and link states, jamming, latency, airtime, bit errors,
per-link counters, the tlog's "radio" link) and every copy the medium delivers comes
out of the receiving MAP's radio port, byte for byte. The built-in MAPs' beacons and the
ground station's CENTERS come out of the radio ports too, and beacons that reach a
built-in MAP from a port go into its controller, so built-in and outside companions
fly one swarm.

Timing: a datagram is put on the air at the simulated instant of its arrival (the
kernel's receive timestamp, mapped through the paced clock), and the serve loop runs
the simulation to each delivery's own instant while ports are in use (`run_paced` stops
at `CoSimulation.next_radio_us`), so a frame leaves the receiving port latency + airtime
after it entered the sending one, not at the next slice. Behind the wall clock (the
serve loop then runs as fast as the CPU allows) an arrival maps ahead of the
simulation by as much as it lags; such a frame goes on the air at most one step (ts)
after the simulation's own instant, so the lag does not delay outside frames by as much
again (by seconds: beacons epochs late for the consensus). Rounds: the medium takes at
most one frame per sender and round, so the frames that arrived at one instant go out as
round 0 (each sender's first frame), round 1 (each sender's second), … at that instant.

What arrives is checked before it is put on the air: a datagram that is not whole
MAVLink 2 frames, or a frame that fails `AnyFrameCodec` (bad CRC, unknown message id,
…) is dropped and counted per port (`stats.radio_ports`); so are frames from a failed
MAP.

The access point on board (system id = the MAP's, component `PAYLOAD_COMPID` = 25,
MAV_COMP_ID_USER1) also reports to each learned companion of an alive MAP what it knows,
at every beacon instant t = n · beacon_period_s, in phase RADIO_TX before any beacon of
that instant goes on the air, all stamped time_usec = t (simulated µs):

- `USERS` (DEBUG_FLOAT_ARRAY, array_id = MAP id, data[0] = N_u): its user count, what the
  built-in controller reads from the matching (the count of the last matching before t:
  the beacons of t refresh it afterwards);
- with centers = "consensus" only, right after `USERS`: `MSDS` (DEBUG_FLOAT_ARRAY,
  array_id = MAP id, data[0] = chunk index c, data[1] = chunk count C ≥ 1, data[2 + 2p],
  data[3 + 2p] = x, y [m, swarm frame, float32] of up to `MSDS_PAIRS` = 28 MSDs, unused
  pairs NaN): the positions of the MSDs the MAP serves at t, by the matching at t — the
  one a built-in MAP's consensus round at t reads (`CoSimulation.served_by`). C = ⌈n / 28⌉ frames
  (one, all NaN, when it serves none), c = 0 … C − 1 in order, MSDs by index. A companion
  that, once it holds all C chunks of a stamp, runs its round with t_us = that stamp and
  these positions (`cosim.swarm.consensus.local_statistics`) gets the statistics a
  built-in MAP beaconing at t computes (up to float32 positions), and the beacons of t
  reach its port only after (they leave latency + airtime later), so it settles them in
  the next round as a built-in MAP does. examples/paper_companion.py does this.
"""

from __future__ import annotations

import logging
import selectors
import socket
import struct
import sys
import time
from collections import Counter
from collections.abc import Callable
from functools import partial

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.core.clock import US
from cosim.core.rng import stream
from cosim.live.udp import MAX_DATAGRAM, MAX_PEERS, MAX_PER_POLL, close_udp, open_all, open_udp
from cosim.mavlink.anyframe import (
    REASONS,
    AnyFrameCodec,
    AnyParsedBatch,
    frame_codes,
    frame_reasons,
    split_datagram,
)
from cosim.mavlink.codec import BatchCodec, FrameBatch, ParsedBatch
from cosim.mavlink.messages import DEBUG_ARRAY, DEBUG_FLOATS, sysid_of
from cosim.sim.edges import Edge, Periodic
from cosim.sim.engine import CoSimulation
from cosim.sim.phases import Phase, wake

log = logging.getLogger(__name__)

USERS_NAME = b"USERS"  # DEBUG_FLOAT_ARRAY from a MAP's payload: array_id = MAP, data[0] = N_u
MSDS_NAME = b"MSDS"  # DEBUG_FLOAT_ARRAY from a MAP's payload: the MSDs it serves (module doc)
MSDS_PAIRS = (DEBUG_FLOATS - 2) // 2  # (x, y) pairs per MSDS frame, after chunk index and count
PAYLOAD_COMPID = mav.MAV_COMP_ID_USER1  # the access point on board that reports them
_SO_TIMESTAMPNS = 35  # Linux: SO_TIMESTAMPNS == SCM_TIMESTAMPNS (not in Python's socket)
_TIMESPEC = struct.Struct("@ll")


def _kernel_timestamps(sock: socket.socket) -> bool:
    """Ask the kernel to stamp each datagram's arrival (Linux); False if it cannot."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


class RadioPorts:
    """The UDP sockets of n MAPs' radio ports: learned companions, whole-frame datagrams."""

    def __init__(
        self, n: int, bind: str, base_port: int, signer=None, verifier=None
    ) -> None:
        """`signer`/`verifier` (`cosim.mavlink.signing`, with --signing-key): every frame out
        of a port is signed, and a frame into one is put on the air only if its signature
        checks (then without it: the air is inside, the ports are the boundary)."""
        self.n = n
        self.signer, self.verifier = signer, verifier
        self.ports = [base_port + i for i in range(n)]
        self.peers: list[dict[tuple[str, int], None]] = [{} for _ in range(n)]
        #: which ports have learned a companion (peers[i] non-empty), for array filters
        self.listening = np.zeros(n, dtype=bool)
        self.counters: list[Counter[str]] = [Counter() for _ in range(n)]
        self.selector = selectors.DefaultSelector()
        self.stamped = False
        self.sockets = open_all(self.selector, self.ports, partial(self._open, bind))

    def _open(self, bind: str, port: int, i: int) -> socket.socket:
        what = f"MAP {i}: radio port"
        sock = open_udp(self.selector, bind, port, i, what, " (--radio-base-port)")
        self.stamped = _kernel_timestamps(sock)
        return sock

    def fileno(self) -> int:
        """The selector's descriptor: readable when any port is (for one outer wait)."""
        return self.selector.fileno()

    def close(self) -> None:
        close_udp(self.selector, self.sockets)

    @property
    def in_use(self) -> bool:
        """Has any port learned a companion (then deliveries need their own instants)."""
        return bool(self.listening.any())

    def poll(self) -> list[tuple[int, float, list[bytes]]]:
        """(MAP, arrival time on the monotonic clock, frames) of each datagram waiting."""
        out = []
        offset = time.time() - time.monotonic()  # kernel stamps are on the realtime clock
        for key, _ in self.selector.select(0):
            i = key.data
            for _ in range(MAX_PER_POLL):
                try:
                    data, anc, _flags, addr = key.fileobj.recvmsg(MAX_DATAGRAM + 1, 64)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self.counters[i]["socket errors"] += 1
                    continue
                t = time.monotonic()
                for level, kind, payload in anc:
                    if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                        sec, nsec = _TIMESPEC.unpack(payload[: _TIMESPEC.size])
                        t = min(t, sec + nsec * 1e-9 - offset)
                frames = self._accept(i, data, addr)
                if frames:
                    out.append((i, t, frames))
        return out

    def _accept(self, i: int, data: bytes, addr: tuple[str, int]) -> list[bytes]:
        """The datagram's frames, or none (counted) if it is not whole MAVLink 2 frames."""
        c = self.counters[i]
        c["datagrams in"] += 1
        if len(data) > MAX_DATAGRAM:
            c["dropped: oversize datagram"] += 1
            return []
        frames, rest = split_datagram(data)
        if rest or not frames:
            c["dropped: not whole MAVLink 2 frames"] += 1
            return []
        if self.verifier is not None:
            frames = self._verified(c, frames)
            if not frames:
                return []
        code, _, _ = frame_codes(FrameBatch.from_frames(frames))
        if code.any():
            for k in code[code > 0].tolist():
                c[f"dropped: {REASONS[k]}"] += 1
            frames = [f for f, k in zip(frames, code.tolist(), strict=True) if k == 0]
        if frames:
            self._learn(i, addr)
            c["frames in"] += len(frames)
        return frames

    def _verified(self, c: Counter[str], frames: list[bytes]) -> list[bytes]:
        """The frames whose signature checks, unsigned; the others counted by reason."""
        out = []
        for frame in frames:
            reason = self.verifier.check(frame)
            if reason is None:
                out.append(self.verifier.unsigned(frame))
            else:
                c[f"dropped: {reason}"] += 1
        return out

    def _learn(self, i: int, addr: tuple[str, int]) -> None:
        peers = self.peers[i]
        if addr in peers:
            return
        if len(peers) >= MAX_PEERS:
            peers.pop(next(iter(peers)))
        peers[addr] = None
        self.listening[i] = True
        log.info("radio port of MAP %d: companion %s:%d", i, *addr)

    def send(self, i: int, frames: list[bytes]) -> None:
        """Frames out of MAP i's radio port to its companions, one datagram each."""
        if not self.peers[i]:
            return
        sock = self.sockets[i]
        if self.signer is not None:
            frames = self.signer.sign_many(frames)
        for frame in frames:
            for addr in self.peers[i]:
                try:
                    sock.sendto(frame, addr)
                except OSError:
                    self.counters[i]["send errors"] += 1
        self.counters[i]["frames out"] += len(frames)

    def totals(self) -> dict[str, int]:
        total: Counter[str] = Counter()
        for c in self.counters:
            total.update(c)
        return dict(sorted(total.items()))


def frame_bytes(parsed: ParsedBatch, codec: BatchCodec) -> list[bytes]:
    """The wire bytes of every frame of an unsigned one-message `parsed`, as its sender
    packed them: its rows back untruncated, then the codec's own truncation and checksum."""
    return codec.finish_rows(codec.untruncated_rows(parsed.rows)).frames()


class RadioBridge(Edge):
    """Wires the radio ports into a co-simulation (an `Edge`): ingress rounds on a second
    channel of the same air, every delivery out of the receivers' ports, user reports."""

    def __init__(self, ports: RadioPorts, clock_us: Callable[[float], int]) -> None:
        self.ports, self.clock_us = ports, clock_us
        self.counters: Counter[str] = Counter()

    def built(self, sim: CoSimulation) -> None:
        """The channel for outside frames: the same loss model (and its link states),
        latency, airtime, bit errors, fuzzer and counters as the beacons', its own
        generator; the MAPs' system ids for their user reports."""
        self.sim = sim
        self.medium = sim.medium.sharing(
            AnyFrameCodec(), stream(sim.seed, "radio", 1), classify=frame_reasons
        )
        self.sysids = sysid_of(np.arange(sim.params.L)).astype(np.uint8)
        self.payload_seq = np.zeros(sim.params.L, dtype=np.int64)  # USERS and MSDS share it

    def periodic(self) -> list[Periodic]:
        """The access point's reports, at the beacon instants (MSDS after USERS)."""
        period = self.sim.params.beacon_period_s
        out = [(period, Phase.RADIO_TX, self._report_users)]
        if self.sim.params.centers == "consensus":
            out.append((period, Phase.RADIO_TX, self._report_msds))
        return out

    def beacons_delivered(self, parsed, senders, frame, receiver) -> None:
        self._beacons_out(parsed, senders, frame, receiver)

    def centers_delivered(self, batch: FrameBatch, reached: np.ndarray) -> None:
        self._centers_out(batch, reached)

    # ------------------------------------------------------------------ in

    def poll(self) -> None:
        """Datagrams that arrived: put on the air at their arrival instants, from now to
        one step ahead at most (module doc: behind the wall clock)."""
        env = self.sim.env
        now, step = int(env.now), max(1, round(self.sim.params.ts * US))
        by_time: dict[int, list[tuple[int, list[bytes]]]] = {}
        for i, t_mono, frames in self.ports.poll():
            t_us = min(max(now, self.clock_us(t_mono)), now + step)
            by_time.setdefault(t_us, []).append((i, frames))
        for t_us, arrived in sorted(by_time.items()):
            self.sim.note_radio_due(t_us)
            ev = wake(env, t_us - int(env.now), Phase.RADIO_TX)
            ev.callbacks.append(lambda _ev, arrived=arrived: self._on_air(arrived))

    def _on_air(self, arrived: list[tuple[int, list[bytes]]]) -> None:
        """One instant's frames as rounds: round k holds each sender's k-th frame."""
        sim = self.sim
        alive = sim.world.alive
        per_sender: dict[int, list[bytes]] = {}
        for i, frames in arrived:
            if not alive[i]:
                self.ports.counters[i]["dropped: MAP failed"] += len(frames)
                continue
            per_sender.setdefault(i, []).extend(frames)
        receivers = sim.alive
        k = 0
        while per_sender:
            senders = np.array(sorted(per_sender), dtype=np.intp)
            batch = FrameBatch.from_frames([per_sender[int(s)][k] for s in senders])
            sim.tap("radio", batch, senders)  # the tlog's radio link, as the beacons
            self.medium.broadcast(sim.t_s, batch, senders, receivers, sim.world.q, self._deliver)
            self.counters["rounds"] += 1
            k += 1
            per_sender = {s: f for s, f in per_sender.items() if len(f) > k}

    # ------------------------------------------------------------------ out

    def _deliver(self, parsed: AnyParsedBatch, senders, frame, receiver) -> None:
        """Outside frames the medium delivered: out of the receivers' radio ports, and the
        beacons among them into the built-in controllers (and RXCOUNT)."""
        alive = self.sim.world.alive[receiver]
        frame, receiver = frame[alive], receiver[alive]
        for k, j in zip(frame.tolist(), receiver.tolist(), strict=True):
            self.ports.send(j, [parsed.frame_bytes(k)])
        is_beacon = parsed.msgid[frame] == DEBUG_ARRAY.msg_id
        if not is_beacon.any():
            return
        rows = np.unique(frame[is_beacon])
        beacons = DEBUG_ARRAY.parse(parsed.batch.select(rows))
        local = np.full(len(parsed.valid), -1, dtype=np.intp)
        local[rows] = np.arange(len(rows))
        f, r = local[frame[is_beacon]], receiver[is_beacon]
        ok = beacons.valid[f]  # signed beacons: relayed, but no built-in controller reads them
        self.sim.deliver_beacons(beacons, senders[rows], f[ok], r[ok])

    def _beacons_out(self, parsed: ParsedBatch, senders, frame, receiver) -> None:
        """Built-in beacons the medium delivered: out of the receivers' radio ports."""
        if not self.ports.in_use or not len(frame):
            return
        keep = self.sim.world.alive[receiver] & self.ports.listening[receiver]
        frame, receiver = frame[keep], receiver[keep]
        if not len(frame):
            return
        used = np.unique(frame)
        wire_bytes = frame_bytes(_rows(parsed, used), DEBUG_ARRAY)
        data = dict(zip(used.tolist(), wire_bytes, strict=True))
        for k, j in zip(frame.tolist(), receiver.tolist(), strict=True):
            self.ports.send(j, [data[k]])

    def _centers_out(self, batch: FrameBatch, receivers: np.ndarray) -> None:
        """The ground station's CENTERS out of the radio ports of the MAPs it reached."""
        if not self.ports.in_use:
            return
        frames = batch.frames()
        for j in receivers[self.ports.listening[receivers]].tolist():
            self.ports.send(j, frames)

    def _reported(self) -> np.ndarray:
        """The MAPs whose access point reports now: alive, with a learned companion."""
        if not self.ports.in_use:
            return np.zeros(0, dtype=np.intp)
        return np.flatnonzero(self.ports.listening & self.sim.world.alive)

    def _report_users(self) -> None:
        """Each MAP's user count to its companion (`USERS`; module doc)."""
        ids = self._reported()
        if len(ids):
            data = np.zeros((len(ids), DEBUG_FLOATS), dtype=np.float32)
            data[:, 0] = self.sim.n_users[ids]
            self._report(USERS_NAME, ids, data)

    def _report_msds(self) -> None:
        """The positions of the MSDs each MAP serves now, to its companion (`MSDS`; module
        doc): what its consensus statistics are made of."""
        ids = self._reported()
        if len(ids):
            owner, data = msds_rows(self.sim.world.y, self.sim.served_by(), ids)
            self._report(MSDS_NAME, owner, data)

    def _report(self, name: bytes, owner: np.ndarray, data: np.ndarray) -> None:
        """DEBUG_FLOAT_ARRAY frames `name` from the access points of MAPs `owner`
        (ascending; row k: MAP owner[k]'s, data[k]), stamped now, out of their ports."""
        fields = {"time_usec": int(self.sim.env.now), "name": name, "array_id": owner,
                  "data": data}  # fmt: skip
        batch = DEBUG_ARRAY.pack(
            fields, sysid=self.sysids[owner], compid=PAYLOAD_COMPID, seq=self._take_seq(owner)
        )
        for i, frame in zip(owner.tolist(), batch.frames(), strict=True):
            self.ports.send(i, [frame])

    def _take_seq(self, owner: np.ndarray) -> np.ndarray:
        """The payload sequence numbers of frames of MAPs `owner` (ascending), counted on:
        one stream per MAP, whatever message it carries."""
        rank = np.arange(len(owner)) - np.searchsorted(owner, owner)
        seq = self.payload_seq[owner] + rank
        np.add.at(self.payload_seq, owner, 1)
        return seq & 0xFF

    # ------------------------------------------------------------------ stats

    def stats(self) -> dict:
        """Per-port counters (totals and per MAP) and every radio link's counts."""
        sender, receiver, counts = self.medium.counters.pairs()
        return {
            "totals": self.ports.totals(),
            "per_map": {
                str(i): dict(sorted(c.items())) for i, c in enumerate(self.ports.counters) if c
            },
            "rounds": int(self.counters["rounds"]),
            "kernel_timestamps": self.ports.stamped,
            "links": [
                [int(s), int(r), *map(int, c)]
                for s, r, c in zip(sender.tolist(), receiver.tolist(), counts.tolist(), strict=True)
            ],
            "link_fields": ["sender", "receiver", "sent", "delivered", "dropped", "corrupted"],
        }


def msds_rows(y: np.ndarray, server: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The `MSDS` frames of MAPs `ids` (ascending) as (owner MAP, data (rows, 58) float32):
    per MAP max(1, ⌈n / MSDS_PAIRS⌉) rows holding chunk index, chunk count, then the x, y
    of its n served MSDs (`server[m]`: MSD m's MAP or −1) by MSD index, NaN after them."""
    served = np.flatnonzero(server >= 0)
    mine = served[np.isin(server[served], ids)]
    order = mine[np.argsort(server[mine], kind="stable")]  # by MAP, then MSD index
    slot = np.searchsorted(ids, server[order])  # each listed MSD's MAP, as a row of ids
    n = np.bincount(slot, minlength=len(ids))
    chunks = np.maximum(1, -(-n // MSDS_PAIRS))
    first = np.cumsum(chunks) - chunks  # each MAP's first row
    owner = np.repeat(ids, chunks)
    data = np.full((len(owner), DEBUG_FLOATS), np.nan, dtype=np.float32)
    data[:, 0] = np.arange(len(owner)) - np.repeat(first, chunks)
    data[:, 1] = np.repeat(chunks, chunks)
    rank = np.arange(len(order)) - (np.cumsum(n) - n)[slot]  # within its MAP
    row, col = first[slot] + rank // MSDS_PAIRS, 2 + 2 * (rank % MSDS_PAIRS)
    data[row, col], data[row, col + 1] = y[order, 0], y[order, 1]
    return owner, data


def _rows(parsed: ParsedBatch, idx: np.ndarray) -> ParsedBatch:
    """A view of some frames of `parsed` (rows only: what `frame_bytes` reads)."""
    return ParsedBatch._make({}, parsed.valid[idx], parsed.rows[idx], parsed.payload_len)
