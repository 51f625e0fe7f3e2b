"""MAVLink 2 frame finishing and checking by GF(2) CRC tables in numpy: the compiled passes' oracle.

This was the batched codec's own method before its compiled passes (`cosim.mavlink.wire`)
became the only production path; the tests now hold those passes to it (and both to
pymavlink). It shares no code with the passes: the production `BatchCodec` only writes the
fields into untruncated frames (`write_rows`) and supplies field dtypes; the wire constants
are the MAVLink 2 header sizes.

The CRC is affine over GF(2), so the checksum of a frame is the XOR of one table entry per
byte column (the column's contribution carried to the end of the frame) plus a constant that
depends only on the payload length. A batch of equal-length frames therefore costs one gather
and one XOR-reduce. The parse table also maps the two received checksum bytes to themselves
and sets a flag bit when a header byte (magic, len, incompat flags, msgid) differs from its
expected value, so a frame is valid exactly when its XOR-reduce is zero. Frames of mixed
lengths are reduced as if untruncated and corrected per frame by undoing the surplus zero
bytes (two 256-entry look-ups keyed by the number of bytes cut).
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.codec import BatchCodec, FrameBatch
from cosim.mavlink.wire import CRC_LEN, HEADER_LEN, MAGIC_V2

__all__ = ["BYTE_TABLE", "TableCodec", "TableParse", "crc16_mcrf4xx"]

_POLY_REFLECTED = 0x8408
_CHECKED_COLUMNS = (0, 1, 2, 7, 8, 9)  # magic, len, incompat flags, msgid[3]: flag bits 16..21
_LEN_FLAG = np.uint32(1 << 17)


# ----------------------------------------------------------------------------- scalar CRC


def _byte_table() -> np.ndarray:
    """CRC-16/MCRF4XX state after one byte from state 0 (reflected poly 0x8408), per byte."""
    s = np.arange(256, dtype=np.uint32)
    for _ in range(8):
        s = np.where(s & 1, (s >> 1) ^ _POLY_REFLECTED, s >> 1)
    return s.astype(np.uint16)


BYTE_TABLE = _byte_table()


def crc16_mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
    """Reference CRC-16/MCRF4XX (X.25 without final xor) of `data`, as pymavlink's x25crc."""
    for b in data:
        crc = (crc >> 8) ^ int(BYTE_TABLE[(crc ^ b) & 0xFF])
    return crc


# ----------------------------------------------------------------------------- GF(2) tables


def _zero_byte(s: np.ndarray) -> np.ndarray:
    """Linear CRC step for one zero input byte, elementwise over 16-bit states."""
    return (s >> 8) ^ BYTE_TABLE[s & 0xFF]


_BYTE_OF_HIGH = np.argsort(BYTE_TABLE >> 8).astype(np.uint16)  # table high bytes: a permutation


def _unzero_byte(s: np.ndarray) -> np.ndarray:
    """Inverse of `_zero_byte`: the state before a zero byte was processed."""
    low = _BYTE_OF_HIGH[s >> 8]  # Z(s) = (s >> 8) ^ T[s & 0xFF]: its high byte names s & 0xFF
    return (((s ^ BYTE_TABLE[low]) & 0xFF) << 8) | low


@lru_cache(maxsize=32)
def _position_tables(payload_size: int) -> np.ndarray:
    """(12+P, 256): linear CRC contribution of byte b at column c of an untruncated frame.

    Contributions are taken at the state after the CRC_EXTRA byte; the magic and checksum
    columns contribute nothing.
    """
    tab = np.zeros((HEADER_LEN + payload_size + CRC_LEN, 256), dtype=np.uint16)
    v = _zero_byte(BYTE_TABLE)  # the last payload byte is followed by CRC_EXTRA only
    for c in range(HEADER_LEN + payload_size - 1, 0, -1):
        tab[c] = v
        v = _zero_byte(v)
    return tab


@lru_cache(maxsize=64)
def _length_constants(payload_size: int, crc_extra: int) -> tuple[int, ...]:
    """Affine part of the CRC per payload length 0..P: CRC of zeros(9+len) + CRC_EXTRA."""
    table = BYTE_TABLE.tolist()
    state = crc16_mcrf4xx(bytes(HEADER_LEN - 1))
    constants = []
    for _ in range(payload_size + 1):
        constants.append((state >> 8) ^ table[(state ^ crc_extra) & 0xFF])
        state = (state >> 8) ^ table[state & 0xFF]  # one more zero byte
    return tuple(constants)


