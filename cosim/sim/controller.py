"""The MAPs' onboard controllers: per-MAP knowledge, evaluated for all MAPs in one call.

MAP i knows only its own state from its vehicle's telemetry, the neighbour states and
user counts it received over the radio (entries older than `neighbor_timeout_s` are
ignored), the last cluster centres it received and its own user count. The knowledge
stays per MAP, as a short ascending list of the MAPs it heard and what it last heard of
each in the same slots (`Knowledge`), so the control law
(`cosim.swarm.law.control_heard`, once per tick over all rows), the beacon store and the
memory cost the entries heard, not L per MAP: 10 000 MAPs need no 10 000² tables.

Setpoint mapping from u_i: SET_POSITION_TARGET_LOCAL_NED carries the state the
double integrator reaches at the end of the control period T — position
q̂ + T p̂ + ½T²u, velocity p̂ + T u — with `time_boot_ms` = that instant, and u as
acceleration feed-forward (type_mask 0xC00: yaw and yaw rate ignored; position,
velocity and acceleration used). (q̂, p̂) is the MAP's own telemetry. The per-tick
frames are packed and read by the compiled loops below, straight from the frame bytes.

What the controllers refuse they count by machine reason (`rejected`, per link:
"controller" for their vehicle links, "radio" for beacons, "ground" for cluster
centres): bad frames by the framing check that failed (`refusal_reasons`), frames from
a system or component other than the expected sender as `wrong_target`, well-framed
frames that are no beacon or centres as `bad_content`. Bad beacon frames the radio
medium refused never get here (it counts them).
"""

from __future__ import annotations

from collections import Counter
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.core.jit import jit, record
from cosim.core.params import Params
from cosim.mavlink import wire
from cosim.mavlink.codec import FrameBatch, ParsedBatch, check_uint32, split_by_msgid
from cosim.mavlink.messages import (
    AUTOPILOT_COMPID,
    BEACON_NAME,
    CENTERS_NAME,
    COMPANION_COMPID,
    COMPANION_HEARTBEAT,
    DEBUG_ARRAY,
    DEBUG_ARRAY_AT,
    DEBUG_FLOATS,
    GCS_COMPID,
    GCS_SYSID,
    HEARTBEAT,
    LOCAL_POSITION,
    LOCAL_POSITION_AT,
    MAX_SYSID,
    RX_NAME,
    RX_PAIRS,
    SETPOINT,
    SETPOINT_AT,
    SETPOINT_TYPE_MASK,
    name10,
    sysid_of,
)
from cosim.swarm.law import control_heard
from cosim.vehicles.transport import WRONG_TARGET, count_reasons, refusal_reasons

NEVER_US = np.iinfo(np.int64).min // 2
_BEACON_NAME10 = name10(BEACON_NAME)
BAD_CONTENT = "bad_content"  # a well-formed frame that is no beacon / no centres
#: links whose frames the controllers receive (keys of `ControllerBank.rejected`)
LINKS = ("controller", "radio", "ground")
#: `store_beacons` verdicts: stored (or not delivered), invalid, no beacon, wrong sender
BEACON_OK, BEACON_INVALID, BEACON_CONTENT, BEACON_SENDER = range(4)
_BEACON_REASONS = ("", "", BAD_CONTENT, WRONG_TARGET)


class Knowledge(NamedTuple):
    """What the MAPs received over the radio. Row i lists the MAPs it heard and has not
    yet found expired, `cols[i, :count[i]]` ascending, and in the same slots what it last
    heard of each: position, velocity (complex x + iy), user count N_u and when. Every
    MAP heard at or after floor_us[i] (the last expiry threshold) is listed; the rows
    grow (doubling) when one is full (`ControllerBank._make_room`)."""

    cols: np.ndarray  # L×capacity int64: the MAP ids heard
    count: np.ndarray  # L int64
    floor_us: np.ndarray  # L int64
    q: np.ndarray  # L×capacity complex: positions heard
    p: np.ndarray  # L×capacity complex: velocities heard
    nu: np.ndarray  # L×capacity: user counts N_u heard
    heard_us: np.ndarray  # L×capacity int64: when the slot was last heard


