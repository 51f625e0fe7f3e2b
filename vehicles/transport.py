"""How MAVLink bytes travel between a vehicle and its companion computer, and what damage
to them looks like at the receiving end.

A transport carries a batch of frames, each on its own point-to-point link (`link[k]`
is the vehicle whose link frame k travels on). Inside the simulation the bytes are
handed to the other end at once (`MemoryTransport`); the live UDP edge plugs in
behind the same protocol. Observers (the tlog) see every batch that is sent.

Damage (`fuzz_fraction`): a `Fuzzer` replaces a fraction of the frames on their way into a
receiver — after the observers, so the tlog keeps what was sent — by random bytes, a cut
frame, a bad checksum, a wrong length byte or a wrong target / source id (re-checksummed,
so only the receiver's own checks can catch it). The radio medium and the ground link take
the same fuzzer for the copies they deliver. `refusal_reasons` says, for every frame a
batch parser refused, which check failed first: the one vocabulary of refusal reasons
every receiver counts in (`stats["rejected"]`). Both are vectorised over the batch.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from cosim.mavlink import wire
from cosim.mavlink.codec import BatchCodec, FrameBatch, uniform_width
from cosim.mavlink.messages import DEBUG_ARRAY, HEARTBEAT, LOCAL_POSITION, SETPOINT
from cosim.mavlink.wire import CRC_LEN, HEADER_LEN, MAGIC_V2, SIGNATURE_LEN

#: The far end: receives (frames, link of each frame).
Receiver = Callable[[FrameBatch, np.ndarray], None]
#: Sees every batch put on the transport.
Observer = Callable[[FrameBatch], None]

# ----------------------------------------------------------------------------- refusals

TRUNCATED = "truncated"  # fewer bytes than a header and checksum, or than the len byte says
BAD_MAGIC = "bad_magic"  # not 0xFD (MAVLink 1 included)
BAD_LENGTH = "bad_length"  # more bytes than the len byte says
BAD_FLAGS = "bad_flags"  # incompat flags set (signed frames are verified at the UDP edge)
UNKNOWN_MSGID = "unknown_msgid"  # a message this receiver does not take
BAD_CRC = "bad_crc"  # the checksum does not match
WRONG_TARGET = "wrong_target"  # for, or from, a system or component other than the link's
#: the framing reasons, in the order the checks run (the first failed one is counted)
FRAMING_REASONS = (TRUNCATED, BAD_MAGIC, BAD_LENGTH, BAD_FLAGS, UNKNOWN_MSGID, BAD_CRC)


def _headers(batch: FrameBatch, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lengths, header bytes 0–9 as (len(idx), 10) int64, 0 past a frame's end) of frames idx."""
    starts = batch.offsets[:-1][idx]
    lengths = batch.offsets[1:][idx] - starts
    cols = np.arange(HEADER_LEN)
    if len(batch.buf) == 0:
        return lengths, np.zeros((len(idx), HEADER_LEN), dtype=np.int64)
    head = batch.buf.take(starts[:, None] + cols, mode="clip").astype(np.int64)
    return lengths, np.where(cols < lengths[:, None], head, 0)


#: reason names by code (0: not refused), as `refusal_reasons` computes them
_REASON_OF_CODE = np.array(["", *FRAMING_REASONS])
_CODE = {name: code for code, name in enumerate(_REASON_OF_CODE.tolist())}


def refusal_reasons(batch: FrameBatch, valid: np.ndarray, codec: BatchCodec | None) -> np.ndarray:
    """Why `codec.parse` refused each frame of `batch` ("" where `valid`): the first of
    `FRAMING_REASONS` that applies. `codec` None: frames of a message the receiver does not
    take (no codec), so every well-framed one is `UNKNOWN_MSGID`."""
    codes = np.zeros(len(batch), dtype=np.int8)
    idx = np.flatnonzero(~np.asarray(valid, dtype=bool))
    if len(idx):
        lengths, head = _headers(batch, idx)
        stated = head[:, 1] + HEADER_LEN + CRC_LEN
        msgid = head[:, 7] | head[:, 8] << 8 | head[:, 9] << 16
        checks = (
            (lengths == 0, TRUNCATED),
            (head[:, 0] != MAGIC_V2, BAD_MAGIC),
            ((lengths < HEADER_LEN + CRC_LEN) | (lengths < stated), TRUNCATED),
            (lengths > stated, BAD_LENGTH),
            (head[:, 2] != 0, BAD_FLAGS),
            (msgid != (-1 if codec is None else codec.msg_id), UNKNOWN_MSGID),
        )
        found = np.full(len(idx), _CODE[BAD_CRC], dtype=np.int8)
        for cond, name in reversed(checks):  # six checks, not frames: the first one wins
            found[cond] = _CODE[name]
        codes[idx] = found
    return _REASON_OF_CODE[codes]


