"""Compiled per-frame passes of the batched MAVLink 2 codec (numba): its only hot path.

After the fields of a batch are written into full-length frames with numpy, one compiled
pass truncates every payload after its last non-zero byte, fills in the length byte and
the CRC-16/MCRF4XX (CRC_EXTRA appended) and lays the frames end to end (`finish_frames`);
two others check received frames, of one length (`check_uniform`) or of differing lengths
copied into zero-padded rows (`check_mixed`). Each replaces a dozen numpy calls per batch.
These say only whether a frame is valid: why one is not (which framing check failed
first) is `cosim.mavlink.checks`', for the few refused frames.
The checksum runs byte by byte through a 256-entry table, many rows at a time (`_crcs`).
The tests hold these passes to pymavlink and to the GF(2) table-driven numpy method the
codec used before (`tests/reference/codec.py`).

Also here: the little-endian field readers and writers that compiled senders and receivers
apply to frame rows (`read_*`, `write_*`), the frame gather of `FrameBatch.select`, and the
wire constants of MAVLink 1 and 2 framing.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from cosim.core.jit import jit
from cosim.core.threads import parallel_jit

MAGIC_V2 = 0xFD  # MAVLink 2 start byte
MAGIC_V1 = 0xFE  # MAVLink 1 start byte
HEADER_LEN = 10  # magic .. msgid[3]
HEADER_LEN_V1 = 6  # MAVLink 1: magic, len, seq, sysid, compid, msgid
CRC_LEN = 2
IFLAG_SIGNED = 0x01  # incompat flag: a signature follows the checksum
SIGNATURE_LEN = 13  # link id, 6-byte timestamp, 6-byte signature (when IFLAG_SIGNED)
MAX_PAYLOAD_LEN = 255  # the len byte's largest value
MAX_UNSIGNED_FRAME_LEN = HEADER_LEN + MAX_PAYLOAD_LEN + CRC_LEN  # 267
MAX_FRAME_LEN = MAX_UNSIGNED_FRAME_LEN + SIGNATURE_LEN  # 280: the longest MAVLink 2 frame
CRC_BLOCK = 256  # rows whose checksums run side by side (a block per thread at a time)
PARALLEL_FRAMES = 512  # fewer frames per batch: packing and checking run serially


@jit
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


@jit
def _crcs_into(frames, ends, crc_extra, table, crc, r0, r1):
    """`_crcs` of rows r0..r1 into crc[r0:r1].

    Column by column across rows: the rows' CRC chains are independent, so the CPU
    overlaps their table look-ups (a single chain waits on every load).
    """
    longest = 0
    for r in range(r0, r1):
        crc[r] = 0xFFFF
        longest = max(longest, ends[r])
    for k in range(1, longest):
        for r in range(r0, r1):
            if k < ends[r]:
                c = crc[r]
                crc[r] = (c >> 8) ^ table[(c ^ frames[r, k]) & 0xFF]
    for r in range(r0, r1):
        c = crc[r]
        crc[r] = (c >> 8) ^ table[(c ^ crc_extra) & 0xFF]


@jit
def _finish_frames_serial(frames, crc_extra, table):
    """`finish_frames` on one thread: the checksums of all rows side by side (`_crcs`).

    Returns (buf, offsets, width): width is the common frame length, or −1 if they differ.
    """
    n, size = frames.shape
    payload_size = size - HEADER_LEN - CRC_LEN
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
    width = ends[0] + CRC_LEN if n else -1
    for r in range(n):
        end = ends[r]
        offsets[r] = pos
        out[pos : pos + end] = frames[r, :end]
        out[pos + end] = crc[r] & 0xFF
        out[pos + end + 1] = crc[r] >> 8
        pos += end + CRC_LEN
        if end + CRC_LEN != width:
            width = -1
    offsets[n] = pos
    return out[:pos], offsets, width


@parallel_jit(min_items=PARALLEL_FRAMES, serial=_finish_frames_serial)
def finish_frames(frames, crc_extra, table):
    """Truncate, checksum and concatenate (n, 12+P) untruncated frames (len byte ignored).

    Returns (buf, offsets, width): width is the common frame length, or −1 if they differ.
    Rows are independent but for their offsets (a running sum, serial).
    """
    n, size = frames.shape
    payload_size = size - HEADER_LEN - CRC_LEN
    ends = np.empty(n, dtype=np.int64)
    for r in prange(n):
        plen = payload_size
        while plen > 1 and frames[r, HEADER_LEN + plen - 1] == 0:
            plen -= 1
        frames[r, 1] = plen
        ends[r] = HEADER_LEN + plen
    crc = np.empty(n, dtype=np.int64)
    # blocks of rows, in this body: `prange` is parallel only where compiled so
    for b in prange((n + CRC_BLOCK - 1) // CRC_BLOCK):
        lo, hi = b * CRC_BLOCK, min(n, (b + 1) * CRC_BLOCK)
        _crcs_into(frames, ends, crc_extra, table, crc, lo, hi)
    offsets = np.empty(n + 1, dtype=np.int64)
    pos = 0
    width = ends[0] + CRC_LEN if n else -1
    for r in range(n):
        offsets[r] = pos
        pos += ends[r] + CRC_LEN
        if ends[r] + CRC_LEN != width:
            width = -1
    offsets[n] = pos
    out = np.empty(pos, dtype=np.uint8)
    for r in prange(n):
        end, at = ends[r], offsets[r]
        out[at : at + end] = frames[r, :end]
        out[at + end] = crc[r] & 0xFF
        out[at + end + 1] = crc[r] >> 8
    return out, offsets, width


@jit
def _header_ok(frame, msg_id):
    """Magic 0xFD, no incompat flags (signed frames are not supported), this message id."""
    if frame[0] != MAGIC_V2 or frame[2] != 0:
        return False
    frame_id = np.int64(frame[7]) | (np.int64(frame[8]) << 8) | (np.int64(frame[9]) << 16)
    return frame_id == msg_id


@jit
def _check_uniform_serial(frames, msg_id, crc_extra, table):
    """`check_uniform` on one thread: the checksums of all rows side by side.

    Valid: magic 0xFD, the len byte equal to len, no incompat flags, this message id and
    a matching checksum.
    """
    n, width = frames.shape
    plen = width - HEADER_LEN - CRC_LEN
    end = HEADER_LEN + plen
    crc = _crcs(frames, np.full(n, end, dtype=np.int64), crc_extra, table)
    valid = np.zeros(n, dtype=np.bool_)
    for r in range(n):
        f = frames[r]
        if f[1] != plen or not _header_ok(f, msg_id):
            continue
        valid[r] = f[end] == (crc[r] & 0xFF) and f[end + 1] == (crc[r] >> 8)
    return valid


@parallel_jit(min_items=PARALLEL_FRAMES, serial=_check_uniform_serial)
def check_uniform(frames, msg_id, crc_extra, table):
    """Validity of (n, 12+len+2) received frames carrying len payload bytes each.

    Valid: magic 0xFD, the len byte equal to len, no incompat flags, this message id and
    a matching checksum.
    """
    n, width = frames.shape
    plen = width - HEADER_LEN - CRC_LEN
    end = HEADER_LEN + plen
    ends = np.full(n, end, dtype=np.int64)
    crc = np.empty(n, dtype=np.int64)
    for b in prange((n + CRC_BLOCK - 1) // CRC_BLOCK):
        r0, r1 = b * CRC_BLOCK, min(n, (b + 1) * CRC_BLOCK)
        _crcs_into(frames, ends, crc_extra, table, crc, r0, r1)
    valid = np.zeros(n, dtype=np.bool_)
    for r in prange(n):
        f = frames[r]
        if f[1] != plen or not _header_ok(f, msg_id):
            continue
        valid[r] = f[end] == (crc[r] & 0xFF) and f[end + 1] == (crc[r] >> 8)
    return valid


@jit
def check_mixed(frames, lengths, msg_id, crc_extra, table):
    """Validity of received frames of differing lengths, copied into (n, 12+P+2) zero rows.

    `lengths` are the frames' lengths on the wire (rows hold at most 12+P bytes of each).
    A frame's len byte is trusted only if the frame is exactly that long and len <= P;
    otherwise its payload counts as empty (and the frame invalid). The received checksum
    after that payload is read, then zeroed in the row, so that field views read zeros
    past every payload. Valid: the length agrees, the header checks of `check_uniform`
    pass and the checksum matches.
    """
    n, size = frames.shape
    payload_size = size - HEADER_LEN - CRC_LEN
    ends = np.empty(n, dtype=np.int64)
    received = np.empty(n, dtype=np.int64)
    length_ok = np.empty(n, dtype=np.bool_)
    for r in range(n):
        stated = np.int64(frames[r, 1])
        ok = lengths[r] == stated + HEADER_LEN + CRC_LEN and stated <= payload_size
        end = HEADER_LEN + (stated if ok else 0)
        received[r] = np.int64(frames[r, end]) | (np.int64(frames[r, end + 1]) << 8)
        frames[r, end] = 0
        frames[r, end + 1] = 0
        ends[r] = end
        length_ok[r] = ok
    crc = _crcs(frames, ends, crc_extra, table)
    valid = np.zeros(n, dtype=np.bool_)
    for r in range(n):
        valid[r] = length_ok[r] and _header_ok(frames[r], msg_id) and crc[r] == received[r]
    return valid


# ----------------------------------------------------------------------------- field readers
# Little-endian fields read straight from a parsed batch's rows (ParsedBatch.rows) at the
# byte offsets BatchCodec.offsets_of gives. Bytes at or past HEADER_LEN + payload_len
# were truncated on the wire and read as zero, as MAVLink 2 prescribes.


@jit
def read_u8(rows, r, payload_len, off):
    """uint8 field of frame r."""
    return np.int64(rows[r, off]) if off < HEADER_LEN + payload_len else np.int64(0)


@jit
def read_uint(rows, r, payload_len, off, size):
    """Unsigned little-endian field of `size` ≤ 4 bytes of frame r."""
    end = HEADER_LEN + payload_len
    value = np.int64(0)
    for b in range(size):
        if off + b < end:
            value |= np.int64(rows[r, off + b]) << (8 * b)
    return value


@jit
def read_f32(rows, r, payload_len, off, scratch):
    """float32 field of frame r, as float64 (scratch: a 1-element uint32 array)."""
    scratch[0] = np.uint32(read_uint(rows, r, payload_len, off, 4))
    return np.float64(scratch.view(np.float32)[0])


@jit
def write_uint(rows, r, off, size, value):
    """Unsigned little-endian field of `size` bytes into frame r (wraps like numpy)."""
    for b in range(size):
        rows[r, off + b] = (value >> (8 * b)) & 0xFF


@jit
def write_f32(rows, r, off, value, scratch):
    """float32 field (value rounded from float64) into frame r; scratch: 1-element float32."""
    scratch[0] = value
    write_uint(rows, r, off, 4, np.int64(scratch.view(np.uint32)[0]))


@jit
def write_ids(rows, r, seq, sysid, compid):
    """Header seq, sysid and compid of frame r (each mod 256)."""
    rows[r, 4] = seq & 0xFF
    rows[r, 5] = sysid & 0xFF
    rows[r, 6] = compid & 0xFF


@jit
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
