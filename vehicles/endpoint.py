"""The MAVLink side of the simulated vehicles, for the whole fleet at once.

Each vehicle i is system `sysids[i]`, component 1 (the autopilot) on its own
point-to-point link. It accepts SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED
honouring type_mask (a set bit means ignore: 1/2/4 position, 8/16/32 velocity,
64/128/256 acceleration), refuses force setpoints (512) and other frames with a
counted, logged refusal, and emits HEARTBEAT and LOCAL_POSITION_NED. Frames arrive
and leave as `FrameBatch`es through an injected transport; the codec is the batched
one, byte-identical to pymavlink. No controller logic lives here.
"""

from __future__ import annotations

import logging
from collections import Counter

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavcodec import BatchCodec, FrameBatch, frame_msgids, uniform_width
from vehicles import kernels
from vehicles.dynamics import Setpoints

log = logging.getLogger(__name__)

AUTOPILOT_COMPID = 1
FORCE_BIT = 512
_POS_BITS = np.array([1, 2], dtype=np.uint16)  # type_mask bits of x, y (set = ignore)
_VEL_BITS = np.array([8, 16], dtype=np.uint16)
_ACC_BITS = np.array([64, 128], dtype=np.uint16)
MAX_LOGGED_REFUSALS = 5
_CHECK_CONSTS = np.array([AUTOPILOT_COMPID, mav.MAV_FRAME_LOCAL_NED, FORCE_BIT], dtype=np.int64)

SETPOINT = BatchCodec(mav.MAVLink_set_position_target_local_ned_message)
LOCAL_POSITION = BatchCodec(mav.MAVLink_local_position_ned_message)
HEARTBEAT = BatchCodec(mav.MAVLink_heartbeat_message)
_SETPOINT_OFFSETS = SETPOINT.offsets_of(kernels.SETPOINT_FIELDS)
_TELEMETRY_OFFSETS = LOCAL_POSITION.offsets_of(kernels.LOCAL_POSITION_FIELDS)

#: HEARTBEAT of a flying, guided quadrotor with a generic autopilot.
HEARTBEAT_FIELDS = {
    "type": mav.MAV_TYPE_QUADROTOR,
    "autopilot": mav.MAV_AUTOPILOT_GENERIC,
    "base_mode": mav.MAV_MODE_FLAG_GUIDED_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED,
    "custom_mode": 0,
    "system_status": mav.MAV_STATE_ACTIVE,
    "mavlink_version": 3,
}


def split_by_msgid(batch: FrameBatch) -> list[tuple[int, np.ndarray | None]]:
    """(msgid, rows) groups of a batch in msgid order; rows is None for a one-type batch.

    The common case — frames of one length and one type, as a sender batches them —
    is recognised on a strided view of the msgid bytes, without a per-frame decode
    (the parser still checks every frame's magic, length, msgid and CRC).
    """
    n = len(batch)
    if n == 0:
        return []
    width = uniform_width(batch)  # cached: the parser reuses it
    if width >= 12:
        start = int(batch.offsets[0])
        head = batch.buf[start : start + n * width].reshape(n, width)[:, 7:10].tobytes()
        if head == head[:3] * n:  # every frame's 3 msgid bytes equal the first's
            return [(int.from_bytes(head[:3], "little"), None)]
    ids = frame_msgids(batch)
    return [(int(m), np.flatnonzero(ids == m)) for m in np.unique(ids)]


def check_uint32(name: str, value: int) -> None:
    """Raise like the codec's cast does for a value a uint32 field cannot hold."""
    if not 0 <= value <= 0xFFFF_FFFF:
        raise OverflowError(f"{name} = {value} does not fit a uint32 field")


def sysid_of(index: np.ndarray | int) -> np.ndarray | int:
    """MAVLink system id of vehicle `index`: 1–254 (ids repeat beyond 254 vehicles;
    each vehicle link is point-to-point, so only tlog readers must care)."""
    return np.asarray(index) % 254 + 1


