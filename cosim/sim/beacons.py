"""Beacons: the MAP state each controller broadcasts over the radio, and their storing.

A beacon is a `DEBUG_FLOAT_ARRAY` named `BEACON` from a MAP's companion computer:
array_id = MAP id, data = x, y, vx, vy, N_u; with `centers = "consensus"` also data[5] =
epoch number (epoch + 1) and data[6 : 6 + 3k] = the MAP's running totals
(`cosim.swarm.consensus`). Delivered copies go into the receivers'
`Knowledge` (what each MAP heard); the frames are packed and read by compiled loops
straight from the frame bytes.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from cosim.core.jit import jit
from cosim.mavlink import wire
from cosim.mavlink.messages import BEACON_NAME, DEBUG_FLOATS, MAX_SYSID, name10
from cosim.sim.knowledge import heard_slot
from cosim.sim.refusals import BAD_CONTENT
from cosim.vehicles.transport import WRONG_TARGET, count_reasons

BEACON_NAME10 = name10(BEACON_NAME)
#: `store_beacons` verdicts: stored (or not delivered), invalid, no beacon, wrong sender
BEACON_OK, BEACON_INVALID, BEACON_CONTENT, BEACON_SENDER = range(4)
#: refusal reason per verdict ("": not counted here)
BEACON_REASONS = ("", "", BAD_CONTENT, WRONG_TARGET)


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
def beacon_values(rows, payload_len, at_rec, sender_of):
    """data[0:5] (x, y, vx, vy, N_u; float32 → float64) of the frames that carry a MAP
    id (sender_of ≥ 0), zeros for the others."""
    at = at_rec[0]
    scratch = np.empty(1, dtype=np.uint32)
    v = np.zeros((sender_of.shape[0], 5))
    for k in range(sender_of.shape[0]):
        if sender_of[k] >= 0:
            for c in range(5):
                v[k, c] = wire.read_f32(rows, k, payload_len, at.data + 4 * c, scratch)
    return v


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
    n = known.count.shape[0]
    sender_of, verdict = beacon_verdicts(valid, rows, payload_len, at_rec, name, n, compid)
    v = beacon_values(rows, payload_len, at_rec, sender_of)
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
def beacon_consensus(rows, payload_len, at_rec, sender_of, first, width):
    """Of the frames that carry a MAP id: the position (data[0:2]), the epoch number
    (data[first]; 0: none) and the `width` running totals after it (float32 → float64)."""
    at = at_rec[0]
    scratch = np.empty(1, dtype=np.uint32)
    n = sender_of.shape[0]
    xy = np.zeros((n, 2))
    epoch_no = np.zeros(n)
    totals = np.zeros((n, width))
    for k in range(n):
        if sender_of[k] >= 0:
            for c in range(2):
                xy[k, c] = wire.read_f32(rows, k, payload_len, at.data + 4 * c, scratch)
            epoch_no[k] = wire.read_f32(rows, k, payload_len, at.data + 4 * first, scratch)
            for c in range(width):
                off = at.data + 4 * (first + 1 + c)
                totals[k, c] = wire.read_f32(rows, k, payload_len, off, scratch)
    return xy, epoch_no, totals


@jit
def write_consensus(frames, at_rec, first, epoch_no, totals):
    """Write the epoch number and running totals of frame k at data[first], data[first + 1:]."""
    at = at_rec[0]
    scratch = np.empty(1, dtype=np.float32)
    for k in range(frames.shape[0]):
        wire.write_f32(frames, k, at.data + 4 * first, epoch_no[k], scratch)
        for c in range(totals.shape[1]):
            wire.write_f32(frames, k, at.data + 4 * (first + 1 + c), totals[k, c], scratch)


def count_beacon_refusals(counter: Counter[str], verdict: np.ndarray, frame: np.ndarray) -> None:
    """Count each delivered copy (frame[n]) of a frame that is no beacon or not from the
    MAP it names, by reason; invalid frames are the radio medium's to count."""
    if (verdict > BEACON_INVALID).any():
        reasons = np.asarray(BEACON_REASONS)[verdict]
        copies = np.bincount(frame, minlength=len(verdict))
        count_reasons(counter, reasons, copies)


@jit
def pack_beacons(frames, at_rec, ids, own_q, own_p, own_users, t_us, name, sysids, counter, compid):
    """Write the beacon DEBUG_FLOAT_ARRAY fields (`beacon_fields`) and ids of MAPs ids
    into template frames (each frame's seq its sender's `counter`, then counted); at: the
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


def beacon_fields(ids: np.ndarray, q: np.ndarray, p: np.ndarray, n_users: np.ndarray, t_us: int):
    """DEBUG_FLOAT_ARRAY fields of beacons: array_id = MAP id (uint16), data = x, y, vx, vy, N_u."""
    data = np.zeros((len(ids), DEBUG_FLOATS), dtype=np.float32)
    data[:, 0], data[:, 1] = q.real, q.imag
    data[:, 2], data[:, 3] = p.real, p.imag
    data[:, 4] = n_users
    return {"time_usec": t_us, "name": BEACON_NAME, "array_id": ids, "data": data}
