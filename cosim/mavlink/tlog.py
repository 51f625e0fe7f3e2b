"""MAVLink telemetry logs (.tlog): every frame on every link, stamped with simulated time.

A tlog is a sequence of records: an 8-byte big-endian timestamp in microseconds,
then one raw MAVLink frame. pymavlink's `mavutil.mavlink_connection(path)` and
`mavlogdump.py` read it. Records are assembled for a whole batch at once.

One tlog per MAVLink network (`cosim.mavlink.messages.network_of`: 254 MAPs each), so
that (file, system id) names exactly one MAP: network 0 is the path given (`run.tlog`),
network g ≥ 1 its sibling `run.net{g}.tlog` (`network_path`; the `.net{g}` goes before
the last suffix, so tools that pick logs by `.tlog` still do). A frame goes to the file
of the MAP it belongs to (`TlogWriter.write`'s `owner`); the ground station's go to
every file, as it talks on every network's channel. A run of ≤ 254 MAPs writes one file.

Reading (`scan_tlog`, behind `read_tlog` and `cosim replay`) resynchronises: a record
whose frame fails its checks (magic, length, CRC) is skipped by scanning forward byte by
byte to the next timestamp followed by a frame whose CRC checks, and a record whose
timestamp disagrees with its neighbours is dropped (`stamps_plausible`). What was
skipped is counted (`TlogDamage`), so a damaged log replays what is valid.
"""

from __future__ import annotations

import itertools
import logging
import re
import shutil
import tempfile
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import IO

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.core.jit import jit
from cosim.mavlink.codec import _BYTE_TABLE, FrameBatch
from cosim.mavlink.messages import network_of
from cosim.mavlink.wire import (
    CRC_LEN,
    HEADER_LEN,
    HEADER_LEN_V1,
    IFLAG_SIGNED,
    MAGIC_V1,
    MAGIC_V2,
    SIGNATURE_LEN,
    _crcs,
)

log = logging.getLogger(__name__)

STAMP_LEN = 8
MIN_FRAME_LEN = HEADER_LEN_V1 + CRC_LEN  # a MAVLink 1 frame with an empty payload
MIN_RECORD_LEN = STAMP_LEN + MIN_FRAME_LEN
#: a stamp jumping back by more than this from its neighbours is damage …
STAMP_BACK_US = 1_000_000
#: … and so is one jumping forward by more than this (a longer silence is not believed)
STAMP_FORWARD_US = 60_000_000
STAMP_WINDOW = 8  # records on each side whose median stamp a record is judged against
#: consecutive records of unknown message ids believed on their framing alone (see scan)
UNKNOWN_RUN = 32
FRAME_BAD, FRAME_OK, FRAME_UNKNOWN = 0, 1, 2  # verdicts of `_frame_at`


@cache
def dialect_tables() -> tuple[np.ndarray, np.ndarray]:
    """CRC_EXTRA (−1: unknown) and longest payload per message id, read-only.

    From pymavlink's `all` dialect (common, which the codec speaks, plus ArduPilot's and
    the others, with the same values for common's ids), so that real vehicles' logs are
    checked too; loaded at the first scan (importing it takes ~50 ms).
    """
    try:
        from pymavlink.dialects.v20 import all as dialect
    except ImportError:  # a pymavlink built without it
        dialect = mav
    size = max(dialect.mavlink_map) + 1
    crc_extra = np.full(size, -1, dtype=np.int64)
    max_payload = np.zeros(size, dtype=np.int64)
    for msg_id, cls in dialect.mavlink_map.items():
        crc_extra[msg_id] = cls.crc_extra
        max_payload[msg_id] = cls.unpacker.size
    crc_extra.setflags(write=False)
    max_payload.setflags(write=False)
    return crc_extra, max_payload


# ----------------------------------------------------------------------------- writing


#: batches up to this many frames are stamped in plain Python (a served run taps one
#: datagram at a time: the array path cost ~100 µs a call, most of a session's CPU)
SMALL_BATCH = 16


def tlog_records(t_us: int, batch: FrameBatch) -> bytes:
    """The tlog bytes of every frame of `batch`, all stamped t_us."""
    n = len(batch)
    if n == 0:
        return b""
    if n <= SMALL_BATCH:
        stamp = int(t_us).to_bytes(STAMP_LEN, "big")
        data, bounds = batch.buf, batch.offsets.tolist()
        return b"".join(stamp + data[a:b].tobytes() for a, b in itertools.pairwise(bounds))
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


