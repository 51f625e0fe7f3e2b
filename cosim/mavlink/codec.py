"""Batched MAVLink 2 codec: pack/parse many frames of one message type with numpy.

Byte-identical to pymavlink (the test oracle) for unsigned MAVLink 2 frames. The frame is
``0xFD, len, incompat, compat, seq, sysid, compid, msgid[3], payload[len], crc[2]``; the
payload is truncated after its last non-zero byte (at least one byte kept) and the checksum is
CRC-16/MCRF4XX over bytes ``1 .. end of payload`` followed by the message's CRC_EXTRA byte.

numpy writes the fields: `pack` casts them into untruncated frames through a structured
dtype, and `parse` reads them through one (lazily, `FieldViews`). Everything per frame runs
in the compiled passes of `cosim.mavlink.wire`: truncation, length byte, CRC and
concatenation when packing (`finish_frames`), the header and CRC checks when parsing
(`check_uniform` for frames of one length, `check_mixed` for frames copied into
zero-padded rows). The table-driven numpy method the codec used before (the CRC as an
affine map over GF(2): one table look-up per byte column, XOR-reduced) lives on as the
passes' oracle in ``tests/reference/codec.py``.

Batches of frames and their rows are `cosim.mavlink.frames`' (`FrameBatch`, `frame_msgids`,
`split_by_msgid` and `uniform_width` are importable from here as well).

Thread safety: a codec holds read-only layouts and a read-only frame template (replaced,
never written, when a larger batch needs a larger one); the compiled passes release the GIL
and touch only their arguments.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Callable, Mapping, Sequence
from typing import TypeVar

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink import wire
from cosim.mavlink.frames import (
    FrameBatch,
    frame_msgids,
    padded_rows,
    split_by_msgid,
    uniform_offsets,
    uniform_width,
)
from cosim.mavlink.wire import CRC_LEN, HEADER_LEN, MAGIC_V2, MAX_UNSIGNED_FRAME_LEN

T = TypeVar("T", bound=tuple)

__all__ = [
    "BatchCodec",
    "FieldViews",
    "FrameBatch",
    "ParsedBatch",
    "check_uint32",
    "frame_msgids",
    "split_by_msgid",
    "uniform_width",
]

_POLY_REFLECTED = 0x8408
_STRUCT_TO_NUMPY = {
    "b": "i1", "B": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4",
    "q": "<i8", "Q": "<u8", "f": "<f4", "d": "<f8",
}  # fmt: skip
_PLAIN_SCALARS = (int, float)
_INTEGERS = (int, np.integer)


# ----------------------------------------------------------------------------- CRC table


def _byte_table() -> np.ndarray:
    """CRC-16/MCRF4XX state after one byte from state 0 (reflected poly 0x8408), per byte.

    The compiled passes run the CRC byte by byte through this table.
    """
    s = np.arange(256, dtype=np.uint32)
    for _ in range(8):
        s = np.where(s & 1, (s >> 1) ^ _POLY_REFLECTED, s >> 1)
    return s.astype(np.uint16)


_BYTE_TABLE = _byte_table()


class FieldViews(Mapping):
    """Read-only mapping field name → per-frame values, each view made on first access.

    A receiver usually reads a few of a message's fields (the compiled ones none):
    making the records and all the views up front would cost about a microsecond per
    field and batch. `records` makes the structured records when a field is first read.
    """

    __slots__ = ("_make_records", "_names", "_records", "_views")

    def __init__(self, records: Callable[[], np.ndarray], names: tuple[str, ...]) -> None:
        self._make_records, self._names, self._views = records, names, {}
        self._records: np.ndarray | None = None

    def __getitem__(self, name: str) -> np.ndarray:
        view = self._views.get(name)
        if view is None:
            if name not in self._names:
                raise KeyError(name)
            if self._records is None:
                self._records = self._make_records()
                self._records.flags.writeable = False  # views may alias the batch's buffer
            view = self._views[name] = self._records[name]
        return view

    def __iter__(self):
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)


class ParsedBatch:
    """Decoded fields (wire dtypes) of every frame, its validity, and its header ids.

    Arrays are read-only views (of the batch's own buffer when all frames have one length:
    zero-copy); copy them to modify. Fields of invalid frames hold whatever their bytes
    decode to. Field views are made when first read.
    """

    __slots__ = ("fields", "payload_len", "rows", "valid")

    fields: Mapping[str, np.ndarray]
    valid: np.ndarray  # bool (n,)
    #: the frames as (n, width) read-only bytes, for compiled readers (`wire.read_*`);
    #: payload bytes at or past HEADER_LEN + payload_len are truncated zeros, not stored
    rows: np.ndarray
    payload_len: int

    @classmethod
    def _make(
        cls, fields: Mapping[str, np.ndarray], valid: np.ndarray, rows: np.ndarray, plen: int
    ) -> ParsedBatch:
        """Construct from field views, validity and the frames' rows."""
        parsed = object.__new__(cls)
        parsed.fields, parsed.valid, parsed.rows, parsed.payload_len = fields, valid, rows, plen
        return parsed

    @property
    def seq(self) -> np.ndarray:
        """Sequence number of each frame (uint8)."""
        return self.rows[:, 4]

    @property
    def sysid(self) -> np.ndarray:
        """Sender system id of each frame (uint8)."""
        return self.rows[:, 5]

    @property
    def compid(self) -> np.ndarray:
        """Sender component id of each frame (uint8)."""
        return self.rows[:, 6]