class KnowledgeTables(NamedTuple):
    """Knowledge as L×L tables, row i what MAP i heard of column j (small swarms, tests)."""

    kq: np.ndarray  # complex positions
    kp: np.ndarray  # complex velocities
    knu: np.ndarray  # user counts
    heard_us: np.ndarray  # int64, NEVER_US where not heard (or no longer listed)


#: a new `Knowledge`'s floor: every entry ever heard is listed
LISTED_FROM_US = NEVER_US + 1
#: slots per MAP of a new `Knowledge` (doubled whenever a MAP's row is full)
HEARD_SLOTS = 16


def empty_knowledge(n: int, slots: int = HEARD_SLOTS) -> Knowledge:
    """Knowledge of n MAPs that heard nobody yet."""
    return Knowledge(
        np.zeros((n, slots), np.int64), np.zeros(n, np.int64), np.full(n, LISTED_FROM_US),
        np.zeros((n, slots), np.complex128), np.zeros((n, slots), np.complex128),
        np.zeros((n, slots)), np.full((n, slots), NEVER_US, np.int64),
    )  # fmt: skip


class SetpointHeader(NamedTuple):
    """What every setpoint frame of a MAP controller shares (`pack_setpoints`)."""

    target_component: int
    coordinate_frame: int
    type_mask: int
    compid: int  # the sender's (companion) component id
    period_s: float  # control period T
    z_m: float  # NED z = −h


@jit
def store_state_rows(
    valid, rows, payload_len, at_rec, link, own_q, own_p, has_state, sysids, compid
):  # fmt: skip
    """Own state from valid telemetry frames of the link's vehicle (system sysids[link],
    component `compid`): own_q[link] = x + iy, own_p = vx + i vy, the fields read straight
    from the frame bytes (at: `LocalPositionLayout`; float32 → float64). Returns which
    frames were stored."""
    at = at_rec[0]
    scratch = np.empty(1, dtype=np.uint32)
    stored = np.zeros(valid.shape[0], dtype=np.bool_)
    for k in range(valid.shape[0]):
        i = link[k]
        if valid[k] and rows[k, 5] == sysids[i] and rows[k, 6] == compid:
            stored[k] = True
            x = wire.read_f32(rows, k, payload_len, at.x, scratch)
            y = wire.read_f32(rows, k, payload_len, at.y, scratch)
            vx = wire.read_f32(rows, k, payload_len, at.vx, scratch)
            vy = wire.read_f32(rows, k, payload_len, at.vy, scratch)
            own_q[i] = complex(x, y)
            own_p[i] = complex(vx, vy)
            has_state[i] = True
    return stored


@jit
def beacon_verdicts(valid, rows, payload_len, at_rec, name, n, compid):
    """Per frame: the MAP id a beacon carries (or −1) and its verdict (`store_beacons`)."""
    at = at_rec[0]
    sender_of = np.full(valid.shape[0], -1, dtype=np.int64)
    verdict = np.zeros(valid.shape[0], dtype=np.int8)
    for k in range(valid.shape[0]):
        if not valid[k]:
            verdict[k] = BEACON_INVALID
            continue
        sender = wire.read_uint(rows, k, payload_len, at.array_id, 2)
        same = sender < n
        for b in range(10):
            same = same and wire.read_u8(rows, k, payload_len, at.name + b) == name[b]
        if not same:
            verdict[k] = BEACON_CONTENT
        elif rows[k, 5] != sender % MAX_SYSID + 1 or rows[k, 6] != compid:
            verdict[k] = BEACON_SENDER
        else:
            sender_of[k] = sender
    return sender_of, verdict


@jit
def heard_slot(known, i, j, lo=0):
    """The slot of MAP j in MAP i's list, inserted (ascending; later slots shifted) if
    it is not listed; row i must have a free slot (`heard_room`). `lo`: a slot known to
    hold a column below j (a search hint), or 0."""
    cols, c = known.cols, known.count[i]
    hi = c
    while lo < hi:  # first slot whose column is ≥ j
        mid = (lo + hi) // 2
        if cols[i, mid] < j:
            lo = mid + 1
        else:
            hi = mid
    if lo < c and cols[i, lo] == j:
        return lo
    for s in range(c, lo, -1):
        cols[i, s] = cols[i, s - 1]
        known.q[i, s] = known.q[i, s - 1]
        known.p[i, s] = known.p[i, s - 1]
        known.nu[i, s] = known.nu[i, s - 1]
        known.heard_us[i, s] = known.heard_us[i, s - 1]
    cols[i, lo] = j
    known.count[i] = c + 1
    return lo