def network_path(path: Path, network: int) -> Path:
    """The tlog of `network` in a run logged to `path`: path itself for network 0, else
    the sibling `STEM.net{network}SUFFIX` (run.tlog → run.net1.tlog)."""
    if network == 0:
        return path
    return path.with_name(f"{path.stem}.net{network}{path.suffix}")


def network_of_path(path: Path) -> int:
    """The network a tlog's name says it holds (`network_path`'s naming; 0 otherwise)."""
    found = re.fullmatch(r".+\.net([1-9][0-9]*)(\.[^.]*)?", path.name)
    return int(found.group(1)) if found else 0


def network_paths(path: Path) -> dict[int, Path]:
    """{network: file} of the run logged to `path` that exist: path (network 0) and the
    siblings `network_path` names beside it, found by listing its directory."""
    pattern = re.compile(re.escape(path.stem) + r"\.net([1-9][0-9]*)" + re.escape(path.suffix))
    found = {0: path}
    if path.parent.is_dir():
        for sibling in path.parent.iterdir():
            match = pattern.fullmatch(sibling.name)
            if match and sibling.is_file():
                found[int(match.group(1))] = sibling
    return dict(sorted(found.items()))


def _all_shared(owner: np.ndarray) -> bool:
    """Whether every frame's owner is every network (−1)."""
    owner = np.asarray(owner)
    return len(owner) > 0 and int(owner.max()) < 0


class TlogWriter:
    """Appends batches to a run's tlogs, one per MAVLink network (module doc), opening a
    network's file at its first frame; flushes now and then so a crash loses little.

    Frames of every network (owner −1, the ground station's; every UDP datagram of
    `cosim serve`) go to every open file as they come. A file opened later must start
    with them too: they are spooled to an unnamed temporary file beside the tlog (on disk,
    never in memory: a served session writes them for hours) and copied from it into
    the new file. With `networks` (how many the run has) the spool is kept only while
    some network's file is not open yet: none for a run of one network.
    """

    def __init__(self, path: Path, flush_every: int = 2000, networks: int | None = None) -> None:
        self.path = path
        self.frames = 0  # frames handed in (a frame of every network counts once)
        self.flush_every = flush_every
        self.networks = networks  # how many networks the run has (None: not known)
        self._since_flush = 0
        self._files: dict[int, IO[bytes]] = {0: path.open("wb")}
        self._shared: IO[bytes] | None = None  # the spool of every-network records
        if networks is None or networks > 1:
            self._shared = tempfile.TemporaryFile(dir=path.parent, prefix=f".{path.name}.")  # noqa: SIM115 (closed by close())
        self._closed = False

    @property
    def paths(self) -> list[Path]:
        """The files written, network 0 first."""
        return [network_path(self.path, g) for g in sorted(self._files)]

    def write(self, t_us: int, batch: FrameBatch, owner: np.ndarray | None = None) -> None:
        """Record every frame of the batch at simulated time t_us, each in the tlog of
        its `owner` MAP's network (−1: every network; None: all in network 0)."""
        if self._closed or len(batch) == 0:
            return
        if owner is None:
            self._append(0, tlog_records(t_us, batch))
        elif _all_shared(owner):  # every served datagram: one set of records for all
            self._shared_only(tlog_records(t_us, batch))
        else:
            self._split(t_us, batch, np.asarray(network_of(owner)))
        self.frames += len(batch)
        self._since_flush += 1
        if self._since_flush >= self.flush_every:
            for fh in self._files.values():
                fh.flush()
            self._since_flush = 0

    def _split(self, t_us: int, batch: FrameBatch, net: np.ndarray) -> None:
        """The rows of each network (and those of every network) into its file."""
        everyone = net < 0
        for g in np.unique(net[~everyone]).tolist():
            self._open(g)
        if everyone.any() and self._shared is not None:
            self._shared.write(tlog_records(t_us, batch.select(np.flatnonzero(everyone))))
        for g in sorted(self._files):
            mine = (net == g) | everyone
            if mine.all():
                self._append(g, tlog_records(t_us, batch))
            elif mine.any():
                self._append(g, tlog_records(t_us, batch.select(np.flatnonzero(mine))))

    def _shared_only(self, records: bytes) -> None:
        """Records of every network's frames only: to the spool and every open file
        (what `_split` writes for such a batch, without splitting it)."""
        if self._shared is not None:
            self._shared.write(records)
        for g in sorted(self._files):
            self._append(g, records)

    def _open(self, network: int) -> None:
        """Open a network's file at its first frame, starting with the every-network
        records so far (copied from the spool); the spool goes once every network's
        file is open."""
        if network in self._files:
            return
        fh = self._files[network] = network_path(self.path, network).open("wb")
        if self._shared is not None:
            self._shared.seek(0)
            shutil.copyfileobj(self._shared, fh)  # leaves the spool at its end
        every_open = self.networks is not None and len(self._files) >= self.networks
        if self._shared is not None and every_open:
            self._shared.close()
            self._shared = None

    def _append(self, network: int, records: bytes) -> None:
        self._files[network].write(records)

    def close(self) -> None:
        """Flush and close every file, drop the spool (safe to call twice)."""
        if not self._closed:
            self._closed = True
            for fh in self._files.values():
                fh.close()
            if self._shared is not None:
                self._shared.close()
                self._shared = None


