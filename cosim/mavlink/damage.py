"""Damage to MAVLink frames on purpose (`fuzz_fraction`): the frame fuzzer.

A `Fuzzer` replaces a fraction of the frames on their way into a receiver by random
bytes, a cut frame, a bad checksum, a wrong length byte or a wrong target / source id
(re-checksummed, so only the receiver's own checks can catch it). Its kinds of damage
are named in the refusal vocabulary (`cosim.mavlink.checks`) the receivers count in.
Transports, the radio medium and the ground link take the same fuzzer for the copies
they deliver. Vectorised over the batch: each kind of damage runs once for all its frames.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np

from cosim.mavlink import wire
from cosim.mavlink.checks import BAD_CRC, BAD_LENGTH, TRUNCATED, WRONG_TARGET, header_msgids
from cosim.mavlink.codec import BatchCodec
from cosim.mavlink.frames import FrameBatch, padded_rows, rows_batch
from cosim.mavlink.messages import DEBUG_ARRAY, HEARTBEAT, LOCAL_POSITION, SETPOINT
from cosim.mavlink.wire import CRC_LEN, HEADER_LEN, MAX_FRAME_LEN

RANDOM, CUT, CRC, LENGTH, TARGET = range(5)
#: what a fuzzer does to a frame (`Fuzzer.injected` counts them by these names)
FUZZ_KINDS = ("random", TRUNCATED, BAD_CRC, BAD_LENGTH, WRONG_TARGET)
#: codecs by message id: a wrong-target frame is re-checksummed with its message's CRC_EXTRA
CODECS = {c.msg_id: c for c in (SETPOINT, LOCAL_POSITION, HEARTBEAT, DEBUG_ARRAY)}
_SYSID, _COMPID = 5, 6  # header byte offsets of the sender's ids


def _cut_rows(batch: FrameBatch, idx: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames idx of `batch` in zeroed (len(idx), width) rows, and their lengths cut at width."""
    rows, lengths = padded_rows(batch, width, idx)
    return rows, np.minimum(lengths, width)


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
    msgid = header_msgids(rows[sel, :HEADER_LEN].astype(np.int64))
    for m in np.unique(msgid).tolist():  # one pass per message type
        group = sel[msgid == m]
        codec = CODECS.get(m)
        if codec is None:  # no CRC_EXTRA to re-checksum with: the id change fails the CRC
            rows[group, _SYSID] = _other_id(rows[group, _SYSID], rng)
            continue
        _retarget(rng, rows, lengths, group, codec)


def _retarget(rng, rows, lengths, group, codec: BatchCodec) -> None:
    """`_wrong_target` for frames of one message: re-packed through the codec."""
    full = codec.untruncated_rows(rows[group])
    if "target_system" in codec.field_names:
        cols = codec.offsets_of(["target_system", "target_component"])
    else:
        cols = np.array([_SYSID, _COMPID])
    col = cols[rng.integers(0, 2, len(group))]
    r = np.arange(len(group))
    full[r, col] = _other_id(full[r, col], rng)
    fixed = codec.finish_rows(full)
    rows[group], lengths[group] = _cut_rows(fixed, r, rows.shape[1])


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
        rows, lengths = _cut_rows(batch, idx, MAX_FRAME_LEN)
        _mutate(self.rng, rows, lengths, kinds)
        return rows_batch(rows, lengths)
