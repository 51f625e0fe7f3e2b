"""Compiled per-frame passes of the batched MAVLink 2 codec (numba).

After the fields of a batch are written into full-length frames with numpy, one compiled
pass truncates every payload after its last non-zero byte, fills in the length byte and
the CRC-16/MCRF4XX (CRC_EXTRA appended) and lays the frames end to end; another checks
received frames. Both replace a dozen numpy calls per batch; `mavcodec`'s table-driven
numpy paths stay as the reference the tests hold them to (and pymavlink above both).
"""

from __future__ import annotations

import numba as nb
import numpy as np

_jit = nb.njit(cache=True, nogil=True)

HEADER_LEN = 10
MAGIC_V2 = 0xFD


@_jit
def _crcs(frames, ends, crc_extra, table):
    """CRC-16/MCRF4XX of frames[r, 1:ends[r]] followed by the CRC_EXTRA byte, per row.

    Column by column across rows: the rows' CRC chains are independent, so the CPU
    overlaps their table look-ups (a single chain waits on every load).
    """
    n = frames.shape[0]
    crc = np.full(n, 0xFFFF, dtype=np.int64)
    longest = 0
    for r in range(n):
        longest = max(longest, ends[r])
    for k in range(1, longest):
        for r in range(n):
            if k < ends[r]:
                c = crc[r]
                crc[r] = (c >> 8) ^ table[(c ^ frames[r, k]) & 0xFF]
    for r in range(n):
        c = crc[r]
        crc[r] = (c >> 8) ^ table[(c ^ crc_extra) & 0xFF]
    return crc


@_jit
def finish_frames(frames, crc_extra, table):
    """Truncate, checksum and concatenate (n, 12+P) untruncated frames (len byte ignored).

    Returns (buf, offsets, width): width is the common frame length, or −1 if they differ.
    """
    n, size = frames.shape
    payload_size = size - HEADER_LEN - 2
    ends = np.empty(n, dtype=np.int64)
    for r in range(n):
        plen = payload_size
        while plen > 1 and frames[r, HEADER_LEN + plen - 1] == 0:
            plen -= 1
        frames[r, 1] = plen
        ends[r] = HEADER_LEN + plen
    crc = _crcs(frames, ends, crc_extra, table)
    out = np.empty(n * size, dtype=np.uint8)
    offsets = np.empty(n + 1, dtype=np.int64)
    pos = 0
    width = ends[0] + 2 if n else -1
    for r in range(n):
        end = ends[r]
        offsets[r] = pos
        out[pos : pos + end] = frames[r, :end]
        out[pos + end] = crc[r] & 0xFF
        out[pos + end + 1] = crc[r] >> 8
        pos += end + 2
        if end + 2 != width:
            width = -1
    offsets[n] = pos
    return out[:pos], offsets, width


@_jit
def check_uniform(frames, msg_id, crc_extra, table):
    """Validity of (n, 12+len+2) received frames carrying len payload bytes each.

    Valid: magic 0xFD, the len byte equal to len, no incompat flags, this message id and
    a matching checksum.
    """
    n, width = frames.shape
    plen = width - HEADER_LEN - 2
    end = HEADER_LEN + plen
    crc = _crcs(frames, np.full(n, end, dtype=np.int64), crc_extra, table)
    valid = np.zeros(n, dtype=np.bool_)
    for r in range(n):
        f = frames[r]
        if f[0] != MAGIC_V2 or f[1] != plen or f[2] != 0:
            continue
        if np.int64(f[7]) | (np.int64(f[8]) << 8) | (np.int64(f[9]) << 16) != msg_id:
            continue
        valid[r] = f[end] == (crc[r] & 0xFF) and f[end + 1] == (crc[r] >> 8)
    return valid


# ----------------------------------------------------------------------------- field readers
# Little-endian fields read straight from a parsed batch's rows (ParsedBatch.rows) at the
# byte offsets BatchCodec.offsets_of gives. Bytes at or past HEADER_LEN + payload_len
# were truncated on the wire and read as zero, as MAVLink 2 prescribes.


@_jit
def read_u8(rows, r, payload_len, off):
    """uint8 field of frame r."""
    return np.int64(rows[r, off]) if off < HEADER_LEN + payload_len else np.int64(0)


@_jit
def read_uint(rows, r, payload_len, off, size):
    """Unsigned little-endian field of `size` ≤ 4 bytes of frame r."""
    end = HEADER_LEN + payload_len
    value = np.int64(0)
    for b in range(size):
        if off + b < end:
            value |= np.int64(rows[r, off + b]) << (8 * b)
    return value


@_jit
def read_f32(rows, r, payload_len, off, scratch):
    """float32 field of frame r, as float64 (scratch: a 1-element uint32 array)."""
    scratch[0] = np.uint32(read_uint(rows, r, payload_len, off, 4))
    return np.float64(scratch.view(np.float32)[0])


@_jit
def write_uint(rows, r, off, size, value):
    """Unsigned little-endian field of `size` bytes into frame r (wraps like numpy)."""
    for b in range(size):
        rows[r, off + b] = (value >> (8 * b)) & 0xFF


@_jit
def write_f32(rows, r, off, value, scratch):
    """float32 field (value rounded from float64) into frame r; scratch: 1-element float32."""
    scratch[0] = value
    write_uint(rows, r, off, 4, np.int64(scratch.view(np.uint32)[0]))


@_jit
def write_ids(rows, r, seq, sysid, compid):
    """Header seq, sysid and compid of frame r (each mod 256)."""
    rows[r, 4] = seq & 0xFF
    rows[r, 5] = sysid & 0xFF
    rows[r, 6] = compid & 0xFF


@_jit
def gather_segments(buf, offsets, idx):
    """Frames idx of a batch (buf, offsets) laid end to end: (buf, offsets) of the subset."""
    n = idx.shape[0]
    out_offsets = np.empty(n + 1, dtype=np.int64)
    total = 0
    for k in range(n):
        out_offsets[k] = total
        total += offsets[idx[k] + 1] - offsets[idx[k]]
    out_offsets[n] = total
    out = np.empty(total, dtype=np.uint8)
    for k in range(n):
        start, length = offsets[idx[k]], out_offsets[k + 1] - out_offsets[k]
        out[out_offsets[k] : out_offsets[k + 1]] = buf[start : start + length]
    return out, out_offsets
