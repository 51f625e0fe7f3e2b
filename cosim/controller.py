"""The MAPs' onboard controllers: per-MAP knowledge, evaluated for all MAPs in one call.

MAP i knows only its own state from its vehicle's telemetry, the neighbour states and
user counts it received over the radio (entries older than `neighbor_timeout_s` are
ignored), the last cluster centres it received and its own user count. The knowledge
stays per MAP (L×L tables: row i is what MAP i knows); the control law runs once per
tick over all rows (no loop over MAPs).

Setpoint mapping from u_i: SET_POSITION_TARGET_LOCAL_NED carries the state the
double integrator reaches at the end of the control period T — position
q̂ + T p̂ + ½T²u, velocity p̂ + T u — with `time_boot_ms` = that instant, and u as
acceleration feed-forward (type_mask 0xC00: yaw and yaw rate ignored; position,
velocity and acceleration used). (q̂, p̂) is the MAP's own telemetry.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim import jit
from cosim.flocking import pair_accel_c, sum_by_row
from cosim.mavcodec import BatchCodec, FrameBatch, ParsedBatch
from cosim.params import Params
from vehicles.endpoint import (
    AUTOPILOT_COMPID,
    HEARTBEAT,
    LOCAL_POSITION,
    check_uint32,
    split_by_msgid,
    sysid_of,
)

COMPANION_COMPID = mav.MAV_COMP_ID_ONBOARD_COMPUTER
SETPOINT_TYPE_MASK = 0xC00  # bits 1024 | 2048: yaw and yaw rate ignored; the rest used
DEBUG_ARRAY = BatchCodec(mav.MAVLink_debug_float_array_message)
SETPOINT = BatchCodec(mav.MAVLink_set_position_target_local_ned_message)
BEACON_NAME = b"BEACON"
CENTERS_NAME = b"CENTERS"
RX_NAME = b"RXCOUNT"
RX_PAIRS = 29  # (sender, count) pairs per RXCOUNT frame
NEVER_US = np.iinfo(np.int64).min // 2
_STATE_OFFSETS = LOCAL_POSITION.offsets_of(("x", "y", "vx", "vy"))
_SETPOINT_OFFSETS = SETPOINT.offsets_of(jit.SETPOINT_FIELDS)
_BEACON_OFFSETS = DEBUG_ARRAY.offsets_of(jit.BEACON_FIELDS)
_BEACON_PACK_OFFSETS = DEBUG_ARRAY.offsets_of(("time_usec", *jit.BEACON_FIELDS))
_BEACON_NAME10 = np.frombuffer(BEACON_NAME.ljust(10, b"\0"), dtype=np.uint8)
COMPANION_HEARTBEAT = {
    "type": mav.MAV_TYPE_ONBOARD_CONTROLLER,
    "autopilot": mav.MAV_AUTOPILOT_INVALID,
    "base_mode": 0,
    "custom_mode": 0,
    "system_status": mav.MAV_STATE_ACTIVE,
    "mavlink_version": 3,
}


def beacon_fields(ids: np.ndarray, q: np.ndarray, p: np.ndarray, n_users: np.ndarray, t_us: int):
    """DEBUG_FLOAT_ARRAY fields of beacons: array_id = MAP id (uint16), data = x, y, vx, vy, N_u."""
    data = np.zeros((len(ids), 58), dtype=np.float32)
    data[:, 0], data[:, 1] = q.real, q.imag
    data[:, 2], data[:, 3] = p.real, p.imag
    data[:, 4] = n_users
    return {"time_usec": t_us, "name": BEACON_NAME, "array_id": ids, "data": data}


class ControllerBank:
    """Knowledge tables and control law of every MAP's onboard controller."""

    def __init__(self, params: Params, n: int) -> None:
        self.params = params
        self.n = n
        self.timeout_us = round(params.neighbor_timeout_s * 1e6)
        self.period_s = params.control_s
        self.own_q = np.zeros(n, dtype=np.complex128)
        self.own_p = np.zeros(n, dtype=np.complex128)
        self.has_telemetry = np.zeros(n, dtype=bool)
        self.own_users = np.zeros(n)
        self.kq = np.zeros((n, n), dtype=np.complex128)  # row i: positions MAP i received
        self.kp = np.zeros((n, n), dtype=np.complex128)
        self.knu = np.zeros((n, n))
        self.heard_us = np.full((n, n), NEVER_US, dtype=np.int64)
        self.centers = np.zeros((n, params.k), dtype=np.complex128)
        self.has_centers = np.zeros(n, dtype=bool)
        self.setpoint_seq = np.zeros(n, dtype=np.int64)
        self.beacon_seq = np.zeros(n, dtype=np.int64)
        self.heartbeats = np.zeros(n, dtype=np.int64)
        self.rx_count = np.zeros((n, n), dtype=np.int64)  # beacons received since report
        self.sysids = sysid_of(np.arange(n)).astype(np.uint8)  # MAVLink system id per MAP
        #: evaluate the law with the compiled loop, else the numpy reference
        self.compiled = True

    # ------------------------------------------------------------------ inputs

    def receive(self, batch: FrameBatch, link: np.ndarray) -> None:
        """Frames from the vehicles: telemetry and heartbeats; anything else is ignored."""
        for msgid, rows in split_by_msgid(batch):
            sub, sub_link = (batch, link) if rows is None else (batch.select(rows), link[rows])
            if msgid == LOCAL_POSITION.msg_id:
                self.on_telemetry(LOCAL_POSITION.parse(sub), sub_link)
            elif msgid == HEARTBEAT.msg_id:
                self.on_heartbeat(HEARTBEAT.parse(sub), sub_link)

    def on_telemetry(self, parsed: ParsedBatch, link: np.ndarray) -> None:
        """LOCAL_POSITION_NED from the vehicles on `link`: the MAPs' own state."""
        jit.store_state_rows(
            parsed.valid, parsed.rows, parsed.payload_len, _STATE_OFFSETS,
            np.asarray(link, dtype=np.intp), self.own_q, self.own_p, self.has_telemetry,
        )  # fmt: skip

    def on_heartbeat(self, parsed: ParsedBatch, link: np.ndarray) -> None:
        """Counts vehicle heartbeats (liveness of the vehicle link)."""
        np.add.at(self.heartbeats, link[parsed.valid], 1)

    def on_beacons(
        self,
        parsed: ParsedBatch,
        receivers: np.ndarray,
        delivered: np.ndarray,
        t_us: int,
    ) -> None:
        """Store delivered beacons: row = receiver, column = the MAP id the beacon carries."""
        if self.compiled:
            tables = (self.kq, self.kp, self.knu, self.heard_us, self.rx_count)
            jit.store_beacons(
                parsed.valid, parsed.rows, parsed.payload_len, _BEACON_OFFSETS, _BEACON_NAME10,
                np.asarray(receivers, dtype=np.intp), delivered, tables, t_us,
            )  # fmt: skip
            return
        f = parsed.fields
        is_beacon = parsed.valid & (f["name"] == BEACON_NAME) & (f["array_id"] < self.n)
        k, r = np.nonzero(delivered & is_beacon[:, None])
        if len(k) == 0:
            return
        sender = f["array_id"][k].astype(np.intp)
        rid = receivers[r]
        data = f["data"][k].astype(np.float64)
        self.kq[rid, sender] = data[:, 0] + 1j * data[:, 1]
        self.kp[rid, sender] = data[:, 2] + 1j * data[:, 3]
        self.knu[rid, sender] = data[:, 4]
        self.heard_us[rid, sender] = t_us
        np.add.at(self.rx_count, (rid, sender), 1)

    def on_centers(self, parsed: ParsedBatch, receivers: np.ndarray) -> None:
        """Store the cluster centres of a CENTERS frame at the MAPs that received it."""
        f = parsed.fields
        if not (parsed.valid[0] and f["name"][0] == CENTERS_NAME):
            return
        k = int(f["array_id"][0])
        data = f["data"][0, : 2 * k].astype(np.float64)
        self.centers[receivers, :k] = data[0::2] + 1j * data[1::2]
        self.has_centers[receivers] = True

    # ------------------------------------------------------------------ outputs

    def beacons(self, ids: np.ndarray, t_us: int) -> FrameBatch:
        """Beacon frames of MAPs `ids` (their own telemetry state and user count)."""
        if self.compiled:
            frames = DEBUG_ARRAY.template_rows(len(ids))
            jit.pack_beacons(
                frames, _BEACON_PACK_OFFSETS, np.asarray(ids, dtype=np.intp), self.own_q,
                self.own_p, self.own_users, int(t_us), _BEACON_NAME10, self.sysids,
                self.beacon_seq, COMPANION_COMPID,
            )  # fmt: skip
            return DEBUG_ARRAY.finish_rows(frames)
        seq = self.beacon_seq[ids] & 0xFF
        self.beacon_seq[ids] += 1
        fields = beacon_fields(ids, self.own_q[ids], self.own_p[ids], self.own_users[ids], t_us)
        return DEBUG_ARRAY.pack(fields, sysid=self.sysids[ids], compid=COMPANION_COMPID, seq=seq)

    def heartbeat(self, ids: np.ndarray) -> FrameBatch:
        """HEARTBEAT of the companion computers of MAPs ids (component 191)."""
        seq = self.setpoint_seq[ids] & 0xFF
        self.setpoint_seq[ids] += 1
        return HEARTBEAT.pack(
            COMPANION_HEARTBEAT, sysid=self.sysids[ids], compid=COMPANION_COMPID, seq=seq
        )

    def rx_reports(self, ids: np.ndarray, t_us: int) -> FrameBatch:
        """RXCOUNT reports of MAPs ids: beacons received per sender since the last report.

        DEBUG_FLOAT_ARRAY named `RXCOUNT`, array_id = the receiving MAP, data = (sender id,
        count) pairs, 29 per frame. They exist so a tlog records who heard whom; they go
        to the log only and change nothing in the simulation.
        """
        r, sender = np.nonzero(self.rx_count[ids])
        counts = self.rx_count[ids][r, sender]
        self.rx_count[ids] = 0
        starts = np.flatnonzero(np.r_[True, r[1:] != r[:-1]]) if len(r) else np.zeros(0, int)
        rank = np.arange(len(r)) - np.repeat(starts, np.diff(np.r_[starts, len(r)]))
        stride = self.n + 1
        key = r * stride + rank // RX_PAIRS
        # every MAP reports, an empty frame meaning "heard nobody"
        frames, frame_of = np.unique(np.r_[key, np.arange(len(ids)) * stride], return_inverse=True)
        data = np.zeros((len(frames), 58), dtype=np.float32)
        slot = 2 * (rank % RX_PAIRS)
        data[frame_of[: len(r)], slot] = sender
        data[frame_of[: len(r)], slot + 1] = counts
        owner = ids[frames // stride]
        fields = {"time_usec": t_us, "name": RX_NAME, "array_id": owner, "data": data}
        return DEBUG_ARRAY.pack(fields, sysid=sysid_of(owner), compid=COMPANION_COMPID)

    def ready(self, ids: np.ndarray) -> np.ndarray:
        """The MAPs among ids that can act: they have telemetry and centres."""
        return ids[self.has_telemetry[ids] & self.has_centers[ids]]

    def control(self, ids: np.ndarray, t_us: int) -> np.ndarray:
        """u (complex) of MAPs ids from their own knowledge — one vectorised call.

        Every fresh entry but a MAP's own column is a neighbour candidate.
        """
        if self.compiled:
            since_us = t_us - self.timeout_us
            return jit.control_heard(
                ids, self.heard_us, since_us, self.kq, self.kp, self.knu,
                self.own_q, self.own_p, self.centers.view(np.float64).reshape(self.n, -1, 2),
                self.params.law,
            )  # fmt: skip
        return self._control_reference(ids, t_us)

    def _control_reference(self, ids: np.ndarray, t_us: int) -> np.ndarray:
        """numpy reference of `jit.control_heard` (used when not `compiled`)."""
        prm, n = self.params, self.n
        heard = self.heard_us if len(ids) == n else self.heard_us[ids]
        row, j = np.divmod(np.flatnonzero(heard >= t_us - self.timeout_us), n)
        i = ids[row]
        own = i == j
        if own.any():  # never written by the radio; ignore it even if someone did
            row, i, j = row[~own], i[~own], j[~own]
        lin = i * n + j
        dq = self.kq.ravel().take(lin) - self.own_q.take(i)
        dp = self.kp.ravel().take(lin) - self.own_p.take(i)
        neighbor = dq.real * dq.real + dq.imag * dq.imag <= prm.r * prm.r
        pair = pair_accel_c(dq, dp, self.knu.ravel().take(lin), neighbor, prm)
        sel = slice(None) if len(ids) == n else ids  # every MAP: views, not copies
        q, p, centers = self.own_q[sel], self.own_p[sel], self.centers[sel]
        diff = q[:, None] - centers
        nearest = np.argmin(diff.real * diff.real + diff.imag * diff.imag, axis=1)
        goal = centers.ravel().take(np.arange(len(nearest)) * centers.shape[1] + nearest)
        nav = prm.c1 * (goal - q) - prm.c2 * p
        return sum_by_row(row, pair, len(ids)) + nav

    def setpoints(self, ids: np.ndarray, u: np.ndarray, t_us: int) -> FrameBatch:
        """SET_POSITION_TARGET_LOCAL_NED frames carrying u (mapping in the module doc)."""
        T = self.period_s
        t_ms = (t_us + round(T * 1e6)) // 1000
        if self.compiled:
            check_uint32("time_boot_ms", t_ms)
            frames = SETPOINT.template_rows(len(ids))
            ints = np.array(
                [t_ms, AUTOPILOT_COMPID, mav.MAV_FRAME_LOCAL_NED, SETPOINT_TYPE_MASK,
                 COMPANION_COMPID], dtype=np.int64,
            )  # fmt: skip
            jit.pack_setpoints(
                frames, _SETPOINT_OFFSETS, self.own_q, self.own_p, u, ids, ints,
                np.array([T, -self.params.h]), self.sysids, self.setpoint_seq,
            )  # fmt: skip
            return SETPOINT.finish_rows(frames)
        seq = self.setpoint_seq[ids] & 0xFF
        self.setpoint_seq[ids] += 1
        sel = slice(None) if len(ids) == self.n else ids
        q, p = self.own_q[sel], self.own_p[sel]
        pos, vel = q + T * p + 0.5 * T * T * u, p + T * u
        sysids = self.sysids[ids]
        fields = {
            "time_boot_ms": t_ms,
            "target_system": sysids,
            "target_component": AUTOPILOT_COMPID,
            "coordinate_frame": mav.MAV_FRAME_LOCAL_NED,
            "type_mask": SETPOINT_TYPE_MASK,
            "x": pos.real,
            "y": pos.imag,
            "z": -self.params.h,
            "vx": vel.real,
            "vy": vel.imag,
            "afx": u.real,
            "afy": u.imag,
        }
        return SETPOINT.pack(fields, sysid=sysids, compid=COMPANION_COMPID, seq=seq)


def centers_fields(centers: np.ndarray, t_us: int) -> dict:
    """DEBUG_FLOAT_ARRAY fields of a CENTERS frame: array_id = K, data = x0, y0, x1, y1…"""
    data = np.zeros((1, 58), dtype=np.float32)
    flat = np.asarray(centers, dtype=np.float64).reshape(-1)
    data[0, : len(flat)] = flat
    return {"time_usec": t_us, "name": CENTERS_NAME, "array_id": len(centers), "data": data}