# ----------------------------------------------------------------------------- compiled scan


@jit
def _frame_at(data, s, crc_extra, max_payload, table, scratch):
    """(verdict, size) of a MAVLink 1 or 2 frame starting at data[s] (scratch: 1 int64).

    FRAME_OK: a known message id, a payload no longer than that message's and a matching
    CRC. FRAME_UNKNOWN: an id without CRC_EXTRA here, framing that fits the data.
    FRAME_BAD: anything else (bad magic, unknown incompat flags, cut short, bad CRC).
    """
    n = data.shape[0]
    if s + MIN_FRAME_LEN > n:
        return FRAME_BAD, 0
    magic, plen = data[s], np.int64(data[s + 1])
    if magic == MAGIC_V2:
        if s + HEADER_LEN > n or data[s + 2] & ~IFLAG_SIGNED:
            return FRAME_BAD, 0
        head = HEADER_LEN
        msg_id = (
            np.int64(data[s + 7]) | (np.int64(data[s + 8]) << 8) | (np.int64(data[s + 9]) << 16)
        )
        size = head + plen + CRC_LEN + (SIGNATURE_LEN if data[s + 2] & IFLAG_SIGNED else 0)
    elif magic == MAGIC_V1:
        head = HEADER_LEN_V1
        msg_id = np.int64(data[s + 5])
        size = head + plen + CRC_LEN
    else:
        return FRAME_BAD, 0
    if s + size > n:
        return FRAME_BAD, 0
    if msg_id >= crc_extra.shape[0] or crc_extra[msg_id] < 0:
        return FRAME_UNKNOWN, size
    if plen > max_payload[msg_id]:
        return FRAME_BAD, 0
    end = head + plen  # the checksum covers bytes 1 .. end − 1, then CRC_EXTRA
    scratch[0] = end
    crc = _crcs(data[s : s + end].reshape((1, end)), scratch, crc_extra[msg_id], table)[0]
    if data[s + end] != (crc & 0xFF) or data[s + end + 1] != (crc >> 8):
        return FRAME_BAD, 0
    return FRAME_OK, size


@jit
def _stamp_at(data, pos):
    """The big-endian 8-byte stamp at data[pos] (≥ 2^63 wraps negative: damage)."""
    t = np.int64(0)
    for b in range(STAMP_LEN):
        t = (t << 8) | np.int64(data[pos + b])
    return t


@jit
def _unknown_run_end(data, pos, crc_extra, max_payload, table, scratch, longest):
    """End of the run of unknown-id records from pos if its framing is confirmed, else −1.

    Confirmed: the run reaches a verified record, the end of the data (the bytes left
    hold no whole record) or `longest` records of consistent framing.
    """
    n = data.shape[0]
    q, count = pos, 0
    while True:
        if q + MIN_RECORD_LEN > n:
            return q
        verdict, size = _frame_at(data, q + STAMP_LEN, crc_extra, max_payload, table, scratch)
        if verdict == FRAME_OK:
            return q
        if verdict == FRAME_BAD:
            return -1
        q += STAMP_LEN + size
        count += 1
        if count >= longest:
            return q


