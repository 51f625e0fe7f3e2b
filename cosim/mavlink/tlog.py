"""MAVLink telemetry logs (.tlog): every frame on every link, stamped with simulated time.

A tlog is a sequence of records: an 8-byte big-endian timestamp in microseconds,
then one raw MAVLink frame. pymavlink's `mavutil.mavlink_connection(path)` and
`mavlogdump.py` read it. Records are assembled for a whole batch at once.
"""

from __future__ import annotations

from pathlib import Path
from typing import IO

import numpy as np

from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.wire import (
    CRC_LEN,
    HEADER_LEN,
    HEADER_LEN_V1,
    IFLAG_SIGNED,
    MAGIC_V2,
    SIGNATURE_LEN,
)

STAMP_LEN = 8


def tlog_records(t_us: int, batch: FrameBatch) -> bytes:
    """The tlog bytes of every frame of `batch`, all stamped t_us."""
    n = len(batch)
    if n == 0:
        return b""
    lengths = batch.lengths()
    out = np.empty(int(lengths.sum()) + STAMP_LEN * n, dtype=np.uint8)
    starts = np.concatenate([[0], np.cumsum(lengths + STAMP_LEN)[:-1]])
    stamp = np.frombuffer(int(t_us).to_bytes(STAMP_LEN, "big"), dtype=np.uint8)
    out[(starts[:, None] + np.arange(STAMP_LEN)).ravel()] = np.tile(stamp, n)
    is_frame = np.ones(len(out), dtype=bool)
    is_frame[(starts[:, None] + np.arange(STAMP_LEN)).ravel()] = False
    begin, end = int(batch.offsets[0]), int(batch.offsets[-1])
    out[is_frame] = batch.buf[begin:end]
    return out.tobytes()


class TlogWriter:
    """Appends batches to a tlog file; flushes now and then so a crash loses little."""

    def __init__(self, path: Path, flush_every: int = 2000) -> None:
        self.path = path
        self.frames = 0
        self.flush_every = flush_every
        self._since_flush = 0
        self._fh: IO[bytes] | None = path.open("wb")

    def write(self, t_us: int, batch: FrameBatch) -> None:
        """Record every frame of the batch at simulated time t_us."""
        if self._fh is None or len(batch) == 0:
            return
        self._fh.write(tlog_records(t_us, batch))
        self.frames += len(batch)
        self._since_flush += 1
        if self._since_flush >= self.flush_every:
            self._fh.flush()
            self._since_flush = 0

    def close(self) -> None:
        """Flush and close (safe to call twice)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def read_tlog(path: Path) -> list[tuple[int, bytes]]:
    """(t_us, frame bytes) records of a tlog, by its own framing (for tests and replay)."""
    data = path.read_bytes()
    out, pos = [], 0
    while pos + STAMP_LEN + 3 <= len(data):
        t_us = int.from_bytes(data[pos : pos + STAMP_LEN], "big")
        start = pos + STAMP_LEN
        magic, plen = data[start], data[start + 1]
        size = (HEADER_LEN if magic == MAGIC_V2 else HEADER_LEN_V1) + plen + CRC_LEN
        if magic == MAGIC_V2 and data[start + 2] & IFLAG_SIGNED:
            size += SIGNATURE_LEN
        out.append((t_us, data[start : start + size]))
        pos = start + size
    return out
