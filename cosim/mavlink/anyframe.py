"""Frames of any MAVLink 2 message, checked as a radio receiver checks them.

The swarm's own codecs (`cosim.mavlink.messages`) each take one message type. What an
outside companion puts on the simulated radio (`cosim serve`'s radio ports) may be any
message of the common dialect, signed or not, so the radio carrying it needs a
receiver-side check that knows every message's CRC_EXTRA: `AnyFrameCodec.parse` gives
each frame's validity (MAVLink 2 magic, a length that agrees with the len byte and the
signature flag, no unknown incompat flag, a message id of the dialect, the checksum)
and keeps the frames' bytes, so a delivered copy is relayed byte for byte. The checks
run in the order, and refuse in the names, of `cosim.mavlink.checks`; the checksums run
in the codec's compiled CRC pass, one call per message id present.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink import wire
from cosim.mavlink.checks import BAD_CRC, CODE, REASONS, header_codes, header_msgids
from cosim.mavlink.codec import _BYTE_TABLE, FrameBatch, ParsedBatch
from cosim.mavlink.frames import padded_rows
from cosim.mavlink.wire import (
    CRC_LEN,
    HEADER_LEN,
    IFLAG_SIGNED,
    MAGIC_V2,
    MAX_FRAME_LEN,
    SIGNATURE_LEN,
)

__all__ = [
    "REASONS",
    "AnyFrameCodec",
    "AnyParsedBatch",
    "frame_codes",
    "frame_reasons",
    "split_datagram",
]

#: CRC_EXTRA of every message id of the dialect
CRC_EXTRA = {int(k): int(c.crc_extra) for k, c in mav.mavlink_map.items()}
_KNOWN_IDS = np.array(sorted(CRC_EXTRA), dtype=np.int64)


class AnyParsedBatch(ParsedBatch):
    """A `ParsedBatch` without fields (no one message type) that keeps its frames."""

    __slots__ = ("batch", "msgid")

    batch: FrameBatch
    msgid: np.ndarray  # int64 (n,), −1 where no MAVLink 2 header

    def frame_bytes(self, k: int) -> bytes:
        """Frame k exactly as it was sent."""
        return self.batch.frame(k)


def frame_codes(batch: FrameBatch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(code, msgid, rows): per frame the index into REASONS of the first failed check (0:
    valid), its message id (−1 without a MAVLink 2 header) and its zero-padded bytes."""
    rows, lengths = padded_rows(batch, MAX_FRAME_LEN)
    head = rows[:, :HEADER_LEN].astype(np.int64)
    msgid = header_msgids(head)
    code = header_codes(lengths, head, np.isin(msgid, _KNOWN_IDS), signing=True)
    todo = code == 0
    ends = HEADER_LEN + head[:, 1]
    for m in np.unique(msgid[todo]).tolist():
        idx = np.flatnonzero(todo & (msgid == m))
        sub = np.ascontiguousarray(rows[idx])
        crc = wire._crcs(sub, ends[idx], CRC_EXTRA[m], _BYTE_TABLE)
        got = sub[np.arange(len(idx)), ends[idx]].astype(np.int64)
        got |= sub[np.arange(len(idx)), ends[idx] + 1].astype(np.int64) << 8
        code[idx[crc != got]] = CODE[BAD_CRC]
    ids = np.where(lengths >= HEADER_LEN, msgid, -1)
    return code, ids, rows


class AnyFrameCodec:
    """The radio ports' receiver check: `parse` any frame of the dialect (no fields)."""

    msg_id = -1  # no one message: `cosim.mavlink.checks.refusal_reasons` is not for it

    def parse(self, batch: FrameBatch) -> AnyParsedBatch:
        """Validity, ids and bytes of every frame (never raises)."""
        code, msgid, rows = frame_codes(batch)
        plen = MAX_FRAME_LEN - HEADER_LEN - CRC_LEN
        parsed = AnyParsedBatch._make({}, code == 0, rows, plen)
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