@jit
def heard_room(count, receiver):
    """Slots a row may need after storing copies to `receiver`: its entries plus the
    copies it receives."""
    copies = np.zeros(count.shape[0], dtype=np.int64)
    need = 0
    for r in receiver:
        copies[r] += 1
        need = max(need, count[r] + copies[r])
    return need


@jit
def store_beacons(valid, rows, payload_len, at_rec, name, frame, receiver, known, t_us, compid):
    """Store the delivered beacons (copy n: frame[n] reached MAP receiver[n]) in the
    receivers' lists, keyed by the MAP id the beacon carries.

    A beacon is a valid frame whose name is `name` (10 bytes, NUL-padded), whose
    array_id is a MAP id and whose sender is that MAP's companion (system id of the MAP,
    component `compid`); data[0:5] = x, y, vx, vy, N_u. Copies in order: a later copy
    wins. Returns the MAP id each frame carries (−1 if none) and a verdict per frame:
    BEACON_OK, BEACON_INVALID, BEACON_CONTENT or BEACON_SENDER.
    """
    at = at_rec[0]
    n = known.count.shape[0]
    sender_of, verdict = beacon_verdicts(valid, rows, payload_len, at_rec, name, n, compid)
    scratch = np.empty(1, dtype=np.uint32)
    v = np.zeros((valid.shape[0], 5))
    for k in range(valid.shape[0]):
        if sender_of[k] >= 0:
            for c in range(5):
                v[k, c] = wire.read_f32(rows, k, payload_len, at.data + 4 * c, scratch)
    # a receiver's copies usually come in ascending sender order (frames by MAP id):
    # its next slot is then searched from past its last one
    last_sender = np.full(n, -1, dtype=np.int64)
    last_slot = np.zeros(n, dtype=np.int64)
    for m in range(frame.shape[0]):
        k = frame[m]
        sender = sender_of[k]
        if sender < 0:
            continue
        rid = receiver[m]
        hint = last_slot[rid] + 1 if sender > last_sender[rid] >= 0 else 0
        s = heard_slot(known, rid, sender, hint)
        last_sender[rid], last_slot[rid] = sender, s
        known.q[rid, s] = complex(v[k, 0], v[k, 1])
        known.p[rid, s] = complex(v[k, 2], v[k, 3])
        known.nu[rid, s] = v[k, 4]
        known.heard_us[rid, s] = t_us
    return sender_of, verdict


@jit
def pack_beacons(frames, at_rec, ids, own_q, own_p, own_users, t_us, name, sysids, counter, compid):
    """Write the beacon DEBUG_FLOAT_ARRAY fields (`controller.beacon_fields`) and ids of
    MAPs ids into template frames (seq from `counter`, as `pack_setpoints`); at: the
    message's `DebugArrayLayout`."""
    at = at_rec[0]
    scratch = np.empty(1, dtype=np.float32)
    for k in range(ids.shape[0]):
        i = ids[k]
        wire.write_uint(frames, k, at.time_usec, 8, t_us)
        wire.write_uint(frames, k, at.array_id, 2, i)
        for b in range(10):
            frames[k, at.name + b] = name[b]
        values = (own_q[i].real, own_q[i].imag, own_p[i].real, own_p[i].imag, own_users[i])
        for c in range(5):
            wire.write_f32(frames, k, at.data + 4 * c, values[c], scratch)
        wire.write_ids(frames, k, counter[i], np.int64(sysids[i]), compid)
        counter[i] += 1


