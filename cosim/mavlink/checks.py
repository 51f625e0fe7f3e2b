"""Why a receiver refused a MAVLink frame: the one vocabulary of refusal reasons.

Every receiver counts its refused frames in these names (`stats["rejected"]`): the
vehicles, the MAP controllers, the radio medium, the ground link and the radio ports of
`cosim serve`. The framing checks run in one order (`FRAMING_REASONS`) and the first
failed one names the refusal (`header_codes`), whether the receiver takes one message
(`refusal_reasons`, after a codec's compiled validity pass) or any message of the dialect
(`cosim.mavlink.anyframe`). Vectorised over the batch; only refused frames are examined.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from cosim.mavlink.codec import BatchCodec
from cosim.mavlink.frames import FrameBatch, padded_rows
from cosim.mavlink.wire import CRC_LEN, HEADER_LEN, IFLAG_SIGNED, MAGIC_V2, SIGNATURE_LEN

TRUNCATED = "truncated"  # fewer bytes than a header and checksum, or than the len byte says
BAD_MAGIC = "bad_magic"  # not 0xFD (MAVLink 1 included)
BAD_LENGTH = "bad_length"  # more bytes than the len byte says
BAD_FLAGS = "bad_flags"  # an incompat flag the receiver does not take (signing, where not)
UNKNOWN_MSGID = "unknown_msgid"  # a message this receiver does not take
BAD_CRC = "bad_crc"  # the checksum does not match
WRONG_TARGET = "wrong_target"  # for, or from, a system or component other than the link's
#: the framing reasons, in the order the checks run (the first failed one is counted)
FRAMING_REASONS = (TRUNCATED, BAD_MAGIC, BAD_LENGTH, BAD_FLAGS, UNKNOWN_MSGID, BAD_CRC)
#: reason names by code: 0 is a frame that passed, k the k-th of FRAMING_REASONS
REASONS = ("", *FRAMING_REASONS)
CODE = {name: code for code, name in enumerate(REASONS)}
_REASON_OF_CODE = np.array(REASONS)


def header_codes(
    lengths: np.ndarray, head: np.ndarray, known: np.ndarray, signing: bool
) -> np.ndarray:
    """Per frame the code (`REASONS`) of the first framing check its header fails, 0 if it
    passes them all (the checksum, last, is the caller's). `head`: header bytes 0–9 as
    int64, 0 past a frame's end; `known`: the message id is one the receiver takes;
    `signing`: the receiver takes signed frames (the signature counts in the length)."""
    flags = head[:, 2]
    allowed = IFLAG_SIGNED if signing else 0
    signed = (flags & allowed) != 0
    stated = head[:, 1] + HEADER_LEN + CRC_LEN + np.where(signed, SIGNATURE_LEN, 0)
    checks = (
        (lengths == 0, TRUNCATED),
        (head[:, 0] != MAGIC_V2, BAD_MAGIC),
        ((lengths < HEADER_LEN + CRC_LEN) | (lengths < stated), TRUNCATED),
        (lengths > stated, BAD_LENGTH),
        ((flags & ~allowed) != 0, BAD_FLAGS),
        (~known, UNKNOWN_MSGID),
    )
    codes = np.zeros(len(lengths), dtype=np.int8)
    for cond, name in reversed(checks):  # six checks, not frames: the first one wins
        codes[cond] = CODE[name]
    return codes


def header_msgids(head: np.ndarray) -> np.ndarray:
    """The message id in header bytes 7–9 of each (int64) header row."""
    return head[:, 7] | head[:, 8] << 8 | head[:, 9] << 16


def refusal_reasons(
    batch: FrameBatch, valid: np.ndarray, codec: BatchCodec | None = None
) -> np.ndarray:
    """Why `codec.parse` refused each frame of `batch` ("" where `valid`): the first of
    `FRAMING_REASONS` that applies. `codec` None: frames of a message the receiver does not
    take (no codec), so every well-framed one is `UNKNOWN_MSGID`."""
    codes = np.zeros(len(batch), dtype=np.int8)
    idx = np.flatnonzero(~np.asarray(valid, dtype=bool))
    if len(idx):
        rows, lengths = padded_rows(batch, HEADER_LEN, idx)
        head = rows.astype(np.int64)
        known = header_msgids(head) == (-1 if codec is None else codec.msg_id)
        found = header_codes(lengths, head, known, signing=False)
        found[found == 0] = CODE[BAD_CRC]  # the header is fine: the codec's checksum failed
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
