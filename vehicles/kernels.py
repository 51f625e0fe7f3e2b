"""Compiled per-vehicle loops (numba) of the setpoint path and the autopilot model.

Each loop does the same floating-point operations in the same order as the numpy code
it stands in for (`FleetEndpoint._refusal_reasons` / `_apply`, `AutopilotDynamics`),
which stays as the tests' reference: results are bit-identical.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from cosim import codec_jit

_jit = nb.njit(cache=True, nogil=True)

#: verdict codes of `receive_setpoint_rows`, in the order the checks run (0: accepted)
VERDICTS = (
    "bad frame or checksum",
    "wrong target system",
    "wrong target component",
    "frame other than MAV_FRAME_LOCAL_NED",
    "force setpoint (type_mask 512)",
)


@_jit
def _limit(x, y, limit):
    """(x, y) scaled back onto norm `limit` if longer, as `dynamics._limit_norm`."""
    norm = math.sqrt(x * x + y * y)
    if norm > limit:
        s = limit / norm
        return x * s, y * s
    return x, y


@_jit
def autopilot_step(q, p, sp_pos, sp_vel, sp_acc, use, t_target, accel, idx, gust, cfg):
    """`AutopilotDynamics.step` for the vehicles idx (gust: (len(idx), 2) or empty).

    cfg = (t_s, dt_s, kp, kv, blend, max_accel, max_speed).
    """
    t_s, dt_s, kp, kv, blend = cfg[0], cfg[1], cfg[2], cfg[3], cfg[4]
    max_accel, max_speed = cfg[5], cfg[6]
    full = True  # every axis of every vehicle uses all three: the controller's setpoints
    for v in idx:
        for ax in range(2):
            full = full and use[0, v, ax] and use[1, v, ax] and use[2, v, ax]
    cmd = np.empty(2)
    for k in range(idx.shape[0]):
        v = idx[k]
        tau = t_s - t_target[v]
        for ax in range(2):
            acc, vel, pos = sp_acc[v, ax], sp_vel[v, ax], sp_pos[v, ax]
            if full:
                x_ref = pos + (vel + 0.5 * acc * tau) * tau
                cmd[ax] = acc + kp * (x_ref - q[v, ax]) + kv * (vel + acc * tau - p[v, ax])
                continue
            use_pos, use_vel, use_acc = use[0, v, ax], use[1, v, ax], use[2, v, ax]
            ff = acc if use_acc else 0.0
            v_ref = vel + ff * tau
            x_ref = pos + (vel * tau if use_vel else 0.0) + 0.5 * ff * tau * tau
            c = ff + (kp * (x_ref - q[v, ax]) if use_pos else 0.0)
            damp_to = v_ref if use_vel else 0.0
            cmd[ax] = c + (kv * (damp_to - p[v, ax]) if use_vel or use_pos else 0.0)
        cx, cy = _limit(cmd[0], cmd[1], max_accel)
        ax_ = accel[v, 0] + blend * (cx - accel[v, 0])
        ay_ = accel[v, 1] + blend * (cy - accel[v, 1])
        accel[v, 0], accel[v, 1] = ax_, ay_
        if gust.shape[0]:
            ax_, ay_ = ax_ + gust[k, 0], ay_ + gust[k, 1]
        px, py = _limit(p[v, 0] + dt_s * ax_, p[v, 1] + dt_s * ay_, max_speed)
        q[v, 0] = q[v, 0] + 0.5 * dt_s * (p[v, 0] + px)
        q[v, 1] = q[v, 1] + 0.5 * dt_s * (p[v, 1] + py)
        p[v, 0], p[v, 1] = px, py


#: the setpoint fields `receive_setpoint_rows` reads, in the order of its offsets
SETPOINT_FIELDS = (
    "target_system", "target_component", "coordinate_frame", "type_mask", "time_boot_ms",
    "x", "y", "vx", "vy", "afx", "afy",
)  # fmt: skip


@_jit
def receive_setpoint_rows(
    valid, rows, payload_len, offs, link, sysids, consts, sp_pos, sp_vel, sp_acc, use, t_target
):
    """Check every setpoint frame, then store the accepted ones (a later frame wins),
    reading the fields straight from the frame bytes.

    Verdict per frame: 0 accepted, else the 1-based index into VERDICTS of the first
    failed check — as `FleetEndpoint._refusal_reasons` orders them. offs: byte offsets
    of SETPOINT_FIELDS; consts = (autopilot compid, MAV_FRAME_LOCAL_NED, force bit);
    use: (3, L, 2) position, velocity and acceleration masks, set where type_mask does
    not ignore the axis.
    """
    n = valid.shape[0]
    compid, local_ned, force_bit = consts[0], consts[1], consts[2]
    verdict = np.zeros(n, dtype=np.int8)
    scratch = np.empty(1, dtype=np.uint32)
    for k in range(n):
        target_sys = codec_jit.read_u8(rows, k, payload_len, offs[0])
        target_comp = codec_jit.read_u8(rows, k, payload_len, offs[1])
        mask = codec_jit.read_uint(rows, k, payload_len, offs[3], 2)
        if not valid[k]:
            verdict[k] = 1
        elif target_sys != sysids[link[k]] and target_sys != 0:
            verdict[k] = 2
        elif target_comp != compid and target_comp != 0:
            verdict[k] = 3
        elif codec_jit.read_u8(rows, k, payload_len, offs[2]) != local_ned:
            verdict[k] = 4
        elif mask & force_bit:
            verdict[k] = 5
    for k in range(n):
        if verdict[k] != 0:
            continue
        v = link[k]
        mask = codec_jit.read_uint(rows, k, payload_len, offs[3], 2)
        sp_pos[v, 0] = codec_jit.read_f32(rows, k, payload_len, offs[5], scratch)
        sp_pos[v, 1] = codec_jit.read_f32(rows, k, payload_len, offs[6], scratch)
        sp_vel[v, 0] = codec_jit.read_f32(rows, k, payload_len, offs[7], scratch)
        sp_vel[v, 1] = codec_jit.read_f32(rows, k, payload_len, offs[8], scratch)
        sp_acc[v, 0] = codec_jit.read_f32(rows, k, payload_len, offs[9], scratch)
        sp_acc[v, 1] = codec_jit.read_f32(rows, k, payload_len, offs[10], scratch)
        for m in range(3):
            use[m, v, 0] = (mask & (1 << (3 * m))) == 0
            use[m, v, 1] = (mask & (2 << (3 * m))) == 0
        t_ms = codec_jit.read_uint(rows, k, payload_len, offs[4], 4)
        t_target[v] = np.float64(t_ms) * 1e-3
    return verdict


#: the telemetry fields `pack_local_position` writes, in the order of its offsets
LOCAL_POSITION_FIELDS = ("time_boot_ms", "x", "y", "z", "vx", "vy")


@_jit
def pack_local_position(frames, offs, q, p, idx, t_ms, z, sysids, counter, compid):
    """Write LOCAL_POSITION_NED fields (vz = 0) and ids of vehicles idx into template
    frames; each frame's seq is its vehicle's counter (mod 256), then counted."""
    scratch = np.empty(1, dtype=np.float32)
    for k in range(idx.shape[0]):
        v = idx[k]
        codec_jit.write_uint(frames, k, offs[0], 4, t_ms)
        codec_jit.write_f32(frames, k, offs[1], q[v, 0], scratch)
        codec_jit.write_f32(frames, k, offs[2], q[v, 1], scratch)
        codec_jit.write_f32(frames, k, offs[3], z, scratch)
        codec_jit.write_f32(frames, k, offs[4], p[v, 0], scratch)
        codec_jit.write_f32(frames, k, offs[5], p[v, 1], scratch)
        codec_jit.write_ids(frames, k, counter[v], np.int64(sysids[v]), compid)
        counter[v] += 1