@jit
def pack_setpoints(frames, at_rec, head_rec, t_ms, own_q, own_p, u, ids, sysids, counter):
    """Write SET_POSITION_TARGET_LOCAL_NED fields and ids into template frames; each
    frame's seq is its sender's counter (mod 256), then counted.

    at: the message's `SetpointLayout`; head: the `SetpointHeader`; t_ms: time_boot_ms.
    Position q̂ + T p̂ + ½T²u and velocity p̂ + T u: the state the double integrator
    reaches after one period T (module doc).
    """
    at = at_rec[0]
    head = head_rec[0]
    period_s, z = head.period_s, head.z_m
    half_t2 = 0.5 * period_s * period_s
    scratch = np.empty(1, dtype=np.float32)
    for k in range(ids.shape[0]):
        i = ids[k]
        q, p, a = own_q[i], own_p[i], u[k]
        wire.write_uint(frames, k, at.time_boot_ms, 4, t_ms)
        wire.write_uint(frames, k, at.target_system, 1, np.int64(sysids[i]))
        wire.write_uint(frames, k, at.target_component, 1, head.target_component)
        wire.write_uint(frames, k, at.coordinate_frame, 1, head.coordinate_frame)
        wire.write_uint(frames, k, at.type_mask, 2, head.type_mask)
        x = q.real + period_s * p.real + half_t2 * a.real
        y = q.imag + period_s * p.imag + half_t2 * a.imag
        wire.write_f32(frames, k, at.x, x, scratch)
        wire.write_f32(frames, k, at.y, y, scratch)
        wire.write_f32(frames, k, at.z, z, scratch)
        wire.write_f32(frames, k, at.vx, p.real + period_s * a.real, scratch)
        wire.write_f32(frames, k, at.vy, p.imag + period_s * a.imag, scratch)
        wire.write_f32(frames, k, at.afx, a.real, scratch)
        wire.write_f32(frames, k, at.afy, a.imag, scratch)
        wire.write_ids(frames, k, counter[i], np.int64(sysids[i]), head.compid)
        counter[i] += 1


