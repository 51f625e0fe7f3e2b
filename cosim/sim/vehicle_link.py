"""A MAP controller's link to its own vehicle: telemetry in, setpoints out.

Telemetry (LOCAL_POSITION_NED) from the link's own autopilot gives the MAP its state
(q̂, p̂). Setpoint mapping from u_i: SET_POSITION_TARGET_LOCAL_NED carries the state the
double integrator reaches at the end of the control period T — position
q̂ + T p̂ + ½T²u, velocity p̂ + T u — with `time_boot_ms` = that instant, and u as
acceleration feed-forward (type_mask 0xC00: yaw and yaw rate ignored; position,
velocity and acceleration used). Both are read and written by compiled loops straight
from the frame bytes.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange
from pymavlink.dialects.v20 import common as mav

from cosim.core.jit import jit, record
from cosim.core.threads import ROW_BLOCK, parallel_jit
from cosim.mavlink import wire
from cosim.mavlink.messages import AUTOPILOT_COMPID, COMPANION_COMPID, SETPOINT_TYPE_MASK
from cosim.mavlink.wire import PARALLEL_FRAMES


class SetpointHeader(NamedTuple):
    """What every setpoint frame of a MAP controller shares (`pack_setpoints`)."""

    target_component: int
    coordinate_frame: int
    type_mask: int
    compid: int  # the sender's (companion) component id
    period_s: float  # control period T
    z_m: float  # NED z = −h


def setpoint_header(period_s: float, h_m: float) -> np.ndarray:
    """The `SetpointHeader` record of controllers with control period T = period_s
    flying at height h_m: to the autopilot, in LOCAL_NED, from the companion."""
    return record(
        SetpointHeader(
            target_component=AUTOPILOT_COMPID,
            coordinate_frame=mav.MAV_FRAME_LOCAL_NED,
            type_mask=SETPOINT_TYPE_MASK,
            compid=COMPANION_COMPID,
            period_s=float(period_s),
            z_m=-float(h_m),
        )
    )


def setpoint_time_ms(t_us: int, period_s: float) -> int:
    """`time_boot_ms` of setpoints sent at t_us: the end of the control period."""
    return (t_us + round(period_s * 1e6)) // 1000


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


@parallel_jit(min_items=PARALLEL_FRAMES)
def pack_setpoints(frames, at_rec, head_rec, t_ms, own_q, own_p, u, ids, sysids, counter):
    """Write SET_POSITION_TARGET_LOCAL_NED fields and ids into template frames; each
    frame's seq is its sender's counter (mod 256), then counted.

    at: the message's `SetpointLayout`; head: the `SetpointHeader`; t_ms: time_boot_ms.
    Position q̂ + T p̂ + ½T²u and velocity p̂ + T u: the state the double integrator
    reaches after one period T (module doc). The senders (distinct) in blocks of
    ROW_BLOCK frames, one block per thread at a time.
    """
    n = ids.shape[0]
    for b in prange((n + ROW_BLOCK - 1) // ROW_BLOCK):
        _setpoint_rows(frames, at_rec, head_rec, t_ms, own_q, own_p, u, ids, sysids, counter,
                       b * ROW_BLOCK, min(n, (b + 1) * ROW_BLOCK))  # fmt: skip


@jit
def _setpoint_rows(frames, at_rec, head_rec, t_ms, own_q, own_p, u, ids, sysids, counter, k0, k1):
    """`pack_setpoints` of frames k0..k1."""
    at = at_rec[0]
    head = head_rec[0]
    period_s, z = head.period_s, head.z_m
    half_t2 = 0.5 * period_s * period_s
    scratch = np.empty(1, dtype=np.float32)
    for k in range(k0, k1):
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