def check_uint32(name: str, value: int) -> None:
    """Raise like the codec's cast does for a value a uint32 field cannot hold."""
    if not 0 <= value <= 0xFFFF_FFFF:
        raise OverflowError(f"{name} = {value} does not fit a uint32 field")


# ----------------------------------------------------------------------------- codec

Layout = list[tuple[str, "str | tuple[str, tuple[int]]", int]]


def _payload_layout(msg_class: type[mav.MAVLink_message]) -> Layout:
    """(name, numpy format, payload offset) per field in wire order, from the struct format.

    The struct format (not `fieldtypes`, which is in declaration order) is the wire truth; it
    includes MAVLink 2 extension fields, which follow the size-sorted base fields unsorted.
    """
    fmt = msg_class.unpacker.format
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    tokens = re.findall(r"(\d*)([a-zA-Z])", fmt.lstrip("<"))
    names = list(msg_class.ordered_fieldnames)
    if len(tokens) != len(names):
        raise ValueError(f"{msg_class.msgname}: format {fmt!r} does not match its fields")
    layout: Layout = []
    offset = 0
    for name, (count, code) in zip(names, tokens, strict=True):
        if code == "s":
            np_fmt: str | tuple[str, tuple[int]] = f"S{int(count or 1)}"
        elif count:
            np_fmt = (_STRUCT_TO_NUMPY[code], (int(count),))
        else:
            np_fmt = _STRUCT_TO_NUMPY[code]
        layout.append((name, np_fmt, offset))
        offset += struct.calcsize("<" + count + code)
    if offset != msg_class.unpacker.size:
        raise ValueError(f"{msg_class.msgname}: payload layout size mismatch")
    return layout


# Overlapping header views (names start with "_" so they never clash with MAVLink fields).
_HEADER_FIELDS: Layout = [
    ("_h01", "<u2", 0),  # magic, len
    ("_h69", "<u4", 6),  # compid, msgid[3]
    ("_seq", "u1", 4),
    ("_sysid", "u1", 5),
    ("_compid", "u1", 6),
]


def _struct_dtype(fields: Layout, itemsize: int) -> np.dtype:
    """Packed little-endian structured dtype with explicit (possibly overlapping) offsets."""
    return np.dtype(
        {
            "names": [f[0] for f in fields],
            "formats": [f[1] for f in fields],
            "offsets": [f[2] for f in fields],
            "itemsize": itemsize,
        }
    )


def _batch_len(value: object, frame_ndim: int) -> int | None:
    """Number of frames implied by `value` (None for a value broadcast to every frame)."""
    ndim = value.ndim if isinstance(value, np.ndarray) else np.ndim(value)
    if ndim == frame_ndim + 1:
        return len(value)  # type: ignore[arg-type]
    if ndim == frame_ndim:
        return None
    raise ValueError(f"expected a {frame_ndim}-d value per frame, got {ndim}-d")