@jit
def scan_frames(data, crc_extra, max_payload, table, longest):
    """(stamps, frame starts, frame lengths) of the records found in a tlog's bytes.

    Walks record by record while frames check; after a failure it moves one byte at a
    time until a stamp is followed by a frame of a known id whose CRC checks (unknown
    ids are never resynchronised on: 16 bits of CRC are what makes a match unlikely by
    chance). Records of unknown ids are kept only when met in step (after a good
    record) and confirmed by `_unknown_run_end`.
    """
    n = data.shape[0]
    cap = n // MIN_RECORD_LEN + 1
    stamps = np.empty(cap, dtype=np.int64)
    starts = np.empty(cap, dtype=np.int64)
    lengths = np.empty(cap, dtype=np.int64)
    scratch = np.empty(1, dtype=np.int64)
    k, pos, in_step = 0, 0, True
    while pos + MIN_RECORD_LEN <= n:
        verdict, size = _frame_at(data, pos + STAMP_LEN, crc_extra, max_payload, table, scratch)
        if verdict == FRAME_OK:
            end = pos + STAMP_LEN + size
        elif verdict == FRAME_UNKNOWN and in_step:
            end = _unknown_run_end(data, pos, crc_extra, max_payload, table, scratch, longest)
        else:
            end = -1
        if end < 0:
            in_step = False
            pos += 1
            continue
        while pos < end:  # one verified record, or a confirmed run of unknown ones
            if verdict != FRAME_OK:  # sizes of unknown ids: framing only, no CRC to redo
                size = _frame_at(data, pos + STAMP_LEN, crc_extra, max_payload, table, scratch)[1]
            stamps[k], starts[k], lengths[k] = _stamp_at(data, pos), pos + STAMP_LEN, size
            k += 1
            pos += STAMP_LEN + size
        in_step = True
    return stamps[:k].copy(), starts[:k].copy(), lengths[:k].copy()


@jit
def _median(values, scratch):
    """Median of a short float64 array (insertion sort into scratch)."""
    m = values.shape[0]
    for i in range(m):
        v, j = values[i], i
        while j > 0 and scratch[j - 1] > v:
            scratch[j] = scratch[j - 1]
            j -= 1
        scratch[j] = v
    h = m // 2
    return scratch[h] if m % 2 else 0.5 * (scratch[h - 1] + scratch[h])


@jit
def stamps_plausible(t_us, window, back_us, forward_us):
    """Which stamps agree with their neighbours: the medians of the `window` records
    before (past) and after (future) each one, so one damaged stamp poisons none.

    A step from a to b agrees when −back_us ≤ b − a ≤ forward_us. Where past and future
    agree with each other, a record must agree with both (an isolated jump is damage).
    Where they do not (a real jump in time lies in the window), it must agree with the
    side holding more records, or with either when they hold as many: near an end of
    the log, where one side is short, the short side may be the damage (or missing).
    Negative stamps (≥ 2^63 as unsigned) are damage.
    """
    n = t_us.shape[0]
    t = t_us.astype(np.float64)
    ok = np.ones(n, dtype=np.bool_)
    scratch = np.empty(window, dtype=np.float64)
    for k in range(n):
        if t_us[k] < 0:
            ok[k] = False
            continue
        n_past, n_future = min(k, window), min(n - 1 - k, window)
        if n_past == 0 and n_future == 0:
            continue  # a single record: nothing to judge it by
        past = _median(t[k - n_past : k], scratch) if n_past else 0.0
        future = _median(t[k + 1 : k + 1 + n_future], scratch) if n_future else 0.0
        ok_past = n_past > 0 and -back_us <= t[k] - past <= forward_us
        ok_future = n_future > 0 and -back_us <= future - t[k] <= forward_us
        if n_past and n_future and -back_us <= future - past <= forward_us:
            ok[k] = ok_past and ok_future
        elif n_past == n_future:
            ok[k] = ok_past or ok_future
        else:
            ok[k] = ok_past if n_past > n_future else ok_future
    return ok


