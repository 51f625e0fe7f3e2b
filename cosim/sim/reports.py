"""RXCOUNT reports: who heard whom, for the tlog only.

Each MAP's controller reports the beacons it stored per sender since its last report,
as `DEBUG_FLOAT_ARRAY` frames named `RXCOUNT` (array_id = the receiving MAP, data =
(sender id, count) pairs, `RX_PAIRS` per frame). They exist so a tlog records who
heard whom; they go to the log only and change nothing in the simulation.
"""

from __future__ import annotations

import numpy as np

from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.messages import (
    COMPANION_COMPID,
    DEBUG_ARRAY,
    DEBUG_FLOATS,
    RX_NAME,
    RX_PAIRS,
    sysid_of,
)

#: stored beacons logged before they are folded into the counts: a run without a tlog
#: never reports, and its log of raw keys grew ~13 KB per simulated second (paper)
FOLD_AT = 65_536


class RxTally:
    """The beacons stored since the last report, counted per key receiver · n + sender:
    a sorted array of the keys heard and their counts (at most n² of them, however long
    since the last report), and the keys of the latest beacons not yet folded in."""

    def __init__(self, n: int) -> None:
        """An empty tally of n MAPs."""
        self.n = n
        self._keys = np.zeros(0, np.int64)  # sorted, unique
        self._counts = np.zeros(0, np.int64)
        self._pending: list[np.ndarray] = []
        self._pending_len = 0

    def add(self, receiver: np.ndarray, sender: np.ndarray) -> None:
        """One stored beacon per (receiver[k], sender[k])."""
        keys = np.asarray(receiver * self.n + sender, dtype=np.int64)
        self._pending.append(keys)
        self._pending_len += len(keys)
        if self._pending_len >= FOLD_AT:
            self._fold()

    def _fold(self) -> None:
        """The pending keys into the counts."""
        if not self._pending:
            return
        keys = np.concatenate([self._keys, *self._pending])
        weights = np.concatenate([self._counts, np.ones(self._pending_len, np.int64)])
        self._pending, self._pending_len = [], 0
        self._keys, slot = np.unique(keys, return_inverse=True)
        self._counts = np.zeros(len(self._keys), np.int64)
        np.add.at(self._counts, slot, weights)

    def counts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(receiver, sender, count) of the beacons stored since the last report, sorted
        by receiver, then sender."""
        self._fold()
        receiver, sender = np.divmod(self._keys, self.n)
        return receiver, sender, self._counts.copy()

    def take(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`counts` of the receivers among ids, forgotten here; the others keep theirs
        for a later report."""
        receiver, sender, counts = self.counts()
        mine = np.isin(receiver, ids)
        self._keys, self._counts = self._keys[~mine], self._counts[~mine]
        return receiver[mine], sender[mine], counts[mine]


def _report_ranks(ids: np.ndarray, receiver: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per entry (sorted by receiver): its receiver's index in ids (ascending) and its
    rank among that receiver's entries."""
    r = np.searchsorted(ids, receiver)
    starts = np.flatnonzero(np.r_[True, r[1:] != r[:-1]]) if len(r) else np.zeros(0, int)
    rank = np.arange(len(r)) - np.repeat(starts, np.diff(np.r_[starts, len(r)]))
    return r, rank


def rx_report_frames(
    ids: np.ndarray, receiver: np.ndarray, sender: np.ndarray, counts: np.ndarray, n: int,
    t_us: int,
) -> tuple[FrameBatch, np.ndarray]:  # fmt: skip
    """RXCOUNT frames of MAPs ids (ascending) of n, from their (receiver, sender, count)
    entries, and the receiving MAP of each frame (its owner, for the tlog's network)."""
    r, rank = _report_ranks(ids, receiver)
    stride = n + 1
    key = r * stride + rank // RX_PAIRS
    # every MAP reports, an empty frame meaning "heard nobody"
    frames, frame_of = np.unique(np.r_[key, np.arange(len(ids)) * stride], return_inverse=True)
    data = np.zeros((len(frames), DEBUG_FLOATS), dtype=np.float32)
    slot = 2 * (rank % RX_PAIRS)
    data[frame_of[: len(r)], slot] = sender
    data[frame_of[: len(r)], slot + 1] = counts
    owner = ids[frames // stride]
    fields = {"time_usec": t_us, "name": RX_NAME, "array_id": owner, "data": data}
    return DEBUG_ARRAY.pack(fields, sysid=sysid_of(owner), compid=COMPANION_COMPID), owner