class BatchCodec:
    """Packs/parses many MAVLink 2 frames of one message type: the fields through numpy
    structured dtypes, framing and checks in the compiled passes of `cosim.mavlink.wire`."""

    def __init__(self, msg_class: type[mav.MAVLink_message]) -> None:
        """Derive wire layout and dtypes from a pymavlink message class."""
        self.msg_class = msg_class
        self.msg_id: int = int(msg_class.id)
        self.crc_extra: int = int(msg_class.crc_extra)
        layout = _payload_layout(msg_class)
        self.field_names: tuple[str, ...] = tuple(f[0] for f in layout)
        self.payload_size: int = int(msg_class.unpacker.size)
        self.frame_size: int = HEADER_LEN + self.payload_size + CRC_LEN
        # char arrays ("S<k>") take one value per frame, other arrays a 1-d value per frame
        self._frame_ndim = {name: int(not isinstance(fmt, str)) for name, fmt, _ in layout}
        self._payload_dtype = _struct_dtype(layout, self.payload_size)
        self._in_frame: Layout = [(n, f, o + HEADER_LEN) for n, f, o in layout]
        # header views and every field, over an untruncated frame
        self._full_dtype = _struct_dtype([*_HEADER_FIELDS, *self._in_frame], self.frame_size)
        self._template_buf = np.zeros(0, dtype=np.uint8)
        self._offsets_cache: dict[tuple[str, ...], np.ndarray] = {}

    # ------------------------------------------------------------------ helpers

    def _template(self, n: int) -> np.ndarray:
        """Fresh writable n-frame buffer: zeros with magic, len=P and msgid filled in."""
        size = n * self.frame_size
        if len(self._template_buf) < size:
            rows = max(n, 2 * len(self._template_buf) // self.frame_size, 128)
            buf = np.zeros(rows * self.frame_size, dtype=np.uint8)
            rec = np.frombuffer(buf, self._full_dtype)
            rec["_h01"] = MAGIC_V2 | (self.payload_size << 8)
            rec["_h69"] = self.msg_id << 8
            buf.setflags(write=False)
            self._template_buf = buf
        return self._template_buf[:size].copy()

    def _batch_size(self, fields: Mapping[str, object], ids: Sequence[object]) -> int:
        """Number of frames implied by the per-frame inputs (1 if everything is scalar)."""
        for v in ids:
            if isinstance(v, np.ndarray) and v.ndim == 1:
                return len(v)
        for name, value in fields.items():
            ndim = self._frame_ndim.get(name)
            if ndim is None:
                raise KeyError(f"{self.msg_class.msgname} has no field {name!r}")
            n = _batch_len(value, ndim)
            if n is not None:
                return n
        for v in ids:
            n = _batch_len(v, 0)
            if n is not None:
                return n
        return 1

    # ------------------------------------------------------------------ pack

    def pack(
        self,
        fields: Mapping[str, np.ndarray | float | int | bytes],
        *,
        sysid: np.ndarray | int,
        compid: np.ndarray | int = 1,
        seq: np.ndarray | int = 0,
    ) -> FrameBatch:
        """Encode n frames; fields are length-n arrays ((n, k) for arrays) or broadcast scalars.

        Missing fields are zero. Values are cast like numpy assignment (floats round to
        float32, integer arrays wrap, out-of-range Python ints raise); seq/sysid/compid wrap
        mod 256.
        """
        return self.finish_rows(self.write_rows(fields, sysid=sysid, compid=compid, seq=seq))

    def write_rows(
        self,
        fields: Mapping[str, np.ndarray | float | int | bytes],
        *,
        sysid: np.ndarray | int,
        compid: np.ndarray | int = 1,
        seq: np.ndarray | int = 0,
    ) -> np.ndarray:
        """The first half of `pack`: writable (n, 12+P) untruncated frames holding the fields
        and ids, not yet truncated or checksummed (`finish_rows` does that)."""
        n = self._batch_size(fields, (sysid, compid, seq))
        raw = self._template(n)
        rec = np.frombuffer(raw, self._full_dtype)
        for name, value in fields.items():
            if name not in self._frame_ndim:
                raise KeyError(f"{self.msg_class.msgname} has no field {name!r}")
            if value.__class__ in _PLAIN_SCALARS and value == 0 and math.copysign(1, value) > 0:
                continue  # +0 needs no write into the zeroed buffer (-0.0 does)
            rec[name] = value
        for key, value in (("_seq", seq), ("_sysid", sysid), ("_compid", compid)):
            rec[key] = int(value) & 0xFF if isinstance(value, _INTEGERS) else value
        return raw.reshape(n, self.frame_size)

    def template_rows(self, n: int) -> np.ndarray:
        """Writable (n, 12+P) untruncated frames, all zero but magic and msgid: for compiled
        packers that write fields themselves (`wire.write_*`), then `finish_rows`."""
        return self._template(n).reshape(n, self.frame_size)

    def untruncated_rows(self, rows: np.ndarray) -> np.ndarray:
        """Rows of received frames of this message (any width: cut or zero-extended) as the
        writable untruncated (n, 12+P) frames `finish_rows` takes: header and payload kept,
        zero past each payload (the old checksum, a newer dialect's extension bytes)."""
        n, width = rows.shape
        out = np.zeros((n, self.frame_size), dtype=np.uint8)
        cut = min(width, self.frame_size)
        out[:, :cut] = rows[:, :cut]
        ends = HEADER_LEN + np.minimum(out[:, 1].astype(np.int64), self.payload_size)
        out[np.arange(self.frame_size) >= ends[:, None]] = 0
        return out

    def finish_rows(self, frames: np.ndarray) -> FrameBatch:
        """Truncate, checksum and concatenate untruncated frames (the end of `pack`)."""
        n = len(frames)
        buf, offsets, width = wire.finish_frames(frames, self.crc_extra, _BYTE_TABLE)
        if width >= 0:
            return FrameBatch._make(buf, uniform_offsets(n, width), width)
        return FrameBatch._make(buf, offsets)

    # ------------------------------------------------------------------ parse

    def parse(self, batch: FrameBatch) -> ParsedBatch:
        """Decode every frame; `valid` is False for frames that fail any check (never raises).

        Invalid: magic other than 0xFD (MAVLink 1 included), a len byte that disagrees with the
        frame size, incompat_flags != 0 (signed frames are not supported), another msgid, a
        bad checksum. Truncated payloads are zero-padded; a payload longer than this
        message's (a newer dialect's extensions) is checked in full and cut to it, as
        pymavlink does.
        """
        width = uniform_width(batch)
        if 0 <= width - HEADER_LEN - CRC_LEN <= self.payload_size:
            n, start = len(batch), int(batch.offsets[0])
            buf = batch.buf[start : start + n * width]
            return self._parse_uniform(buf, n, width - HEADER_LEN - CRC_LEN)
        return self._parse_mixed(batch)

    def _parse_uniform(self, buf: np.ndarray, n: int, plen: int) -> ParsedBatch:
        """Parse n back-to-back frames of one length (the common case: no gathering, no copy)."""
        width = HEADER_LEN + plen + CRC_LEN
        frames = buf.reshape(n, width)
        frames.flags.writeable = False  # exposed as ParsedBatch.rows
        valid = wire.check_uniform(frames, self.msg_id, self.crc_extra, _BYTE_TABLE)
        if plen == self.payload_size:  # views of the batch's own bytes

            def records() -> np.ndarray:
                """Records over the batch's own bytes."""
                return np.frombuffer(buf, self._full_dtype)

        else:  # truncated payloads: zero-padded copies

            def records() -> np.ndarray:
                """Records of the payloads, zero-padded to the full payload."""
                padded = np.zeros((n, self.payload_size), dtype=np.uint8)
                padded[:, :plen] = frames[:, HEADER_LEN : HEADER_LEN + plen]
                return np.frombuffer(padded, self._payload_dtype)

        return self._result(records, valid, frames, plen)

    def _parse_mixed(self, batch: FrameBatch) -> ParsedBatch:
        """Parse frames of differing lengths: copy each into a zero-padded (n, 12+P) row."""
        frames, lengths = padded_rows(batch, self.frame_size)
        valid = wire.check_mixed(frames, lengths, self.msg_id, self.crc_extra, _BYTE_TABLE)
        if len(lengths) and int(lengths.max()) > self.frame_size:
            self._accept_extended(batch, frames, lengths, valid)
        frames.flags.writeable = False  # exposed as ParsedBatch.rows
        return self._result(
            lambda: np.frombuffer(frames, self._full_dtype), valid, frames, self.payload_size
        )

    def _accept_extended(
        self, batch: FrameBatch, frames: np.ndarray, lengths: np.ndarray, valid: np.ndarray
    ) -> None:
        """Frames longer than 12+P: valid if whole and checked over their full payload (a
        newer dialect's extension fields, which pymavlink and the C library accept and
        ignore); their rows then keep the first P payload bytes. Updates valid and frames."""
        idx = np.flatnonzero(lengths > self.frame_size)
        wide, wide_lengths = padded_rows(batch, MAX_UNSIGNED_FRAME_LEN, idx)
        ok = wire.check_mixed(wide, wide_lengths, self.msg_id, self.crc_extra, _BYTE_TABLE)
        if ok.any():
            valid[idx[ok]] = True
            frames[idx[ok]] = wide[ok, : self.frame_size]

    def _result(self, records, valid: np.ndarray, rows: np.ndarray, plen: int) -> ParsedBatch:
        """Bundle the lazily made field views of `records()` with the frames' rows."""
        fields = FieldViews(records, self.field_names)
        return ParsedBatch._make(fields, valid, rows, plen)

    def layout(self, cls: type[T]) -> T:
        """Byte offsets in the frame of the fields a NamedTuple class names, as that class:
        what compiled readers and writers take (fields read by name, not position)."""
        where = {name: off for name, _, off in self._in_frame}
        missing = [f for f in cls._fields if f not in where]
        if missing:
            raise KeyError(f"{self.msg_class.msgname} has no field(s) {missing}")
        return cls(**{f: int(where[f]) for f in cls._fields})

    def offsets_of(self, names: Sequence[str]) -> np.ndarray:
        """Byte offsets in the frame of the named fields (for `wire.read_*`)."""
        key = tuple(names)
        cached = self._offsets_cache.get(key)
        if cached is None:
            where = {name: off for name, _, off in self._in_frame}
            cached = np.array([where[name] for name in key], dtype=np.int64)
            cached.setflags(write=False)
            self._offsets_cache[key] = cached
        return cached