@lru_cache(maxsize=32)
def _frame_table(payload_size: int, crc_extra: int, msg_id: int, payload_len: int) -> np.ndarray:
    """Flat (12+P)*256 uint32 table for frames carrying `payload_len` payload bytes.

    XOR over a frame's columns of table[col*256 + byte] gives, in the low 16 bits, the CRC
    xor the received checksum (the CRC itself while the checksum bytes are still zero), and
    in bits 16..21 one flag per checked header byte that differs from its expected value.
    """
    full = _position_tables(payload_size)
    pad = payload_size - payload_len
    end = HEADER_LEN + payload_len
    tab = np.zeros(full.shape, dtype=np.uint32)
    tab[1:end] = full[1 + pad : HEADER_LEN + payload_size]
    tab[0] = _length_constants(payload_size, crc_extra)[payload_len]  # magic column: constant
    byte = np.arange(256, dtype=np.uint32)
    tab[end] = byte
    tab[end + 1] = byte << 8
    expected = (MAGIC_V2, payload_len, 0, msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16)
    for bit, (col, value) in enumerate(zip(_CHECKED_COLUMNS, expected, strict=True)):
        tab[col] |= (byte != value).astype(np.uint32) << (16 + bit)
    flat = tab.reshape(-1)
    flat.setflags(write=False)
    return flat


@lru_cache(maxsize=32)
def _correction_table(payload_size: int, crc_extra: int) -> np.ndarray:
    """Flat (P+1)*512: CRC of a frame with `pad` payload bytes cut, from its untruncated sum.

    Row `pad`: entries 0..255 for the low byte of the sum (with the length constants folded
    in), 256..511 for its high byte.
    """
    constants = _length_constants(payload_size, crc_extra)
    basis = np.concatenate([np.arange(256), np.arange(256) << 8, [constants[-1]]])
    basis = basis.astype(np.uint16)  # last entry: the untruncated length constant
    rows = np.empty((payload_size + 1, 512), dtype=np.uint16)
    for pad in range(payload_size + 1):
        rows[pad] = basis[:512]
        rows[pad, :256] ^= basis[512] ^ constants[payload_size - pad]
        basis = _unzero_byte(basis)
    flat = rows.reshape(-1)
    flat.setflags(write=False)
    return flat


def _xor_lookup(frames: np.ndarray, table: np.ndarray) -> np.ndarray:
    """XOR over columns of table[column*256 + frames[:, column]] for a (n, w) uint8 matrix."""
    idx = np.arange(frames.shape[1], dtype=np.intp) * 256 + frames
    return np.bitwise_xor.reduce(table.take(idx), axis=1)


# ----------------------------------------------------------------------------- row helpers


def _prefix_masks(width: int) -> np.ndarray:
    """(width+1, width) bool: row k keeps the first k columns (row gather = per-frame mask)."""
    return np.arange(width) < np.arange(width + 1)[:, None]


