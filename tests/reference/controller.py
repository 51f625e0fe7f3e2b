"""numpy reference of the MAP controllers' compiled loops (law, setpoints, beacons)."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.codec import FrameBatch, ParsedBatch
from cosim.mavlink.messages import (
    AUTOPILOT_COMPID,
    BEACON_NAME,
    COMPANION_COMPID,
    DEBUG_ARRAY,
    SETPOINT,
    SETPOINT_TYPE_MASK,
)
from cosim.sim.beacons import beacon_fields
from cosim.sim.controller import ControllerBank
from cosim.sim.knowledge import NEVER_US, KnowledgeTables
from tests.reference.law import pair_accel_c, sum_by_row


class Dense:
    """The MAPs' knowledge as dense L×L tables: the semantics the sparse store keeps."""

    def __init__(self, n: int) -> None:
        self.kq = np.zeros((n, n), dtype=np.complex128)
        self.kp = np.zeros((n, n), dtype=np.complex128)
        self.knu = np.zeros((n, n))
        self.heard_us = np.full((n, n), NEVER_US, dtype=np.int64)
        self.rx_count = np.zeros((n, n), dtype=np.int64)

    def tables(self) -> KnowledgeTables:
        return KnowledgeTables(self.kq, self.kp, self.knu, self.heard_us)


def control(bank: ControllerBank, ids: np.ndarray, t_us: int, known=None) -> np.ndarray:
    """u of MAPs ids from dense knowledge tables (`known`, default the bank's own as
    tables) and the bank's own states (`ControllerBank.control`)."""
    prm, n = bank.params, bank.n
    known = bank.knowledge_tables() if known is None else known
    heard = known.heard_us if len(ids) == n else known.heard_us[ids]
    row, j = np.divmod(np.flatnonzero(heard >= t_us - bank.timeout_us), n)
    i = ids[row]
    own = i == j
    if own.any():
        row, i, j = row[~own], i[~own], j[~own]
    lin = i * n + j
    dq = known.kq.ravel().take(lin) - bank.own_q.take(i)
    dp = known.kp.ravel().take(lin) - bank.own_p.take(i)
    neighbor = dq.real * dq.real + dq.imag * dq.imag <= prm.r * prm.r
    pair = pair_accel_c(dq, dp, known.knu.ravel().take(lin), neighbor, prm)
    sel = slice(None) if len(ids) == n else ids
    q, p, centers = bank.own_q[sel], bank.own_p[sel], bank.centers[sel]
    diff = q[:, None] - centers
    nearest = np.argmin(diff.real * diff.real + diff.imag * diff.imag, axis=1)
    goal = centers.ravel().take(np.arange(len(nearest)) * centers.shape[1] + nearest)
    nav = prm.c1 * (goal - q) - prm.c2 * p
    return sum_by_row(row, pair, len(ids)) + nav


def setpoints(bank: ControllerBank, ids: np.ndarray, u: np.ndarray, t_us: int) -> FrameBatch:
    """`ControllerBank.setpoints` through the general codec's pack."""
    T = bank.period_s
    t_ms = (t_us + round(T * 1e6)) // 1000
    seq = bank.setpoint_seq[ids] & 0xFF
    bank.setpoint_seq[ids] += 1
    q, p = bank.own_q[ids], bank.own_p[ids]
    pos, vel = q + T * p + 0.5 * T * T * u, p + T * u
    sysids = bank.sysids[ids]
    fields = {
        "time_boot_ms": t_ms,
        "target_system": sysids,
        "target_component": AUTOPILOT_COMPID,
        "coordinate_frame": mav.MAV_FRAME_LOCAL_NED,
        "type_mask": SETPOINT_TYPE_MASK,
        "x": pos.real,
        "y": pos.imag,
        "z": -bank.params.h,
        "vx": vel.real,
        "vy": vel.imag,
        "afx": u.real,
        "afy": u.imag,
    }
    return SETPOINT.pack(fields, sysid=sysids, compid=COMPANION_COMPID, seq=seq)


def beacons(bank: ControllerBank, ids: np.ndarray, t_us: int) -> FrameBatch:
    """`ControllerBank.beacons` through the general codec's pack."""
    seq = bank.beacon_seq[ids] & 0xFF
    bank.beacon_seq[ids] += 1
    fields = beacon_fields(ids, bank.own_q[ids], bank.own_p[ids], bank.own_users[ids], t_us)
    return DEBUG_ARRAY.pack(fields, sysid=bank.sysids[ids], compid=COMPANION_COMPID, seq=seq)


def on_beacons(dense: Dense, parsed: ParsedBatch, frame, receiver, t_us: int) -> None:
    """`ControllerBank.on_beacons` into dense tables, from the parsed field views."""
    f = parsed.fields
    n = dense.kq.shape[0]
    is_beacon = parsed.valid & (f["name"] == BEACON_NAME) & (f["array_id"] < n)
    keep = is_beacon[frame]
    k, rid = np.asarray(frame)[keep], np.asarray(receiver)[keep]
    if len(k) == 0:
        return
    sender = f["array_id"][k].astype(np.intp)
    data = f["data"][k].astype(np.float64)
    dense.kq[rid, sender] = data[:, 0] + 1j * data[:, 1]
    dense.kp[rid, sender] = data[:, 2] + 1j * data[:, 3]
    dense.knu[rid, sender] = data[:, 4]
    dense.heard_us[rid, sender] = t_us
    np.add.at(dense.rx_count, (rid, sender), 1)
