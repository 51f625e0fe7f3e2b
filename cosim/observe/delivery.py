"""Measured delivery of each MAP link over a window: what was delivered over what was sent.

A link's delivery is one rule wherever the counts come from (`pair_ratio`): the beacons
delivered over both its directions over the beacons sent over both, NaN where none was
sent. The counts are sparse, one sorted key per directed link that carried something
(`LinkIndex`), so that 10 000 MAPs cost their links, not L². Two sources:

* a live run: the medium's cumulative (sent, delivered) counts, sampled; the window is
  the difference to the counts `samples` samples ago (`DeliveryWindow`);
* a tlog replay: the receivers' RXCOUNT reports (beacons heard per sender since the
  receiver's previous report) and the BEACON frames each sender put on the air in that
  report's window (`LinkDelivery`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from cosim.core.jit import jit
from cosim.mavlink.messages import BEACON_NAME, RX_NAME
from cosim.observe.timekeys import KEY_SHIFT, group_keys, latest_index, rows_of


@jit
def _row_starts(keys, n, rows):
    """CSR row pointers of sorted keys row · n + col: row r is keys[starts[r]:starts[r + 1]]."""
    starts = np.zeros(rows + 1, dtype=np.int64)
    for k in range(keys.shape[0]):
        starts[keys[k] // n + 1] += 1
    for r in range(rows):
        starts[r + 1] += starts[r]
    return starts


@jit
def _values_at(keys, starts, values, a, b, n):
    """values of the links a[p] → b[p] in the sorted keys (row a[p] scanned: a MAP's few
    links), 0 where a link is not there (or its row is outside the index)."""
    out = np.zeros(a.shape[0])
    rows = starts.shape[0] - 1
    for p in range(a.shape[0]):
        if a[p] < 0 or a[p] >= rows:
            continue
        key = a[p] * n + b[p]
        for k in range(starts[a[p]], starts[a[p] + 1]):
            if keys[k] >= key:
                if keys[k] == key:
                    out[p] = values[k]
                break
    return out


@dataclass(frozen=True)
class LinkIndex:
    """Directed links (row → col) that carried something, kept sparse: their sorted keys
    row · n + col and where each row's keys start, so a link's value is found by scanning
    its row (a MAP's few links), never an L×L matrix."""

    keys: np.ndarray  # int64, sorted
    starts: np.ndarray  # rows + 1 CSR pointers into keys
    n: int  # columns (MAPs)

    @staticmethod
    def of(keys: np.ndarray, n: int, rows: int) -> LinkIndex:
        """The index of sorted keys row · n + col with rows < `rows`."""
        keys = np.ascontiguousarray(keys, dtype=np.int64)
        return LinkIndex(keys, _row_starts(keys, np.int64(n), np.int64(rows)), n)

    def values(self, values: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """`values` (one per key, as float64) of the links a → b (arrays broadcast); 0
        where a link is not in the index."""
        a, b = np.broadcast_arrays(np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64))
        v = np.ascontiguousarray(values, dtype=np.float64)
        flat = _values_at(self.keys, self.starts, v, a.ravel(), b.ravel(), np.int64(self.n))
        return flat.reshape(a.shape)

    def both_ways(self, values: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """values of i → j plus j → i: what a pair's link carried in both directions."""
        return self.values(values, i, j) + self.values(values, j, i)


def pair_ratio(delivered: np.ndarray, sent: np.ndarray) -> np.ndarray:
    """Delivered / sent of each link (both directions summed); NaN where nothing was sent."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(sent > 0, delivered / sent, np.nan)


Counts = tuple[LinkIndex, np.ndarray, np.ndarray]  # (links, sent, delivered), cumulative


def counts_ratio(now: Counts, then: Counts, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Per pair (i, j): `pair_ratio` of what two cumulative counts differ by, over both
    directions of the pair."""
    (x1, s1, d1), (x0, s0, d0) = now, then
    delivered = x1.both_ways(d1, i, j) - x0.both_ways(d0, i, j)
    return pair_ratio(delivered, x1.both_ways(s1, i, j) - x0.both_ways(s0, i, j))


def window_ratio(
    keys: np.ndarray,
    sent: np.ndarray,
    delivered: np.ndarray,
    k0: np.ndarray,
    s0: np.ndarray,
    d0: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    n: int,
) -> np.ndarray:
    """`counts_ratio` of two cumulative sparse counts of n MAPs given as arrays (now:
    keys, sent, delivered; then: k0, s0, d0)."""
    now = (LinkIndex.of(keys, n, n), sent, delivered)
    return counts_ratio(now, (LinkIndex.of(k0, n, n), s0, d0), i, j)


class DeliveryWindow:
    """Per-link delivery ratio of a live run over a sliding window of cumulative (sent,
    delivered) counts, kept sparse: per sample the sorted link keys sender · L + receiver
    and their counts (`LinkCounters.pairs`)."""

    MAX_BYTES = 64_000_000

    def __init__(self, n_maps: int, samples: int) -> None:
        self.n_maps = n_maps
        self.samples = samples
        self.history: deque[Counts] = deque()

    @staticmethod
    def sparse(sent: np.ndarray, delivered: np.ndarray) -> tuple[np.ndarray, ...]:
        """(keys, sent, delivered) of the links of L×L count matrices (rows: senders)."""
        keys = np.flatnonzero(sent)
        return keys, sent.ravel()[keys], delivered.ravel()[keys]

    def ratio(self, counts: tuple[np.ndarray, ...], i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Delivered / sent over both directions of each pair (i, j) since the window's
        first sample; NaN where none sent. counts = (sorted keys, sent, delivered)."""
        keys, sent, delivered = counts
        index = LinkIndex.of(keys, self.n_maps, self.n_maps)
        self.history.append(
            (index, np.asarray(sent, np.float64), np.asarray(delivered, np.float64))
        )
        cap = max(2, self.MAX_BYTES // max(1, 24 * len(keys)))
        while len(self.history) > min(self.samples + 1, cap):
            self.history.popleft()
        return counts_ratio(self.history[-1], self.history[0], i, j)


@dataclass
class LinkDelivery:
    """Measured beacon delivery per link of a tlog, from the receivers' RXCOUNT reports.

    A report of receiver r at t covers (previous report of r, t]: it lists how many
    beacons r heard from each sender; the beacons each sender put on the air in that
    window come from the BEACON frames. Delivery of a link at a sample time uses each
    end's latest report: (heard i←j + heard j←i) / (sent by j + sent by i).

    Reports are numbered by (receiver, time); what was heard is one sorted key per
    (report, sender) pair heard, and what was sent is counted from the sorted beacon
    stamps only for the pairs asked for (`heard`, `sent`).
    """

    at: np.ndarray  # n×S: index of each receiver's latest report at each sample (−1: none)
    window_us: np.ndarray  # R×2: (previous report, this report] of each report's receiver
    heard_from: LinkIndex  # report → sender row: one key per pair with beacons heard
    heard_count: np.ndarray  # beacons heard of each pair of `heard_from`
    beacon_key: np.ndarray  # sorted sender row · KEY_SHIFT + µs of every beacon
    n: int  # MAPs (rows)

    @staticmethod
    def from_reports(
        dbg: dict[str, np.ndarray], maps: np.ndarray, grid_us: np.ndarray
    ) -> LinkDelivery | None:
        """From the RXCOUNT frames (array_id: the receiving MAP id, data: (sender MAP id,
        count) pairs) of the MAPs `maps`; None if the tlog has none."""
        names = np.asarray(dbg["name"]).astype(bytes) if len(dbg["t_us"]) else np.array([])
        is_rx = names == RX_NAME
        if not is_rx.any():
            return None
        owner, known = rows_of(maps, dbg["array_id"][is_rx])
        t_rx, data = dbg["t_us"][is_rx].astype(np.int64), np.asarray(dbg["data"])[is_rx]
        # one report per (receiver, time) — a receiver's report may span several frames
        keys, report_of = np.unique(owner[known] * KEY_SHIFT + t_rx[known], return_inverse=True)
        heard_key, heard_count = _heard_pairs(report_of, data[known], maps)
        heard_from = LinkIndex.of(heard_key, len(maps), len(keys))
        sender, t = _beacon_stamps(dbg, maps)
        at = latest_index(keys, np.arange(len(maps)), grid_us)
        beacon_key = group_keys(sender, t)[1]
        return LinkDelivery(
            at, _report_windows(keys), heard_from, heard_count, beacon_key, len(maps)
        )

    @property
    def reports(self) -> int:
        """How many reports (receiver, time) there are."""
        return len(self.window_us)

    def heard(self, k: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Beacons report k's receiver heard from MAP row j (arrays broadcast together)."""
        return self.heard_from.values(self.heard_count, k, j)

    def sent(self, k: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Beacons MAP row j put on the air in report k's window (arrays broadcast)."""
        k = np.asarray(k, dtype=np.int64)
        base = np.asarray(j, dtype=np.int64) * KEY_SHIFT
        lo, hi = self.window_us[k, 0], self.window_us[k, 1]
        found = np.searchsorted(self.beacon_key, base + hi, side="right")
        return (found - np.searchsorted(self.beacon_key, base + lo, side="right")).astype(float)

    def ratio(self, s: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Delivery of the links (i, j) (MAP rows) at sample s; NaN where unknown."""
        ki, kj = self.at[i, s], self.at[j, s]
        known = (ki >= 0) & (kj >= 0)
        if not known.any():
            return np.full(len(ki), np.nan)
        ki, kj = np.maximum(ki, 0), np.maximum(kj, 0)
        got = self.heard(ki, j) + self.heard(kj, i)
        sent = self.sent(ki, j) + self.sent(kj, i)
        return np.where(known, pair_ratio(got, sent), np.nan)


def _report_windows(keys: np.ndarray) -> np.ndarray:
    """R×2 (previous report of the same receiver, this report] in µs, from the sorted
    (receiver, µs) keys of the reports; a receiver's first report counts from 0."""
    r_owner, r_time = keys // KEY_SHIFT, keys % KEY_SHIFT
    first = np.r_[True, r_owner[1:] != r_owner[:-1]]
    return np.stack([np.where(first, 0, np.r_[0, r_time[:-1]]), r_time], axis=1)


def _heard_pairs(
    report_of: np.ndarray, data: np.ndarray, maps: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(sorted report · n + sender row, beacons heard) of the (sender, count) pairs of
    RXCOUNT frames (frame f belongs to report `report_of[f]`), summed per pair."""
    snd, cnt = data[:, 0::2].astype(np.int64), data[:, 1::2]
    ok = cnt > 0
    cols, known = rows_of(maps, snd[ok])
    rows = np.repeat(report_of, ok.sum(axis=1))[known]
    keys, pair = np.unique(rows * len(maps) + cols[known], return_inverse=True)
    return keys, np.bincount(pair, weights=cnt[ok][known], minlength=len(keys))


def _beacon_stamps(dbg: dict[str, np.ndarray], maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sender row, µs) of every BEACON frame of a MAP in `maps`."""
    is_b = np.asarray(dbg["name"]).astype(bytes) == BEACON_NAME
    sender, known = rows_of(maps, dbg["array_id"][is_b])
    return sender[known], dbg["t_us"][is_b][known].astype(np.int64)