def count_reasons(
    counter: Counter[str], reasons: np.ndarray, weights: np.ndarray | None = None
) -> None:
    """Add each refused frame's reason ("" = not refused) to `counter`, once or `weights`
    times (e.g. the copies of a broadcast frame that reached receivers)."""
    refused = reasons != ""
    if weights is None:  # Counter counts in C
        counter.update(reasons[refused].tolist())
        return
    names, inverse = np.unique(reasons[refused], return_inverse=True)
    totals = np.bincount(inverse.reshape(-1), weights=np.asarray(weights)[refused])
    for name, total in zip(names.tolist(), totals.tolist(), strict=True):
        if total:
            counter[name] += int(total)


# ----------------------------------------------------------------------------- damage

RANDOM, CUT, CRC, LENGTH, TARGET = range(5)
#: what a fuzzer does to a frame (`Fuzzer.injected` counts them by these names)
FUZZ_KINDS = ("random", TRUNCATED, BAD_CRC, BAD_LENGTH, WRONG_TARGET)
MAX_FRAME_LEN = HEADER_LEN + 255 + CRC_LEN + SIGNATURE_LEN  # 280: the longest MAVLink 2 frame
#: codecs by message id: a wrong-target frame is re-checksummed with its message's CRC_EXTRA
CODECS = {c.msg_id: c for c in (SETPOINT, LOCAL_POSITION, HEARTBEAT, DEBUG_ARRAY)}
_SYSID, _COMPID = 5, 6  # header byte offsets of the sender's ids


