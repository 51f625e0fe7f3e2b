"""Frames of any MAVLink 2 message, checked as a radio receiver checks them.

The swarm's own codecs (`cosim.mavlink.messages`) each take one message type. What an
outside companion puts on the simulated radio (`cosim serve`'s radio ports) may be any
message of the common dialect, signed or not, so the radio carrying it needs a
receiver-side check that knows every message's CRC_EXTRA: `AnyFrameCodec.parse` gives
each frame's validity (MAVLink 2 magic, a length that agrees with the len byte and the
signature flag, no unknown incompat flag, a message id of the dialect, the checksum)
and keeps the frames' bytes, so a delivered copy is relayed byte for byte. The
checksums run in the codec's compiled CRC pass, one call per message id present.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink import wire
from cosim.mavlink.codec import _BYTE_TABLE, FrameBatch, ParsedBatch
from cosim.mavlink.wire import CRC_LEN, HEADER_LEN, IFLAG_SIGNED, MAGIC_V2, SIGNATURE_LEN

#: the longest MAVLink 2 frame: header, 255 payload bytes, checksum, signature
MAX_FRAME = HEADER_LEN + 255 + CRC_LEN + SIGNATURE_LEN
#: CRC_EXTRA of every message id of the dialect
CRC_EXTRA = {int(k): int(c.crc_extra) for k, c in mav.mavlink_map.items()}
#: why a frame is refused, in the order the checks run (`frame_reasons`)
REASONS = ("", "truncated", "bad_magic", "bad_length", "bad_flags", "unknown_msgid", "bad_crc")


class AnyParsedBatch(ParsedBatch):
    """A `ParsedBatch` without fields (no one message type) that keeps its frames."""

    __slots__ = ("batch", "msgid")

    batch: FrameBatch
    msgid: np.ndarray  # int64 (n,), −1 where no MAVLink 2 header

    def frame_bytes(self, k: int) -> bytes:
        """Frame k exactly as it was sent."""
        return self.batch.frame(k)


def padded_rows(batch: FrameBatch, size: int = MAX_FRAME) -> np.ndarray:
    """Each frame's first `size` bytes in a zeroed (n, size) row."""
    lengths = np.minimum(batch.lengths(), size)
    rows = np.zeros((len(batch), size), dtype=np.uint8)
    starts = batch.offsets[:-1]
    cols = np.arange(size)
    keep = cols[None, :] < lengths[:, None]
    rows[keep] = batch.buf[(starts[:, None] + cols[None, :])[keep]]
    return rows


def frame_codes(batch: FrameBatch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(code, msgid, rows): per frame the index into REASONS of the first failed check (0:
    valid), its message id (−1 without a MAVLink 2 header) and its zero-padded bytes."""
    n = len(batch)
    rows = padded_rows(batch)
    lengths = batch.lengths()
    head = rows[:, :HEADER_LEN].astype(np.int64)
    signed = (head[:, 2] & IFLAG_SIGNED) != 0
    stated = HEADER_LEN + head[:, 1] + CRC_LEN + np.where(signed, SIGNATURE_LEN, 0)
    msgid = head[:, 7] | head[:, 8] << 8 | head[:, 9] << 16
    known = np.array([int(m) in CRC_EXTRA for m in msgid.tolist()], dtype=bool)
    code = np.zeros(n, dtype=np.int8)
    checks = (
        (lengths < HEADER_LEN + CRC_LEN, 1),
        (head[:, 0] != MAGIC_V2, 2),
        (lengths < stated, 1),
        (lengths > stated, 3),
        ((head[:, 2] & ~IFLAG_SIGNED) != 0, 4),
        (~known, 5),
    )
    for cond, c in reversed(checks):  # the first failed check wins
        code[cond] = c
    todo = code == 0
    ends = HEADER_LEN + head[:, 1]
    for m in np.unique(msgid[todo]).tolist():
        idx = np.flatnonzero(todo & (msgid == m))
        sub = np.ascontiguousarray(rows[idx])
        crc = wire._crcs(sub, ends[idx], CRC_EXTRA[m], _BYTE_TABLE)
        got = sub[np.arange(len(idx)), ends[idx]].astype(np.int64)
        got |= sub[np.arange(len(idx)), ends[idx] + 1].astype(np.int64) << 8
        code[idx[crc != got]] = 6
    ids = np.where(lengths >= HEADER_LEN, msgid, -1)
    return code, ids, rows


class AnyFrameCodec:
    """The radio ports' receiver check: `parse` any frame of the dialect (no fields)."""

    msg_id = -1  # no one message: `cosim.vehicles.transport.refusal_reasons` is not for it

    def parse(self, batch: FrameBatch) -> AnyParsedBatch:
        """Validity, ids and bytes of every frame (never raises)."""
        code, msgid, rows = frame_codes(batch)
        parsed = AnyParsedBatch._make({}, code == 0, rows, MAX_FRAME - HEADER_LEN - CRC_LEN)
        parsed.batch, parsed.msgid = batch, msgid
        return parsed


def frame_reasons(batch: FrameBatch, valid: np.ndarray, codec: object = None) -> np.ndarray:
    """Why each frame was refused ("" where valid): the medium's `Classifier`."""
    code, _, _ = frame_codes(batch)
    return np.asarray(REASONS)[np.where(np.asarray(valid, dtype=bool), 0, code)]


def split_datagram(data: bytes) -> tuple[list[bytes], int]:
    """The MAVLink 2 frames a datagram holds, laid end to end (each framed by its len
    byte and signature flag), and how many trailing bytes framed nothing. Frames are
    cut, not checked: `AnyFrameCodec.parse` checks them."""
    frames: list[bytes] = []
    pos, n = 0, len(data)
    while pos < n:
        if data[pos] != MAGIC_V2 or n - pos < HEADER_LEN + CRC_LEN:
            break
        length = HEADER_LEN + data[pos + 1] + CRC_LEN
        if data[pos + 2] & IFLAG_SIGNED:
            length += SIGNATURE_LEN
        if n - pos < length:
            break
        frames.append(data[pos : pos + length])
        pos += length
    return frames, n - pos