# ----------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class TlogDamage:
    """What a scan skipped (bytes in no accepted record, and where they lie), and how
    many records it kept without a check."""

    skipped_bytes: int
    skipped_records: int  # estimate: each span's bytes over the mean record size, ≥ 1
    bad_stamps: int  # records whose frame checked but whose stamp was damage
    unchecked: int  # records kept of message ids without CRC_EXTRA (nothing to check)
    span_start: np.ndarray  # byte offset of each skipped span
    span_len: np.ndarray  # its length in bytes
    span_t_us: np.ndarray  # stamp of the record before it (at the start: of the first one)

    @classmethod
    def none(cls) -> TlogDamage:
        """Nothing skipped."""
        empty = np.zeros(0, dtype=np.int64)
        return cls(0, 0, 0, 0, empty, empty, empty)

    @property
    def spans(self) -> int:
        """Number of places where bytes were skipped."""
        return len(self.span_start)

    def counts(self) -> dict[str, int]:
        """The counts, for summaries."""
        return {
            "skipped_bytes": self.skipped_bytes,
            "skipped_records": self.skipped_records,
            "skipped_spans": self.spans,
            "bad_stamps": self.bad_stamps,
            "unchecked_records": self.unchecked,
        }

    def describe(self) -> str:
        """One line for the user (empty when nothing was skipped)."""
        if not self.spans:
            return ""
        unchecked = (
            f"; kept {self.unchecked} record(s) of unknown message ids unchecked"
            if self.unchecked
            else ""
        )
        return (
            f"damaged: skipped {self.skipped_bytes} bytes in {self.spans} place(s), "
            f"about {self.skipped_records} record(s), {self.bad_stamps} of them for a damaged "
            f"timestamp{unchecked}"
        )


@dataclass(frozen=True)
class TlogScan:
    """The records of a tlog that check: stamp, frame start and length in `data`."""

    data: np.ndarray  # the file as uint8
    t_us: np.ndarray
    start: np.ndarray
    length: np.ndarray
    damage: TlogDamage

    def records(self) -> list[tuple[int, bytes]]:
        """(t_us, frame bytes) of every record."""
        raw = self.data.tobytes()
        return [
            (t, raw[s : s + n])
            for t, s, n in zip(
                self.t_us.tolist(), self.start.tolist(), self.length.tolist(), strict=True
            )
        ]


def _unchecked(buf: np.ndarray, start: np.ndarray, crc_extra: np.ndarray) -> int:
    """How many of the frames at `start` carry a message id without CRC_EXTRA."""
    v2 = buf[start] == MAGIC_V2
    byte = [buf.take(start + k, mode="clip").astype(np.int64) for k in (5, 7, 8, 9)]
    ids = np.where(v2, byte[1] | (byte[2] << 8) | (byte[3] << 16), byte[0])
    known = ids < len(crc_extra)
    known[known] = crc_extra[ids[known]] >= 0
    return int((~known).sum())


def _damage(
    n: int, t_us: np.ndarray, start: np.ndarray, length: np.ndarray, bad_stamps: int, unchecked: int
) -> TlogDamage:
    """The skipped spans of an n-byte file: the gaps around its accepted records."""
    ends = np.r_[0, start + length]  # where each gap begins: the end of the record before
    gaps = np.r_[start - STAMP_LEN, n] - ends
    where = np.flatnonzero(gaps > 0)
    span_len = gaps[where]
    mean_len = float((length + STAMP_LEN).mean()) if len(start) else float(MIN_RECORD_LEN)
    estimate = np.maximum(np.rint(span_len / mean_len), 1).astype(np.int64)
    first = t_us[:1] if len(t_us) else np.zeros(1, dtype=np.int64)
    before = np.r_[first, t_us][where]  # a gap at the start: the first record's stamp
    return TlogDamage(
        int(span_len.sum()),
        int(estimate.sum()),
        bad_stamps,
        unchecked,
        ends[where],
        span_len,
        before,
    )


def scan_tlog(data: bytes) -> TlogScan:
    """Every valid record of a tlog's bytes, resynchronising past damage (see `scan_frames`
    and `stamps_plausible`), with a count of what was skipped."""
    buf = np.frombuffer(data, dtype=np.uint8)
    buf.flags.writeable = False  # one argument type for the compiled scan, whatever came in
    crc_extra, max_payload = dialect_tables()
    t_us, start, length = scan_frames(buf, crc_extra, max_payload, _BYTE_TABLE, UNKNOWN_RUN)
    ok = stamps_plausible(t_us, STAMP_WINDOW, float(STAMP_BACK_US), float(STAMP_FORWARD_US))
    bad = int(len(ok) - ok.sum())
    if bad:
        t_us, start, length = t_us[ok], start[ok], length[ok]
    damage = _damage(len(buf), t_us, start, length, bad, _unchecked(buf, start, crc_extra))
    return TlogScan(buf, t_us, start, length, damage)


def read_tlog(path: Path) -> list[tuple[int, bytes]]:
    """(t_us, frame bytes) records of a tlog that check; a damaged file logs one warning."""
    scan = scan_tlog(path.read_bytes())
    if scan.damage.spans:
        log.warning("%s: %s", path, scan.damage.describe())
    return scan.records()