def _segment_index(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Flat indices of the concatenated segments buf[starts[i] : starts[i] + lengths[i]]."""
    total = int(lengths.sum())
    out_starts = np.cumsum(lengths) - lengths
    return np.arange(total, dtype=np.int64) + np.repeat(starts - out_starts, lengths)


def _payload_lengths(frames: np.ndarray, payload_size: int) -> np.ndarray:
    """MAVLink 2 truncated payload length per frame: last non-zero byte + 1, at least 1."""
    nonzero = frames[:, HEADER_LEN : HEADER_LEN + payload_size] != 0
    ranks = np.arange(1, payload_size + 1)  # 1..P per column
    last = (nonzero * ranks).max(axis=1)
    return np.maximum(last, 1).astype(np.int64)


def _records(payloads: np.ndarray, dtype: np.dtype) -> dict[str, np.ndarray]:
    """Field values of (n, P) zero-padded payloads, as the codec's payload dtype reads them."""
    rec = np.frombuffer(np.ascontiguousarray(payloads), dtype)
    return {name: rec[name] for name in dtype.names}


class TableParse(NamedTuple):
    """What `BatchCodec.parse` gives, computed by the tables: validity, rows, field values."""

    valid: np.ndarray
    rows: np.ndarray
    payload_len: int
    fields: dict[str, np.ndarray]


# ----------------------------------------------------------------------------- codec


class TableCodec:
    """`BatchCodec.pack`/`parse` of one message type, finished and checked by the tables."""

    def __init__(self, msg_class: type[mav.MAVLink_message]) -> None:
        """The production codec (for its field layout) and this message's constants."""
        self.codec = BatchCodec(msg_class)
        self.msg_id = self.codec.msg_id
        self.crc_extra = self.codec.crc_extra
        self.payload_size = self.codec.payload_size
        self.frame_size = self.codec.frame_size

    def _table(self, payload_len: int) -> np.ndarray:
        """Check/CRC table for frames carrying `payload_len` payload bytes."""
        return _frame_table(self.payload_size, self.crc_extra, self.msg_id, payload_len)

    def _mixed_crc(
        self, frames: np.ndarray, payload_len: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(CRC, raw XOR-reduce) of (n, 12+P) frames zero after their per-frame payload."""
        syndrome = _xor_lookup(frames, self._table(self.payload_size))
        corr = _correction_table(self.payload_size, self.crc_extra)
        row = (self.payload_size - payload_len) * 512
        lo = corr.take(row + (syndrome & 0xFF))
        return lo ^ corr.take(row + 256 + ((syndrome >> 8) & 0xFF)), syndrome

    # ------------------------------------------------------------------ pack

    def pack(
        self,
        fields: Mapping[str, np.ndarray | float | int | bytes],
        *,
        sysid: np.ndarray | int,
        compid: np.ndarray | int = 1,
        seq: np.ndarray | int = 0,
    ) -> FrameBatch:
        """Encode like `BatchCodec.pack`: fields written by it, truncated and summed here.

        Frames that all truncate to one length take the per-length table, others the
        untruncated table plus the per-frame correction (both paths, as the codec had).
        """
        frames = self.codec.write_rows(fields, sysid=sysid, compid=compid, seq=seq)
        n, size = frames.shape
        if n == 0:
            return FrameBatch(np.zeros(0, np.uint8), np.zeros(1, np.int64))
        plen = _payload_lengths(frames, self.payload_size)
        frames[:, 1] = plen
        if (plen == plen[0]).all():
            crc = _xor_lookup(frames, self._table(int(plen[0]))) & 0xFFFF
        else:
            crc, _ = self._mixed_crc(frames, plen)
        rows = np.arange(n)
        frames[rows, HEADER_LEN + plen] = crc & 0xFF
        frames[rows, HEADER_LEN + plen + 1] = crc >> 8
        width = HEADER_LEN + plen + CRC_LEN
        offsets = np.concatenate([[0], np.cumsum(width)])
        return FrameBatch(frames[_prefix_masks(size)[width]], offsets)

    # ------------------------------------------------------------------ parse

    def parse(self, batch: FrameBatch) -> TableParse:
        """Decode like `BatchCodec.parse`: frames of one length in place, others padded."""
        lengths = np.diff(batch.offsets)
        n = len(lengths)
        width = int(lengths[0]) if n and (lengths == lengths[0]).all() else -1
        if 0 <= width - HEADER_LEN - CRC_LEN <= self.payload_size:
            return self._parse_uniform(batch, n, width)
        return self._parse_mixed(batch)

    def _parse_uniform(self, batch: FrameBatch, n: int, width: int) -> TableParse:
        """n back-to-back frames of one length: valid when the table's XOR-reduce is zero."""
        plen = width - HEADER_LEN - CRC_LEN
        start = int(batch.offsets[0])
        frames = batch.buf[start : start + n * width].reshape(n, width)
        valid = _xor_lookup(frames, self._table(plen)) == 0
        padded = np.zeros((n, self.payload_size), dtype=np.uint8)
        padded[:, :plen] = frames[:, HEADER_LEN : HEADER_LEN + plen]
        return TableParse(valid, frames, plen, _records(padded, self.codec._payload_dtype))

    def _parse_mixed(self, batch: FrameBatch) -> TableParse:
        """Frames of differing lengths, each copied into a zero-padded (n, 12+P) row."""
        buf, offsets = batch.buf, batch.offsets
        n, size = len(offsets) - 1, self.frame_size
        lengths = np.maximum(offsets[1:] - offsets[:-1], 0)
        copied = np.minimum(lengths, size)
        frames = np.zeros((n, size), dtype=np.uint8)
        keep = _prefix_masks(size)[copied]
        if int(offsets[-1] - offsets[0]) == int(copied.sum()):  # no frame longer than a row
            frames[keep] = buf[offsets[0] : offsets[-1]]
        else:
            frames[keep] = buf[_segment_index(offsets[:-1], copied)]
        stated = frames[:, 1].astype(np.int64)
        length_ok = (lengths == stated + HEADER_LEN + CRC_LEN) & (stated <= self.payload_size)
        plen = np.where(length_ok, stated, 0)
        flat = frames.reshape(-1)
        crc_at = np.arange(0, n * size, size) + HEADER_LEN + plen
        received = flat[crc_at] | (flat[crc_at + 1].astype(np.uint16) << 8)
        flat[crc_at] = 0  # the CRC sums below need zeros after the payload
        flat[crc_at + 1] = 0
        crc, syndrome = self._mixed_crc(frames, plen)
        header_ok = (syndrome >> 16) & ~(_LEN_FLAG >> 16) == 0  # len was checked above
        valid = length_ok & header_ok & (received == crc)
        payloads = frames[:, HEADER_LEN : HEADER_LEN + self.payload_size]
        return TableParse(
            valid, frames, self.payload_size, _records(payloads, self.codec._payload_dtype)
        )