def _rows_of(batch: FrameBatch, idx: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames idx of `batch` in zeroed (len(idx), width) rows (cut at width), and their lengths."""
    rows = np.zeros((len(idx), width), dtype=np.uint8)
    w = uniform_width(batch)
    if 0 <= w <= width:  # the common case: frames of one length, a strided copy
        start = int(batch.offsets[0])
        rows[:, :w] = batch.buf[start : start + len(batch) * w].reshape(-1, w)[idx]
        return rows, np.full(len(idx), w, dtype=np.int64)
    starts = batch.offsets[:-1][idx]
    lengths = np.minimum(batch.offsets[1:][idx] - starts, width)
    flat = np.arange(int(lengths.sum()), dtype=np.int64)
    rows[np.arange(width) < lengths[:, None]] = batch.buf[
        flat + np.repeat(starts - (np.cumsum(lengths) - lengths), lengths)
    ]
    return rows, lengths


def _offsets(lengths: np.ndarray) -> np.ndarray:
    """Offsets of segments of these lengths laid end to end."""
    offsets = np.zeros(len(lengths) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    return offsets


def _batch_of(rows: np.ndarray, lengths: np.ndarray) -> FrameBatch:
    """The first lengths[r] bytes of each row, laid end to end."""
    return FrameBatch(rows[np.arange(rows.shape[1]) < lengths[:, None]], _offsets(lengths))


def _replaced(batch: FrameBatch, hit: np.ndarray, bad: FrameBatch) -> FrameBatch:
    """`batch` with frames hit replaced by the frames of `bad`, in order (compiled gather)."""
    start, end = int(batch.offsets[0]), int(batch.offsets[-1])
    buf = np.concatenate([batch.buf[start:end], bad.buf[bad.offsets[0] :]])
    tail = bad.offsets[1:] - bad.offsets[0] + (end - start)
    offsets = np.concatenate([batch.offsets - start, tail])
    order = np.arange(len(batch), dtype=np.int64)
    order[hit] = len(batch) + np.arange(len(hit))
    return FrameBatch(*wire.gather_segments(buf, offsets, order))


def _other_id(ids: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """An id in 1–254 other than each of `ids` (and never 0, which means "everyone")."""
    shift = rng.integers(1, 254, len(ids))
    return ((ids.astype(np.int64) - 1 + shift) % 254 + 1).astype(np.uint8)


def _mutate(rng: np.random.Generator, rows: np.ndarray, lengths: np.ndarray, kinds) -> None:
    """Damage row r as FUZZ_KINDS[kinds[r]], in place, each kind for all its rows at once:
    random bytes of a random length (up to the longest MAVLink 2 frame), cut short
    (possibly to nothing), the checksum XORed with a non-zero value, a len byte below the
    payload's length (255 for an empty payload), or `_wrong_target`."""
    u = rng.random(len(kinds))
    sel = [np.flatnonzero(kinds == k) for k in range(len(FUZZ_KINDS))]
    if len(sel[CUT]):
        lengths[sel[CUT]] = (u[sel[CUT]] * lengths[sel[CUT]]).astype(np.int64)
    if len(r := sel[CRC]):
        pos = np.minimum(HEADER_LEN + rows[r, 1].astype(np.int64), rows.shape[1] - CRC_LEN)
        flip = 1 + (u[r] * 0xFFFF).astype(np.int64)
        rows[r, pos] ^= (flip & 0xFF).astype(np.uint8)
        rows[r, pos + 1] ^= (flip >> 8).astype(np.uint8)
    if len(r := sel[LENGTH]):
        stated = rows[r, 1].astype(np.int64)
        rows[r, 1] = np.where(stated > 0, (u[r] * stated).astype(np.int64), 255)
    if len(r := sel[RANDOM]):
        lengths[r] = (u[r] * (rows.shape[1] + 1)).astype(np.int64)
        rows[r] = rng.integers(0, 256, (len(r), rows.shape[1]), dtype=np.uint8)
    if len(sel[TARGET]):
        _wrong_target(rng, rows, lengths, sel[TARGET])


def _wrong_target(rng, rows, lengths, sel) -> None:
    """Another target system or component (messages that have them) or else another
    sender system or component, the checksum made good again."""
    head = rows[sel, 7:10].astype(np.int64)
    msgid = head[:, 0] | head[:, 1] << 8 | head[:, 2] << 16
    for m in np.unique(msgid).tolist():  # one pass per message type
        group = sel[msgid == m]
        codec = CODECS.get(m)
        if codec is None:  # no CRC_EXTRA to re-checksum with: the id change fails the CRC
            rows[group, _SYSID] = _other_id(rows[group, _SYSID], rng)
            continue
        _retarget(rng, rows, lengths, group, codec)


def _retarget(rng, rows, lengths, group, codec: BatchCodec) -> None:
    """`_wrong_target` for frames of one message: re-packed through the codec."""
    full = rows[group, : codec.frame_size]  # a copy (fancy indexing)
    payload_end = HEADER_LEN + np.minimum(full[:, 1].astype(np.int64), codec.payload_size)
    full[np.arange(codec.frame_size) >= payload_end[:, None]] = 0  # old checksum, extensions
    if "target_system" in codec.field_names:
        cols = codec.offsets_of(["target_system", "target_component"])
    else:
        cols = np.array([_SYSID, _COMPID])
    col = cols[rng.integers(0, 2, len(group))]
    r = np.arange(len(group))
    full[r, col] = _other_id(full[r, col], rng)
    fixed = codec.finish_rows(full)
    rows[group], lengths[group] = _rows_of(fixed, r, rows.shape[1])


class Fuzzer:
    """Damages a fraction of the frames on their way into one receiver (`fuzz_fraction`).

    Draws only from its own generator (a stream of its own per receiver), so damage never
    moves another component's draws. `injected` counts the damaged frames by kind.
    Damage assumes frames as senders pack them (MAVLink 2, unsigned).
    """

    def __init__(self, fraction: float, rng: np.random.Generator) -> None:
        self.fraction = fraction
        self.rng = rng
        self.injected: Counter[str] = Counter()

    def apply(self, batch: FrameBatch) -> FrameBatch:
        """`batch` with each frame replaced, with probability `fraction`, by a damaged copy."""
        if len(batch) == 0:
            return batch
        hit = np.flatnonzero(self.rng.random(len(batch)) < self.fraction)
        if len(hit) == 0:
            return batch
        return _replaced(batch, hit, self.damage(batch, hit))

    def hit_copies(self, n_copies: int) -> np.ndarray:
        """Which of the n delivered copies of a broadcast get damaged (a mask)."""
        return self.rng.random(n_copies) < self.fraction

    def damage(self, batch: FrameBatch, idx: np.ndarray | Sequence[int]) -> FrameBatch:
        """A damaged copy of each frame idx of `batch` (one kind each, drawn uniformly)."""
        kinds = self.rng.integers(0, len(FUZZ_KINDS), len(idx))
        return self.damage_as(batch, idx, kinds)

    def damage_as(self, batch: FrameBatch, idx, kinds: np.ndarray) -> FrameBatch:
        """Frames idx of `batch`, frame k damaged as FUZZ_KINDS[kinds[k]]; counted."""
        idx, kinds = np.asarray(idx, dtype=np.intp), np.asarray(kinds, dtype=np.intp)
        counts = np.bincount(kinds, minlength=len(FUZZ_KINDS))
        for name, count in zip(FUZZ_KINDS, counts.tolist(), strict=True):
            if count:
                self.injected[name] += count
        rows, lengths = _rows_of(batch, idx, MAX_FRAME_LEN)
        _mutate(self.rng, rows, lengths, kinds)
        return _batch_of(rows, lengths)


# ----------------------------------------------------------------------------- transports


class Transport(Protocol):
    """Carries frame batches to the other end of each link."""

    def send(self, batch: FrameBatch, link: np.ndarray) -> None: ...


class MemoryTransport:
    """In-memory links: the other end gets the same bytes in the same instant (or, with a
    `fuzzer`, some of them damaged on the way in; observers see what was sent)."""

    def __init__(
        self, receiver: Receiver, observers: Sequence[Observer] = (), fuzzer: Fuzzer | None = None
    ) -> None:
        self.receiver = receiver
        self.observers = list(observers)
        self.fuzzer = fuzzer
        self.frames = 0

    def send(self, batch: FrameBatch, link: np.ndarray) -> None:
        """Record the batch with every observer, then deliver it."""
        if len(batch) == 0:
            return
        self.frames += len(batch)
        for observe in self.observers:
            observe(batch)
        if self.fuzzer is not None:
            batch = self.fuzzer.apply(batch)
        self.receiver(batch, link)
