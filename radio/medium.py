"""The D2D medium between MAPs: it alone decides who receives a broadcast, and when.

Senders hand it a batch of frames (one per sending MAP). The loss model lists the
round's links — only the pairs in reach, found with a neighbour grid, unless the model
is the all-pairs ideal one — and which delivered; the medium adds a delay of latency +
frame bits / bitrate, optionally flips bits (a corrupted copy is parsed for real and
fails its CRC), counts every link (sparse `LinkCounters`), and hands each batch's
bytes — parsed once, not once per receiver — to the delivery callback when the delay has
passed, with the delivered copies as (frame, receiver) pairs: nothing frames × receivers.

With a fuzzer (`fuzz_fraction`), some copies are damaged as they arrive at their
receivers: those are parsed apart and handed on after the intact frames, each frame to
its one receiver. The link counters keep the channel's outcome; what the receiving side
refuses (bit-error and damaged copies the parser refuses) is counted in `rejected`, by
the reason the injected classifier names.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from typing import Protocol

import numpy as np

from cosim.core.params import Params
from cosim.mavlink.codec import BatchCodec, FrameBatch, ParsedBatch
from cosim.radio.models import Links, LossModel

#: (parsed frames, sender MAP per frame, frame[n], receiver[n]): pair n is a valid copy of
#: frame `frame[n]` that reached MAP `receiver[n]`; pairs ordered by frame, then receiver.
DeliveryHandler = Callable[[ParsedBatch, np.ndarray, np.ndarray, np.ndarray], None]
#: schedule(delay_us, callback): run callback after delay in the radio-receive phase.
Scheduler = Callable[[int, Callable[[], None]], None]
#: classify(batch, valid, codec): why the parser refused each frame ("" if it did not).
Classifier = Callable[[FrameBatch, np.ndarray, BatchCodec], np.ndarray]


class CopyFuzzer(Protocol):
    """Damages some delivered copies on their way into their receivers."""

    def hit_copies(self, n_copies: int) -> np.ndarray:
        """Which of n delivered copies get damaged (a mask)."""
        ...

    def damage(self, batch: FrameBatch, idx: np.ndarray) -> FrameBatch:
        """A damaged copy of each frame idx of `batch`."""
        ...


def _invalid(batch: FrameBatch, valid: np.ndarray, codec: BatchCodec) -> np.ndarray:
    """The classifier without one: every refused frame is just "invalid"."""
    return np.where(valid, "", "invalid")


class LinkCounters:
    """Per directed link (sender, receiver) counts, kept sparse: sorted link keys
    sender · n + receiver and their (sent, delivered, dropped, corrupted) counts.

    Rounds are appended as they come and merged (np.unique) only once the pending
    entries outnumber the stored links, so adding a round costs O(its links) amortised.
    The dense L×L views (`sent`, …) are built on request, for small swarms and tests.
    """

    FIELDS = ("sent", "delivered", "dropped", "corrupted")

    def __init__(self, n_maps: int) -> None:
        self.n_maps = n_maps
        self._keys = np.empty(0, dtype=np.int64)
        self._counts = np.empty((0, 4), dtype=np.int64)
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []
        self._n_pending = 0
        self._totals = np.zeros(4, dtype=np.int64)

    @staticmethod
    def zeros(n: int) -> LinkCounters:
        return LinkCounters(n)

    def add(self, sender_ids, receiver_ids, delivered, corrupted) -> None:
        """Count one round's links (every listed link was sent) by their outcome."""
        keys = np.asarray(sender_ids, dtype=np.int64) * self.n_maps + receiver_ids
        counts = np.empty((len(keys), 4), dtype=np.int64)
        counts[:, 0] = 1
        counts[:, 1] = delivered
        counts[:, 2] = ~delivered & ~corrupted
        counts[:, 3] = corrupted
        self._totals += counts.sum(axis=0)
        if not self._add_known(keys, counts):
            self._pending.append((keys, counts))
            self._n_pending += len(keys)
            if self._n_pending > max(len(self._keys), 4096):
                self._merge()

    def _add_known(self, keys: np.ndarray, counts: np.ndarray) -> bool:
        """Add in place when the round's keys are distinct and all already stored (a
        formed swarm: the same links round after round); False if not done."""
        if self._pending or not len(self._keys) or (len(keys) > 1 and keys[0] >= keys[-1]):
            return False
        if len(keys) > 1 and not (keys[1:] > keys[:-1]).all():
            return False
        at = np.minimum(np.searchsorted(self._keys, keys), len(self._keys) - 1)
        if not (self._keys[at] == keys).all():
            return False
        self._counts[at] += counts
        return True

    def _merge(self) -> None:
        """Fold the pending rounds into the sorted key array."""
        if not self._pending:
            return
        keys = np.concatenate([self._keys, *(k for k, _ in self._pending)])
        counts = np.concatenate([self._counts, *(c for _, c in self._pending)])
        self._keys, inverse = np.unique(keys, return_inverse=True)
        inverse = inverse.reshape(-1)
        self._counts = np.stack(
            [np.bincount(inverse, counts[:, f], len(self._keys)) for f in range(4)], axis=1
        ).astype(np.int64)
        self._pending, self._n_pending = [], 0

    def keyed(self) -> tuple[np.ndarray, np.ndarray]:
        """(sorted keys sender · n + receiver, counts[k, FIELDS]) of every link counted."""
        self._merge()
        return self._keys, self._counts

    def pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(sender, receiver, counts[k, FIELDS]) of every link counted at least once."""
        keys, counts = self.keyed()
        sender, receiver = np.divmod(keys, self.n_maps)
        return sender, receiver, counts

    def dense(self, field: str) -> np.ndarray:
        """One count as an L×L matrix (rows: senders), zero where nothing was sent."""
        sender, receiver, counts = self.pairs()
        out = np.zeros((self.n_maps, self.n_maps), dtype=np.int64)
        out[sender, receiver] = counts[:, self.FIELDS.index(field)]
        return out

    @property
    def sent(self) -> np.ndarray:
        return self.dense("sent")

    @property
    def delivered(self) -> np.ndarray:
        return self.dense("delivered")

    @property
    def dropped(self) -> np.ndarray:
        return self.dense("dropped")

    @property
    def corrupted(self) -> np.ndarray:
        return self.dense("corrupted")

    def totals(self) -> dict[str, int]:
        return {k: int(v) for k, v in zip(self.FIELDS, self._totals, strict=True)}


class Medium:
    """Broadcast channel with per-receiver Bernoulli delivery, delay and bit errors."""

    def __init__(
        self,
        params: Params,
        model: LossModel,
        codec: BatchCodec,
        rng: np.random.Generator,
        schedule: Scheduler,
        *,
        fuzzer: CopyFuzzer | None = None,
        classify: Classifier = _invalid,
    ) -> None:
        self.model = model
        self.codec = codec
        self.rng = rng
        self.schedule = schedule
        self.fuzzer = fuzzer
        self.classify = classify
        self.latency_s = params.latency_s
        self.bitrate_bps = params.bitrate_bps
        self.ber = params.bit_error_rate
        self.params = params
        self.counters = LinkCounters(params.L)
        #: copies the receiving side refused, by reason (`stats["rejected"]["radio"]`)
        self.rejected: Counter[str] = Counter()

    def sharing(
        self, codec: BatchCodec, rng: np.random.Generator, classify: Classifier = _invalid
    ) -> Medium:
        """A second channel on the same air for other frames (a radio port's): the same
        loss model and its link states, latency, airtime, bit errors, fuzzer, scheduler,
        link counters and refusal counts; its own codec, generator and frame checks."""
        other = Medium(self.params, self.model, codec, rng, self.schedule, fuzzer=self.fuzzer,
                       classify=classify)  # fmt: skip
        other.counters, other.rejected = self.counters, self.rejected
        return other

    def delay_us(self, frame_len: np.ndarray) -> np.ndarray:
        """Latency plus airtime of each frame, in whole microseconds."""
        bits = 8.0 * np.asarray(frame_len, dtype=float)
        airtime = np.zeros_like(bits) if math.isinf(self.bitrate_bps) else bits / self.bitrate_bps
        return np.rint((self.latency_s + airtime) * 1e6).astype(np.int64)

    def broadcast(
        self,
        t_s: float,
        batch: FrameBatch,
        senders: np.ndarray,
        receivers: np.ndarray,
        pos: np.ndarray,
        on_deliver: DeliveryHandler,
    ) -> None:
        """Frame k of `batch` is sent by MAP senders[k] to every MAP in `receivers`.

        A round has at most one frame per sender (the counters and link states are
        updated through index grids, which do not accumulate repeated senders).
        """
        if len(batch) == 0 or len(receivers) == 0:
            return
        if len(np.unique(senders)) != len(senders):
            raise ValueError("a broadcast round carries at most one frame per sender")
        senders = np.asarray(senders, dtype=np.intp)
        receivers = np.asarray(receivers, dtype=np.intp)
        pos = np.ascontiguousarray(pos, dtype=np.float64)
        links = self.model.links(pos, senders, receivers, t_s, self.rng)
        corrupted = self._corrupt(batch, links)
        links.delivered &= ~corrupted
        self.counters.add(senders[links.row], receivers[links.col], links.delivered, corrupted)
        delays = self.delay_us(batch.lengths())
        for delay in np.unique(delays):
            rows = np.flatnonzero(delays == delay)
            self._schedule_rows(int(delay), batch, rows, senders, receivers, links, on_deliver)

    def _schedule_rows(self, delay, batch, rows, senders, receivers, links: Links, on_deliver):
        """Hand frames `rows` and their delivered copies on after `delay` µs, as pairs
        (frame, receiver MAP) ordered by frame, then receiver (`DeliveryHandler`)."""
        whole = len(rows) == len(batch)
        sub = batch if whole else batch.select(rows)
        local = np.full(len(batch), -1, dtype=np.intp)
        local[rows] = np.arange(len(rows))
        pick = links.delivered & (local[links.row] >= 0)
        frame, receiver = local[links.row[pick]], receivers[links.col[pick]]

        def deliver() -> None:
            hit = None if self.fuzzer is None else self.fuzzer.hit_copies(len(frame))
            parsed = self.codec.parse(sub)
            ok = np.ones(len(frame), dtype=bool) if hit is None else ~hit
            if not parsed.valid.all():
                self._refused(sub, parsed.valid, np.bincount(frame[ok], minlength=len(sub)))
                ok &= parsed.valid[frame]
            on_deliver(parsed, senders[rows], frame[ok], receiver[ok])
            if hit is not None and hit.any():
                self._deliver_damaged(sub, frame[hit], receiver[hit], senders[rows], on_deliver)

        self.schedule(delay, deliver)

    def _deliver_damaged(self, batch, frame, receiver, senders, on_deliver) -> None:
        """Damaged copies (copy n: frame[n] to MAP receiver[n]), each parsed and handed on
        to its receiver."""
        copies = self.fuzzer.damage(batch, frame)
        parsed = self.codec.parse(copies)
        self._refused(copies, parsed.valid, np.ones(len(frame), dtype=np.int64))
        kept = np.flatnonzero(parsed.valid)
        on_deliver(parsed, senders[frame], kept, receiver[kept])

    def _refused(self, batch: FrameBatch, valid: np.ndarray, copies: np.ndarray) -> None:
        """Count the refused frames of a delivery, once per copy that reached a receiver."""
        reasons = self.classify(batch, valid, self.codec)
        names, inverse = np.unique(reasons, return_inverse=True)
        totals = np.bincount(inverse.reshape(-1), weights=copies, minlength=len(names))
        for name, total in zip(names.tolist(), totals.tolist(), strict=True):
            if name and total:
                self.rejected[name] += int(total)

    def _corrupt(self, batch: FrameBatch, links: Links) -> np.ndarray:
        """Delivered links hit by at least one bit error: flipped, parsed, and corrupted
        (per link) if the CRC then fails; one uniform per link, then one bit per hit."""
        corrupted = np.zeros(len(links.row), dtype=bool)
        if self.ber <= 0:
            return corrupted
        bits = 8 * batch.lengths()
        p_hit = -np.expm1(bits * math.log1p(-self.ber))
        hit = (self.rng.random(len(links.row)) < p_hit[links.row]) & links.delivered
        refused = []
        for n in np.flatnonzero(hit).tolist():
            k = int(links.row[n])
            frame = bytearray(batch.frame(k))
            bit = int(self.rng.integers(bits[k]))
            frame[bit // 8] ^= 1 << (bit % 8)
            corrupted[n] = not self.codec.parse(FrameBatch.from_frames([bytes(frame)])).valid[0]
            if corrupted[n]:
                refused.append(bytes(frame))
        if refused:
            copies = FrameBatch.from_frames(refused)
            self._refused(copies, np.zeros(len(refused), dtype=bool), np.ones(len(refused)))
        return corrupted
