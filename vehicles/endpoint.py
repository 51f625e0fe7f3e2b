"""The MAVLink side of the simulated vehicles, for the whole fleet at once.

Each vehicle i is system `sysids[i]`, component 1 (the autopilot) on its own
point-to-point link. It accepts SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED
honouring type_mask (a set bit means ignore: 1/2/4 position, 8/16/32 velocity,
64/128/256 acceleration), refuses force setpoints (512) and other frames with a
counted, logged refusal, and emits HEARTBEAT and LOCAL_POSITION_NED. Frames arrive
and leave as `FrameBatch`es through an injected transport; the codec is the batched
one, byte-identical to pymavlink. Setpoints are checked and stored, and telemetry is
packed, by compiled loops straight from and into the frame bytes. No controller logic
lives here.

Every refused frame is counted twice: by the human-readable reason it is logged with
(`counters["refused: …"]`, the events) and by the machine reason `stats["rejected"]`
reports for every receiver (`rejected`: `cosim.mavlink.checks.refusal_reasons` for bad
frames, then the verdicts' own names).
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import NamedTuple

import numpy as np
from numba import prange
from pymavlink.dialects.v20 import common as mav

from cosim.core.jit import jit, record
from cosim.core.threads import ROW_BLOCK, parallel_jit
from cosim.mavlink import wire
from cosim.mavlink.checks import WRONG_TARGET, count_reasons, refusal_reasons
from cosim.mavlink.codec import FrameBatch, check_uint32, split_by_msgid
from cosim.mavlink.messages import (
    AUTOPILOT_COMPID,
    COMPANION_COMPID,
    HEARTBEAT,
    LOCAL_POSITION,
    LOCAL_POSITION_AT,
    SETPOINT,
    SETPOINT_AT,
    VEHICLE_HEARTBEAT,
    sysid_of,
)
from cosim.mavlink.px4modes import FORCE_BIT
from cosim.mavlink.wire import PARALLEL_FRAMES
from cosim.vehicles.dynamics import Setpoints

log = logging.getLogger(__name__)

MAX_LOGGED_REFUSALS = 5
#: refusals of one reason that become events; later ones are counted only (a damaged or
#: hostile link must not flood the event log, summary.json or the recording)
MAX_REFUSAL_EVENTS = 20
#: refusal reasons of `receive_setpoint_rows`, in the order the checks run (verdict k + 1)
VERDICTS = (
    "bad frame or checksum",
    "wrong target system",
    "wrong target component",
    "frame other than MAV_FRAME_LOCAL_NED",
    "force setpoint (type_mask 512)",
    "vehicle not flown by its controller (taken over, or in an own mode)",
)
#: the last verdict is counted, not logged as an event (it repeats every tick of a takeover)
QUIET_VERDICT = len(VERDICTS)
#: machine reason (`rejected`) per verdict, 0 accepted; verdict 1 is told apart by the
#: framing check that failed (`refusal_reasons`)
VERDICT_REASONS = ("", "", WRONG_TARGET, WRONG_TARGET, "wrong_frame", "force_setpoint",
                   "not_in_control")  # fmt: skip
BAD_FRAME_VERDICT = 1
NOT_MAVLINK2 = "not a MAVLink 2 frame"


def _other_reason(msgid: int) -> str:
    """The logged reason for frames of a message the vehicle does not take (msgid −1: no
    MAVLink 2 header); ids outside the dialect share one reason, not one each."""
    if msgid < 0:
        return NOT_MAVLINK2
    if msgid in mav.mavlink_map:
        return f"unsupported message id {msgid}"
    return "unknown message id"


class SetpointRules(NamedTuple):
    """What a vehicle accepts: its component id, the one frame, the refused type_mask bit."""

    compid: int
    frame: int
    force_bit: int


RULES = record(SetpointRules(AUTOPILOT_COMPID, mav.MAV_FRAME_LOCAL_NED, FORCE_BIT))


@jit
def receive_setpoint_rows(
    valid, rows, payload_len, at_rec, link, sysids, rules_rec, blocked, sp_pos, sp_vel, sp_acc, use,
    t_target,
):  # fmt: skip
    """Check every setpoint frame, then store the accepted ones (a later frame wins),
    reading the fields straight from the frame bytes.

    Verdict per frame: 0 accepted, else the 1-based index into VERDICTS of the first
    failed check, in the order VERDICTS lists them. at: the `SetpointLayout`; rules: the
    `SetpointRules`; use: (3, L, 2) position, velocity and acceleration masks, set where
    type_mask does not ignore the axis.
    """
    at = at_rec[0]
    rules = rules_rec[0]
    n = valid.shape[0]
    compid, local_ned, force_bit = rules.compid, rules.frame, rules.force_bit
    verdict = np.zeros(n, dtype=np.int8)
    scratch = np.empty(1, dtype=np.uint32)
    for k in range(n):
        target_sys = wire.read_u8(rows, k, payload_len, at.target_system)
        target_comp = wire.read_u8(rows, k, payload_len, at.target_component)
        mask = wire.read_uint(rows, k, payload_len, at.type_mask, 2)
        if not valid[k]:
            verdict[k] = 1
        elif target_sys != sysids[link[k]] and target_sys != 0:
            verdict[k] = 2
        elif target_comp != compid and target_comp != 0:
            verdict[k] = 3
        elif wire.read_u8(rows, k, payload_len, at.coordinate_frame) != local_ned:
            verdict[k] = 4
        elif mask & force_bit:
            verdict[k] = 5
        elif blocked[link[k]]:
            verdict[k] = 6
    for k in range(n):
        if verdict[k] != 0:
            continue
        v = link[k]
        mask = wire.read_uint(rows, k, payload_len, at.type_mask, 2)
        sp_pos[v, 0] = wire.read_f32(rows, k, payload_len, at.x, scratch)
        sp_pos[v, 1] = wire.read_f32(rows, k, payload_len, at.y, scratch)
        sp_vel[v, 0] = wire.read_f32(rows, k, payload_len, at.vx, scratch)
        sp_vel[v, 1] = wire.read_f32(rows, k, payload_len, at.vy, scratch)
        sp_acc[v, 0] = wire.read_f32(rows, k, payload_len, at.afx, scratch)
        sp_acc[v, 1] = wire.read_f32(rows, k, payload_len, at.afy, scratch)
        for m in range(3):
            use[m, v, 0] = (mask & (1 << (3 * m))) == 0
            use[m, v, 1] = (mask & (2 << (3 * m))) == 0
        t_ms = wire.read_uint(rows, k, payload_len, at.time_boot_ms, 4)
        t_target[v] = np.float64(t_ms) * 1e-3
    return verdict


@parallel_jit(min_items=PARALLEL_FRAMES)
def pack_local_position(frames, at_rec, q, p, idx, t_ms, z, sysids, counter, compid):
    """Write LOCAL_POSITION_NED fields (vz = 0) and ids of vehicles idx into template
    frames (at: the `LocalPositionLayout`); each frame's seq is its vehicle's counter
    (mod 256), then counted. The vehicles (distinct) in blocks of ROW_BLOCK frames."""
    n = idx.shape[0]
    for b in prange((n + ROW_BLOCK - 1) // ROW_BLOCK):
        _local_position_rows(frames, at_rec, q, p, idx, t_ms, z, sysids, counter, compid,
                             b * ROW_BLOCK, min(n, (b + 1) * ROW_BLOCK))  # fmt: skip


@jit
def _local_position_rows(frames, at_rec, q, p, idx, t_ms, z, sysids, counter, compid, k0, k1):
    """`pack_local_position` of frames k0..k1."""
    at = at_rec[0]
    scratch = np.empty(1, dtype=np.float32)
    for k in range(k0, k1):
        v = idx[k]
        wire.write_uint(frames, k, at.time_boot_ms, 4, t_ms)
        wire.write_f32(frames, k, at.x, q[v, 0], scratch)
        wire.write_f32(frames, k, at.y, q[v, 1], scratch)
        wire.write_f32(frames, k, at.z, z, scratch)
        wire.write_f32(frames, k, at.vx, p[v, 0], scratch)
        wire.write_f32(frames, k, at.vy, p[v, 1], scratch)
        wire.write_ids(frames, k, counter[v], np.int64(sysids[v]), compid)
        counter[v] += 1


class FleetEndpoint:
    """Parses setpoint frames into `Setpoints`, packs telemetry; counts everything."""

    def __init__(self, n: int, altitude_m: float) -> None:
        self.n = n
        self.altitude_m = altitude_m
        self.sysids = sysid_of(np.arange(n)).astype(np.uint8)
        self.setpoints = Setpoints(n)
        self.tx_seq = np.zeros(n, dtype=np.int64)
        self.counters: Counter[str] = Counter()
        #: frames refused by machine reason (`stats["rejected"]["vehicle"]`)
        self.rejected: Counter[str] = Counter()
        self.refusals: list[dict] = []  # refusals, drained into the run's events
        self._refusal_events: Counter[str] = Counter()  # events made so far, per reason
        #: vehicles that refuse their companion's setpoints (`cosim serve`: a client or the
        #: autopilot flies them)
        self.blocked = np.zeros(n, dtype=bool)

    def receive(self, batch: FrameBatch, link: np.ndarray, t_s: float) -> None:
        """Frames from the companions: setpoints are applied, heartbeats counted, the rest
        refused (counted and logged like any refusal)."""
        for msgid, rows in split_by_msgid(batch):
            sub, sub_link = (batch, link) if rows is None else (batch.select(rows), link[rows])
            if msgid == SETPOINT.msg_id:
                self.receive_setpoints(sub, sub_link, t_s)
            elif msgid == HEARTBEAT.msg_id:
                self.receive_heartbeats(sub, sub_link)
            else:
                self._refuse(_other_reason(msgid), sub_link, t_s)
                no = np.zeros(len(sub), dtype=bool)
                count_reasons(self.rejected, refusal_reasons(sub, no, None))

    def receive_heartbeats(self, batch: FrameBatch, link: np.ndarray) -> None:
        """Counts the companions' heartbeats: valid frames from the link's own system and
        the companion component; the rest are refused (counted only, never events)."""
        parsed = HEARTBEAT.parse(batch)
        link = np.asarray(link, dtype=np.intp)
        ours = (parsed.sysid == self.sysids[link]) & (parsed.compid == COMPANION_COMPID)
        ok = parsed.valid & ours
        accepted = int(np.count_nonzero(ok))
        self.counters["companion_heartbeats"] += accepted
        if accepted < len(ok):
            self.counters["companion_heartbeats_refused"] += len(ok) - accepted
            reasons = refusal_reasons(batch, parsed.valid, HEARTBEAT)
            count_reasons(self.rejected, np.where(parsed.valid & ~ok, WRONG_TARGET, reasons))

    def receive_setpoints(self, batch: FrameBatch, link: np.ndarray, t_s: float) -> np.ndarray:
        """Apply the valid setpoints that arrived on the links `link` (a later frame for the
        same vehicle wins); refuse the rest, by reason; returns the accepted mask."""
        parsed = SETPOINT.parse(batch)
        self.counters["setpoint_frames"] += len(batch)
        link = np.asarray(link, dtype=np.intp)
        sp = self.setpoints
        verdict = receive_setpoint_rows(
            parsed.valid, parsed.rows, parsed.payload_len, SETPOINT_AT, link,
            self.sysids, RULES, self.blocked, sp.pos, sp.vel, sp.acc, sp.use, sp.t_target_s,
        )  # fmt: skip
        accepted = len(verdict) - int(np.count_nonzero(verdict))
        if accepted < len(verdict):
            for code, reason in enumerate(VERDICTS, start=1):
                bad = verdict == code
                if bad.any():
                    self._refuse(reason, link[bad], t_s, quiet=code == QUIET_VERDICT)
            self._count_rejected(batch, parsed.valid, verdict)
        self.counters["setpoints_accepted"] += accepted
        return verdict == 0

    def _count_rejected(self, batch: FrameBatch, valid: np.ndarray, verdict: np.ndarray) -> None:
        """Refused setpoints by machine reason (bad frames by the check that failed)."""
        reasons = np.asarray(VERDICT_REASONS)[verdict]
        if (verdict == BAD_FRAME_VERDICT).any():
            framing = refusal_reasons(batch, valid, SETPOINT)
            reasons = np.where(verdict == BAD_FRAME_VERDICT, framing, reasons)
        count_reasons(self.rejected, reasons)

    def _refuse(self, reason: str, vehicles: np.ndarray, t_s: float, quiet: bool = False) -> None:
        """Count a refusal and log the first few of them (`quiet`: count only)."""
        total = self.counters["setpoints_refused"]
        self.counters["setpoints_refused"] += len(vehicles)
        self.counters[f"refused: {reason}"] += len(vehicles)
        if quiet:
            return
        if total < MAX_LOGGED_REFUSALS:
            ids = ", ".join(str(int(v)) for v in vehicles[:5])
            log.warning("t=%.3f s: vehicle(s) %s refused a setpoint: %s", t_s, ids, reason)
        if self._refusal_events[reason] < MAX_REFUSAL_EVENTS:
            self._refusal_events[reason] += 1
            self.refusals.append(
                {"t_s": t_s, "kind": "refused", "reason": reason, "vehicles": vehicles.tolist()}
            )

    def _next_seq(self, idx: np.ndarray) -> np.ndarray:
        """The next sequence number (mod 256) of vehicles idx, counted."""
        seq = self.tx_seq[idx] & 0xFF
        self.tx_seq[idx] += 1
        return seq

    def telemetry(self, q: np.ndarray, p: np.ndarray, idx: np.ndarray, t_ms: int) -> FrameBatch:
        """LOCAL_POSITION_NED of vehicles idx (z = −h, vz = 0)."""
        self.counters["telemetry_frames"] += len(idx)
        check_uint32("time_boot_ms", t_ms)
        frames = LOCAL_POSITION.template_rows(len(idx))
        pack_local_position(
            frames, LOCAL_POSITION_AT, q, p, np.asarray(idx, dtype=np.intp), int(t_ms),
            -float(self.altitude_m), self.sysids, self.tx_seq, AUTOPILOT_COMPID,
        )  # fmt: skip
        return LOCAL_POSITION.finish_rows(frames)

    def heartbeat(self, idx: np.ndarray) -> FrameBatch:
        """HEARTBEAT of vehicles idx."""
        self.counters["heartbeat_frames"] += len(idx)
        return HEARTBEAT.pack(
            VEHICLE_HEARTBEAT,
            sysid=self.sysids[idx],
            compid=AUTOPILOT_COMPID,
            seq=self._next_seq(idx),
        )