class FleetEndpoint:
    """Parses setpoint frames into `Setpoints`, packs telemetry; counts everything."""

    def __init__(self, n: int, altitude_m: float) -> None:
        self.n = n
        self.altitude_m = altitude_m
        self.sysids = sysid_of(np.arange(n)).astype(np.uint8)
        self.setpoints = Setpoints(n)
        self.tx_seq = np.zeros(n, dtype=np.int64)
        self.counters: Counter[str] = Counter()
        self.refusals: list[dict] = []  # every refusal, drained into the run's events
        #: check and store setpoints in compiled loops, else the numpy reference
        self.compiled = True

    def receive(self, batch: FrameBatch, link: np.ndarray, t_s: float) -> None:
        """Frames from the companions: setpoints are applied, heartbeats counted, the rest
        refused (counted and logged like any refusal)."""
        for msgid, rows in split_by_msgid(batch):
            sub, sub_link = (batch, link) if rows is None else (batch.select(rows), link[rows])
            if msgid == SETPOINT.msg_id:
                self.receive_setpoints(sub, sub_link, t_s)
            elif msgid == HEARTBEAT.msg_id:
                self.counters["companion_heartbeats"] += len(sub)
            else:
                self._refuse(f"unsupported message id {msgid}", sub_link, t_s)

    def receive_setpoints(self, batch: FrameBatch, link: np.ndarray, t_s: float) -> np.ndarray:
        """Apply the valid setpoints that arrived on the links `link`; returns accepted mask."""
        parsed = SETPOINT.parse(batch)
        f = parsed.fields
        self.counters["setpoint_frames"] += len(batch)
        if self.compiled:
            return self._receive_compiled(parsed, np.asarray(link, dtype=np.intp), t_s)
        reasons = self._refusal_reasons(parsed, link)
        refused = np.zeros(len(batch), dtype=bool)
        for reason, bad in reasons.items():
            new = bad & ~refused
            if new.any():
                self._refuse(reason, link[new], t_s)
            refused |= bad
        ok = ~refused
        self._apply(f, link[ok], ok)
        self.counters["setpoints_accepted"] += int(np.count_nonzero(ok))
        return ok

    def _receive_compiled(self, parsed, link: np.ndarray, t_s: float) -> np.ndarray:
        """Checks and stores of `receive_setpoints` in one compiled pass over the frame
        bytes (same outcome as the numpy reference)."""
        sp = self.setpoints
        verdict = kernels.receive_setpoint_rows(
            parsed.valid, parsed.rows, parsed.payload_len, _SETPOINT_OFFSETS, link,
            self.sysids, _CHECK_CONSTS, sp.pos, sp.vel, sp.acc, sp.use, sp.t_target_s,
        )  # fmt: skip
        accepted = len(verdict) - int(np.count_nonzero(verdict))
        if accepted < len(verdict):
            for code, reason in enumerate(kernels.VERDICTS, start=1):
                bad = verdict == code
                if bad.any():
                    self._refuse(reason, link[bad], t_s)
        self.counters["setpoints_accepted"] += accepted
        return verdict == 0

    def _refusal_reasons(self, parsed, link: np.ndarray) -> dict[str, np.ndarray]:
        """Why each frame is refused, by reason (checked in this order); {} if none is."""
        f = parsed.fields
        target_sys, target_comp = f["target_system"], f["target_component"]
        checks = {
            "bad frame or checksum": ~parsed.valid,
            "wrong target system": (target_sys != self.sysids[link]) & (target_sys != 0),
            "wrong target component": (target_comp != AUTOPILOT_COMPID) & (target_comp != 0),
            "frame other than MAV_FRAME_LOCAL_NED": f["coordinate_frame"]
            != mav.MAV_FRAME_LOCAL_NED,
            "force setpoint (type_mask 512)": (f["type_mask"] & FORCE_BIT) != 0,
        }
        any_bad = np.logical_or.reduce(list(checks.values()))
        return checks if any_bad.any() else {}

    def _refuse(self, reason: str, vehicles: np.ndarray, t_s: float) -> None:
        """Count a refusal and log the first few of them."""
        total = self.counters["setpoints_refused"]
        self.counters["setpoints_refused"] += len(vehicles)
        self.counters[f"refused: {reason}"] += len(vehicles)
        if total < MAX_LOGGED_REFUSALS:
            ids = ", ".join(str(int(v)) for v in vehicles[:5])
            log.warning("t=%.3f s: vehicle(s) %s refused a setpoint: %s", t_s, ids, reason)
        self.refusals.append(
            {"t_s": t_s, "kind": "refused", "reason": reason, "vehicles": vehicles.tolist()}
        )

    def _apply(self, f: dict[str, np.ndarray], vehicles, ok: np.ndarray) -> None:
        """Store accepted setpoints (frame x north, y east → model x, y)."""
        if not ok.all():
            f = {k: v[ok] for k, v in f.items()}
        if len(vehicles) == self.n and (vehicles == np.arange(self.n)).all():
            vehicles = slice(None)  # the common case: every vehicle, assigned as views
        sp = self.setpoints
        for dst, (kx, ky) in (
            (sp.pos, ("x", "y")),
            (sp.vel, ("vx", "vy")),
            (sp.acc, ("afx", "afy")),
        ):
            dst[vehicles, 0] = f[kx]
            dst[vehicles, 1] = f[ky]
        mask = f["type_mask"][:, None]
        sp.use_pos[vehicles] = (mask & _POS_BITS) == 0
        sp.use_vel[vehicles] = (mask & _VEL_BITS) == 0
        sp.use_acc[vehicles] = (mask & _ACC_BITS) == 0
        sp.t_target_s[vehicles] = f["time_boot_ms"] * 1e-3

    def _next_seq(self, idx: np.ndarray) -> np.ndarray:
        seq = self.tx_seq[idx] & 0xFF
        self.tx_seq[idx] += 1
        return seq

    def telemetry(self, q: np.ndarray, p: np.ndarray, idx: np.ndarray, t_ms: int) -> FrameBatch:
        """LOCAL_POSITION_NED of vehicles idx (z = −h, vz = 0)."""
        self.counters["telemetry_frames"] += len(idx)
        if self.compiled:
            check_uint32("time_boot_ms", t_ms)
            frames = LOCAL_POSITION.template_rows(len(idx))
            kernels.pack_local_position(
                frames, _TELEMETRY_OFFSETS, q, p, np.asarray(idx, dtype=np.intp), int(t_ms),
                -float(self.altitude_m), self.sysids, self.tx_seq, AUTOPILOT_COMPID,
            )  # fmt: skip
            return LOCAL_POSITION.finish_rows(frames)
        fields = {
            "time_boot_ms": t_ms,
            "x": q[idx, 0],
            "y": q[idx, 1],
            "z": -self.altitude_m,
            "vx": p[idx, 0],
            "vy": p[idx, 1],
        }
        return LOCAL_POSITION.pack(
            fields, sysid=self.sysids[idx], compid=AUTOPILOT_COMPID, seq=self._next_seq(idx)
        )

    def heartbeat(self, idx: np.ndarray) -> FrameBatch:
        """HEARTBEAT of vehicles idx."""
        self.counters["heartbeat_frames"] += len(idx)
        return HEARTBEAT.pack(
            HEARTBEAT_FIELDS,
            sysid=self.sysids[idx],
            compid=AUTOPILOT_COMPID,
            seq=self._next_seq(idx),
        )
