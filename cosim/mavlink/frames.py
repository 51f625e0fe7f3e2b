"""Batches of MAVLink frames laid end to end (`FrameBatch`) and their row layouts.

A batch is one byte buffer and the offsets of its frames, as senders pack and sockets
carry them. Receivers and the fuzzer need frames as rows of one width instead: the
zero-padded rows (`padded_rows`) every parser, check and damage pass reads, and their
inverse (`rows_batch`). Also here: the message id of each frame and the split of a
batch by message id, both read from the frames' headers.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from cosim.mavlink import wire
from cosim.mavlink.wire import CRC_LEN, HEADER_LEN, MAGIC_V2


@lru_cache(maxsize=64)
def _prefix_masks(width: int) -> np.ndarray:
    """(width+1, width) bool: row k keeps the first k columns (row gather = per-frame mask)."""
    masks = np.arange(width) < np.arange(width + 1)[:, None]
    masks.setflags(write=False)
    return masks


def _segment_index(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Flat indices of the concatenated segments buf[starts[i] : starts[i] + lengths[i]]."""
    total = int(lengths.sum())
    out_starts = np.cumsum(lengths) - lengths
    return np.arange(total, dtype=np.int64) + np.repeat(starts - out_starts, lengths)


def padded_rows(
    batch: FrameBatch, size: int, idx: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(rows, lengths): the first `size` bytes of each frame (of frames `idx`, integer
    indices, in that order) in a zeroed (k, size) row, and the frames' lengths on the wire,
    not cut to `size` (negative ones, from decreasing offsets, count as 0).

    The one way frames become rows: the parsers, the refusal reasons, the radio's check
    of any message and the fuzzer all read frames through it.
    """
    width = uniform_width(batch)
    if width >= 0:  # frames of one length: a strided copy
        n, start = len(batch), int(batch.offsets[0])
        cut = min(width, size)
        view = batch.buf[start : start + n * width].reshape(n, width)[:, :cut]
        if idx is not None:
            view = view[idx]
        rows = np.zeros((len(view), size), dtype=np.uint8)
        rows[:, :cut] = view
        return rows, np.full(len(view), width, dtype=np.int64)
    if idx is not None:
        batch = batch.select(idx)
    buf, offsets = batch.buf, batch.offsets
    lengths = np.maximum(offsets[1:] - offsets[:-1], 0)
    copied = np.minimum(lengths, size)
    rows = np.zeros((len(lengths), size), dtype=np.uint8)
    keep = _prefix_masks(size)[copied]
    if int(offsets[-1] - offsets[0]) == int(copied.sum()):  # no frame longer than a row
        rows[keep] = buf[offsets[0] : offsets[-1]]
    else:
        rows[keep] = buf[_segment_index(offsets[:-1], copied)]
    return rows, lengths


def rows_batch(rows: np.ndarray, lengths: np.ndarray) -> FrameBatch:
    """The first lengths[r] bytes of each row r, laid end to end: `padded_rows` undone."""
    kept = rows[np.arange(rows.shape[1]) < lengths[:, None]]
    return FrameBatch(kept, offsets_of_lengths(lengths))


def offsets_of_lengths(lengths: np.ndarray) -> np.ndarray:
    """Offsets (n+1, int64) of segments laid end to end."""
    offsets = np.zeros(len(lengths) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    return offsets


@lru_cache(maxsize=512)
def uniform_offsets(n: int, width: int) -> np.ndarray:
    """Read-only offsets of n frames of `width` bytes each (shared between batches)."""
    offsets = np.arange(n + 1, dtype=np.int64) * width
    offsets.setflags(write=False)
    return offsets


@lru_cache(maxsize=512)
def _uniform_offsets_bytes(n: int, width: int) -> bytes:
    """`uniform_offsets` as bytes, for a memcmp-speed uniformity test."""
    return uniform_offsets(n, width).tobytes()


def uniform_width(batch: FrameBatch) -> int:
    """Common frame length of a batch if every frame has it (checked at memcmp speed), or -1
    if its frames differ; cached on the batch."""
    width = batch.__dict__.get("_width")
    if width is None:
        width = _compute_uniform_width(batch.offsets)
        object.__setattr__(batch, "_width", width)
    return width


def _compute_uniform_width(offsets: np.ndarray) -> int:
    """Common length of the segments delimited by `offsets`, or -1 if they differ (or none)."""
    n = len(offsets) - 1
    if n == 0:
        return -1
    start, end = int(offsets[0]), int(offsets[-1])
    width, rem = divmod(end - start, n)
    if rem:
        return -1
    rel = offsets if start == 0 else offsets - start
    return width if rel.tobytes() == _uniform_offsets_bytes(n, width) else -1


@dataclass(frozen=True, eq=False)
class FrameBatch:
    """Concatenated frames: buf (uint8 1-D), offsets (int64, n+1); frame i is buf[o[i]:o[i+1]].

    Treat both arrays as read-only: batches may share them (offsets of equal-length frames are
    a cached read-only array). Offsets must be non-decreasing.
    """

    buf: np.ndarray
    offsets: np.ndarray

    def __post_init__(self) -> None:
        """Coerce to uint8/int64 1-D arrays and check the offsets stay inside buf."""
        buf = np.ascontiguousarray(self.buf, dtype=np.uint8).reshape(-1)
        offsets = np.asarray(self.offsets, dtype=np.int64).reshape(-1)
        if len(offsets) == 0 or offsets[0] < 0 or offsets[-1] > len(buf):
            raise ValueError("offsets must be non-empty and lie within buf")
        object.__setattr__(self, "buf", buf)
        object.__setattr__(self, "offsets", offsets)

    @classmethod
    def _make(cls, buf: np.ndarray, offsets: np.ndarray, width: int | None = None) -> FrameBatch:
        """Construct from well-formed arrays (no coercion or checks); `width`: known uniform."""
        batch = object.__new__(cls)
        object.__setattr__(batch, "buf", buf)
        object.__setattr__(batch, "offsets", offsets)
        if width is not None:
            object.__setattr__(batch, "_width", width)
        return batch

    def __len__(self) -> int:
        """Number of frames."""
        return len(self.offsets) - 1

    def lengths(self) -> np.ndarray:
        """Byte length of each frame (int64)."""
        return np.diff(self.offsets)

    def frame(self, i: int) -> bytes:
        """Frame i as bytes."""
        return self.buf[self.offsets[i] : self.offsets[i + 1]].tobytes()

    def frames(self) -> list[bytes]:
        """All frames as a list of bytes (e.g. to hand to a socket or to pymavlink)."""
        data = self.buf.tobytes()
        bounds = self.offsets.tolist()
        return [data[a:b] for a, b in itertools.pairwise(bounds)]

    @staticmethod
    def from_frames(frames: Sequence[bytes]) -> FrameBatch:
        """Batch of the given frames (copied into one writable buffer)."""
        lengths = np.fromiter(map(len, frames), dtype=np.int64, count=len(frames))
        buf = np.frombuffer(bytearray(b"".join(frames)), dtype=np.uint8)
        return FrameBatch._make(buf, offsets_of_lengths(lengths))

    def select(self, idx: np.ndarray | Sequence[int]) -> FrameBatch:
        """Subset of frames by integer indices or boolean mask, in the order given."""
        idx = np.asarray(idx)
        if idx.dtype.kind not in "biu":
            idx = idx.astype(np.intp)  # e.g. an empty list
        width = uniform_width(self)
        if width >= 0:
            n = len(self.offsets) - 1
            start = int(self.offsets[0])
            rows = self.buf[start : start + n * width].reshape(n, width)[idx]
            return FrameBatch._make(rows.reshape(-1), uniform_offsets(len(rows), width), width)
        n = len(self.offsets) - 1
        if idx.dtype == bool:
            if idx.shape != (n,):
                raise IndexError(f"boolean mask of shape {idx.shape} for a batch of {n}")
            idx = np.flatnonzero(idx)
        idx = np.where(idx < 0, idx + n, idx).astype(np.int64)
        if len(idx) and (idx.min() < 0 or idx.max() >= n):
            raise IndexError(f"frame index out of range for a batch of {n}")
        return FrameBatch._make(*wire.gather_segments(self.buf, self.offsets, idx))

    @staticmethod
    def concat(batches: Sequence[FrameBatch]) -> FrameBatch:
        """All frames of `batches`, in order, as one batch."""
        if not batches:
            return FrameBatch._make(np.zeros(0, np.uint8), np.zeros(1, np.int64))
        bufs = [b.buf[b.offsets[0] : b.offsets[-1]] for b in batches]
        shifts = np.cumsum([0] + [len(b) for b in bufs])
        offs = [b.offsets[:-1] - b.offsets[0] + s for b, s in zip(batches, shifts, strict=False)]
        hints = {b.__dict__.get("_width", -1) for b in batches if len(b)}
        width = hints.pop() if len(hints) == 1 else None  # all known and equal: stays uniform
        buf, offsets = np.concatenate(bufs), np.concatenate([*offs, shifts[-1:]])
        return FrameBatch._make(buf, offsets, width if width is not None and width >= 0 else None)


def frame_msgids(batch: FrameBatch) -> np.ndarray:
    """MAVLink 2 message id of each frame (int64); -1 when too short or not 0xFD-framed."""
    starts = batch.offsets[:-1]
    if len(batch.buf) == 0:
        return np.full(len(starts), -1, dtype=np.int64)
    buf = batch.buf

    def byte(k: int) -> np.ndarray:
        """Header byte k of every frame (clipped reads; masked out below)."""
        return buf.take(starts + k, mode="clip").astype(np.int64)

    ok = ((batch.offsets[1:] - starts) >= HEADER_LEN) & (byte(0) == MAGIC_V2)
    return np.where(ok, byte(7) | (byte(8) << 8) | (byte(9) << 16), -1)


def split_by_msgid(batch: FrameBatch) -> list[tuple[int, np.ndarray | None]]:
    """(msgid, rows) groups of a batch in msgid order; rows is None for a one-type batch.

    The common case — frames of one length and one type, as a sender batches them —
    is recognised on a strided view of the msgid bytes, without a per-frame decode
    (the parser still checks every frame's magic, length, msgid and CRC).
    """
    n = len(batch)
    if n == 0:
        return []
    width = uniform_width(batch)  # cached: the parser reuses it
    if width >= HEADER_LEN + CRC_LEN:
        start = int(batch.offsets[0])
        head = batch.buf[start : start + n * width].reshape(n, width)[:, 7:10].tobytes()
        if head == head[:3] * n:  # every frame's 3 msgid bytes equal the first's
            return [(int.from_bytes(head[:3], "little"), None)]
    ids = frame_msgids(batch)
    return [(int(m), np.flatnonzero(ids == m)) for m in np.unique(ids)]