def beacon_fields(ids: np.ndarray, q: np.ndarray, p: np.ndarray, n_users: np.ndarray, t_us: int):
    """DEBUG_FLOAT_ARRAY fields of beacons: array_id = MAP id (uint16), data = x, y, vx, vy, N_u."""
    data = np.zeros((len(ids), DEBUG_FLOATS), dtype=np.float32)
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
        #: per MAP what it heard over the radio, only the MAPs it heard (`Knowledge`)
        self.known = empty_knowledge(n)
        self.centers = np.zeros((n, params.k), dtype=np.complex128)
        self.has_centers = np.zeros(n, dtype=bool)
        self.setpoint_seq = np.zeros(n, dtype=np.int64)
        self.beacon_seq = np.zeros(n, dtype=np.int64)
        self.heartbeats = np.zeros(n, dtype=np.int64)
        #: receiver · n + sender of each beacon stored since the last RXCOUNT report
        self._rx_keys: list[np.ndarray] = []
        self.sysids = sysid_of(np.arange(n)).astype(np.uint8)  # MAVLink system id per MAP
        #: frames refused, per link (`LINKS`) and machine reason (`stats["rejected"]`)
        self.rejected: dict[str, Counter[str]] = {link: Counter() for link in LINKS}
        self._header = record(
            SetpointHeader(
                target_component=AUTOPILOT_COMPID,
                coordinate_frame=mav.MAV_FRAME_LOCAL_NED,
                type_mask=SETPOINT_TYPE_MASK,
                compid=COMPANION_COMPID,
                period_s=float(self.period_s),
                z_m=-float(params.h),
            )
        )

    # ------------------------------------------------------------------ inputs

    def receive(self, batch: FrameBatch, link: np.ndarray) -> None:
        """Frames from the vehicles: telemetry and heartbeats; anything else is refused
        (counted)."""
        for msgid, rows in split_by_msgid(batch):
            sub, sub_link = (batch, link) if rows is None else (batch.select(rows), link[rows])
            if msgid == LOCAL_POSITION.msg_id:
                parsed = LOCAL_POSITION.parse(sub)
                self._refused(sub, parsed, self.on_telemetry(parsed, sub_link), LOCAL_POSITION)
            elif msgid == HEARTBEAT.msg_id:
                parsed = HEARTBEAT.parse(sub)
                self._refused(sub, parsed, self.on_heartbeat(parsed, sub_link), HEARTBEAT)
            else:
                no = np.zeros(len(sub), dtype=bool)
                count_reasons(self.rejected["controller"], refusal_reasons(sub, no, None))

    def _refused(self, batch: FrameBatch, parsed: ParsedBatch, accepted: np.ndarray, codec):
        """Count the vehicle-link frames not accepted: bad frames by framing reason, valid
        ones (from another system or component) as `wrong_target`."""
        if accepted.all():
            return
        reasons = refusal_reasons(batch, parsed.valid, codec)
        reasons = np.where(parsed.valid & ~accepted, WRONG_TARGET, reasons)
        count_reasons(self.rejected["controller"], reasons)

    def on_telemetry(self, parsed: ParsedBatch, link: np.ndarray) -> np.ndarray:
        """LOCAL_POSITION_NED from the vehicles on `link`: the MAPs' own state. Only the
        link's own autopilot is believed; returns which frames were."""
        return store_state_rows(
            parsed.valid, parsed.rows, parsed.payload_len, LOCAL_POSITION_AT,
            np.asarray(link, dtype=np.intp), self.own_q, self.own_p, self.has_telemetry,
            self.sysids, AUTOPILOT_COMPID,
        )  # fmt: skip

    def on_heartbeat(self, parsed: ParsedBatch, link: np.ndarray) -> np.ndarray:
        """Counts vehicle heartbeats (liveness of the vehicle link): valid ones from the
        link's own autopilot; returns which frames were."""
        link = np.asarray(link, dtype=np.intp)
        ours = (parsed.sysid == self.sysids[link]) & (parsed.compid == AUTOPILOT_COMPID)
        ok = parsed.valid & ours
        np.add.at(self.heartbeats, link[ok], 1)
        return ok

    def on_beacons(
        self, parsed: ParsedBatch, frame: np.ndarray, receiver: np.ndarray, t_us: int
    ) -> None:
        """Store delivered beacons (copy n: frame[n] reached MAP receiver[n]) in the
        receivers' knowledge, keyed by the MAP id each carries. Delivered copies of frames
        that are no beacon or not from the MAP they name are counted as refused (radio)."""
        frame = np.asarray(frame, dtype=np.intp)
        receiver = np.asarray(receiver, dtype=np.intp)
        self._make_room(heard_room(self.known.count, receiver))
        sender_of, verdict = store_beacons(
            parsed.valid, parsed.rows, parsed.payload_len, DEBUG_ARRAY_AT, _BEACON_NAME10,
            frame, receiver, self.known, t_us, COMPANION_COMPID,
        )  # fmt: skip
        stored = sender_of[frame] >= 0
        if stored.any():
            self._rx_keys.append(receiver[stored] * self.n + sender_of[frame[stored]])
        if (verdict > BEACON_INVALID).any():
            reasons = np.asarray(_BEACON_REASONS)[verdict]
            copies = np.bincount(frame, minlength=len(verdict))
            count_reasons(self.rejected["radio"], reasons, copies)

    def _make_room(self, slots: int) -> None:
        """Grow the knowledge rows (doubling) until each has `slots` slots."""
        width = old = self.known.cols.shape[1]
        while width < slots:
            width *= 2
        if width > old:
            grown = empty_knowledge(self.n, width)
            for field, a in zip(Knowledge._fields, self.known, strict=True):
                b = getattr(grown, field)
                if a.ndim == 2:
                    b[:, :old] = a
                else:
                    b[:] = a
            self.known = grown

    def load_knowledge(self, kq, kp, knu, heard_us) -> None:
        """Set every MAP's knowledge from L×L tables (row i: what MAP i heard of column j;
        heard_us ≤ NEVER_US: never heard), as tests write it by hand."""
        rows, cols = np.nonzero(np.asarray(heard_us) > NEVER_US)
        count = np.bincount(rows, minlength=self.n).astype(np.int64)
        known = empty_knowledge(self.n, max(HEARD_SLOTS, int(count.max(initial=0))))
        rank = np.arange(len(rows)) - np.repeat(np.cumsum(count) - count, count)
        known.cols[rows, rank] = cols
        known.count[:] = count
        for field, table in (("q", kq), ("p", kp), ("nu", knu), ("heard_us", heard_us)):
            getattr(known, field)[rows, rank] = np.asarray(table)[rows, cols]
        self.known = known

    def knowledge_tables(self) -> KnowledgeTables:
        """The listed knowledge as L×L tables (kq, kp, knu, heard_us; NEVER_US and zeros
        where not listed): for small swarms and tests."""
        k, n = self.known, self.n
        rows = np.repeat(np.arange(n), k.count)
        slots = np.arange(len(rows)) - np.repeat(np.cumsum(k.count) - k.count, k.count)
        cols = k.cols[rows, slots]
        kq, kp = np.zeros((n, n), np.complex128), np.zeros((n, n), np.complex128)
        knu, heard_us = np.zeros((n, n)), np.full((n, n), NEVER_US, np.int64)
        for table, values in ((kq, k.q), (kp, k.p), (knu, k.nu), (heard_us, k.heard_us)):
            table[rows, cols] = values[rows, slots]
        return KnowledgeTables(kq, kp, knu, heard_us)

    def rx_counts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(receiver, sender, count) of the beacons stored since the last report, sorted
        by receiver, then sender."""
        keys = np.concatenate(self._rx_keys) if self._rx_keys else np.zeros(0, np.int64)
        self._rx_keys = [keys] if len(keys) else []
        keys, counts = np.unique(keys, return_counts=True)
        receiver, sender = np.divmod(keys, self.n)
        return receiver, sender, counts

    def receive_centers(self, batch: FrameBatch, receivers: np.ndarray) -> None:
        """A CENTERS broadcast (one frame) that reached `receivers`: stored there if it is
        valid centres from the ground station, else each copy counted as refused."""
        parsed = DEBUG_ARRAY.parse(batch)
        reasons = self._centre_reasons(batch, parsed)
        if reasons[0] == "":
            self.on_centers(parsed, receivers)
        else:
            count_reasons(self.rejected["ground"], reasons[:1], np.array([len(receivers)]))

    def receive_center_copies(self, batch: FrameBatch, receivers: np.ndarray) -> None:
        """Copies of CENTERS frames, frame k to MAP receivers[k] (damaged on the way in):
        each stored if still acceptable, else counted as refused."""
        parsed = DEBUG_ARRAY.parse(batch)
        reasons = self._centre_reasons(batch, parsed)
        count_reasons(self.rejected["ground"], reasons)
        for k in np.flatnonzero(reasons == "").tolist():  # damage that left a good frame
            self.on_centers(DEBUG_ARRAY.parse(batch.select([k])), receivers[k : k + 1])

    def _centre_reasons(self, batch: FrameBatch, parsed: ParsedBatch) -> np.ndarray:
        """Why each frame is not acceptable centres ("" if it is): a bad frame, not from
        the ground station, or not a CENTERS frame of at most K centres."""
        f = parsed.fields
        reasons = refusal_reasons(batch, parsed.valid, DEBUG_ARRAY)
        ours = (parsed.sysid == GCS_SYSID) & (parsed.compid == GCS_COMPID)
        content = (f["name"] == CENTERS_NAME) & (f["array_id"] <= self.centers.shape[1])
        reasons = np.where(parsed.valid & ~content, BAD_CONTENT, reasons)
        return np.where(parsed.valid & ~ours, WRONG_TARGET, reasons)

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
        frames = DEBUG_ARRAY.template_rows(len(ids))
        pack_beacons(
            frames, DEBUG_ARRAY_AT, np.asarray(ids, dtype=np.intp), self.own_q,
            self.own_p, self.own_users, int(t_us), _BEACON_NAME10, self.sysids,
            self.beacon_seq, COMPANION_COMPID,
        )  # fmt: skip
        return DEBUG_ARRAY.finish_rows(frames)

    def heartbeat(self, ids: np.ndarray) -> FrameBatch:
        """HEARTBEAT of the companion computers of MAPs ids (component 191)."""
        seq = self.setpoint_seq[ids] & 0xFF
        self.setpoint_seq[ids] += 1
        return HEARTBEAT.pack(
            COMPANION_HEARTBEAT, sysid=self.sysids[ids], compid=COMPANION_COMPID, seq=seq
        )

    def rx_reports(self, ids: np.ndarray, t_us: int) -> tuple[FrameBatch, np.ndarray]:
        """RXCOUNT reports of MAPs ids (ascending): beacons received per sender since the
        last report, and the receiving MAP of each frame (its owner, for the tlog's network).

        DEBUG_FLOAT_ARRAY named `RXCOUNT`, array_id = the receiving MAP, data = (sender id,
        count) pairs, 29 per frame. They exist so a tlog records who heard whom; they go
        to the log only and change nothing in the simulation.
        """
        receiver, sender, counts = self.rx_counts()
        mine = np.isin(receiver, ids)  # the others keep their counts for a later report
        rest = receiver[~mine] * self.n + sender[~mine]
        self._rx_keys = [np.repeat(rest, counts[~mine])] if len(rest) else []
        receiver, sender, counts = receiver[mine], sender[mine], counts[mine]
        r = np.searchsorted(ids, receiver)
        starts = np.flatnonzero(np.r_[True, r[1:] != r[:-1]]) if len(r) else np.zeros(0, int)
        rank = np.arange(len(r)) - np.repeat(starts, np.diff(np.r_[starts, len(r)]))
        stride = self.n + 1
        key = r * stride + rank // RX_PAIRS
        # every MAP reports, an empty frame meaning "heard nobody"
        frames, frame_of = np.unique(np.r_[key, np.arange(len(ids)) * stride], return_inverse=True)
        data = np.zeros((len(frames), DEBUG_FLOATS), dtype=np.float32)
        slot = 2 * (rank % RX_PAIRS)
        data[frame_of[: len(r)], slot] = sender
        data[frame_of[: len(r)], slot + 1] = counts
        owner = ids[frames // stride]
        fields = {"time_usec": t_us, "name": RX_NAME, "array_id": owner, "data": data}
        return DEBUG_ARRAY.pack(fields, sysid=sysid_of(owner), compid=COMPANION_COMPID), owner

    def ready(self, ids: np.ndarray) -> np.ndarray:
        """The MAPs among ids that can act: they have telemetry and centres."""
        return ids[self.has_telemetry[ids] & self.has_centers[ids]]

    def control(self, ids: np.ndarray, t_us: int) -> np.ndarray:
        """u (complex) of MAPs ids from their own knowledge — one compiled call.

        Every fresh entry but a MAP's own column is a neighbour candidate; only the heard
        lists are visited, and their expired entries dropped (t_us must not go back).
        """
        k = self.known
        centers = self.centers.view(np.float64).reshape(self.n, -1, 2)
        return control_heard(
            ids, k.cols, k.count, k.floor_us, k.heard_us, t_us - self.timeout_us, k.q, k.p,
            k.nu, self.own_q, self.own_p, centers, self.params.law_record,
        )  # fmt: skip

    def setpoints(self, ids: np.ndarray, u: np.ndarray, t_us: int) -> FrameBatch:
        """SET_POSITION_TARGET_LOCAL_NED frames carrying u (mapping in the module doc)."""
        T = self.period_s
        t_ms = (t_us + round(T * 1e6)) // 1000
        check_uint32("time_boot_ms", t_ms)
        frames = SETPOINT.template_rows(len(ids))
        pack_setpoints(
            frames, SETPOINT_AT, self._header, t_ms, self.own_q, self.own_p, u, ids,
            self.sysids, self.setpoint_seq,
        )  # fmt: skip
        return SETPOINT.finish_rows(frames)


def centers_fields(centers: np.ndarray, t_us: int) -> dict:
    """DEBUG_FLOAT_ARRAY fields of a CENTERS frame: array_id = K, data = x0, y0, x1, y1…"""
    data = np.zeros((1, DEBUG_FLOATS), dtype=np.float32)
    flat = np.asarray(centers, dtype=np.float64).reshape(-1)
    data[0, : len(flat)] = flat
    return {"time_usec": t_us, "name": CENTERS_NAME, "array_id": len(centers), "data": data}
