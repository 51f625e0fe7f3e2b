"""The D2D medium between MAPs: it alone decides who receives a broadcast, and when.

Senders hand it a batch of frames (one per sending MAP). For every alive receiver it
asks the loss model, adds a delay of latency + frame bits / bitrate, optionally
flips bits (a corrupted copy is parsed for real and fails its CRC), counts every
link, and hands each batch's bytes — parsed once, not once per receiver — to the
delivery callback when the delay has passed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cosim.core.jit import jit
from cosim.core.params import Params
from cosim.mavlink.codec import BatchCodec, FrameBatch, ParsedBatch
from radio.models import LossModel

#: (parsed frames, sender per frame, receiver ids, delivered[frame, receiver]).
DeliveryHandler = Callable[[ParsedBatch, np.ndarray, np.ndarray, np.ndarray], None]
#: schedule(delay_us, callback): run callback after delay in the radio-receive phase.
Scheduler = Callable[[int, Callable[[], None]], None]


@jit
def distance_matrix(pos: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """‖pos[rows[a]] − pos[cols[b]]‖ for every (a, b)."""
    out = np.empty((rows.shape[0], cols.shape[0]))
    for a in range(rows.shape[0]):
        for b in range(cols.shape[0]):
            dx = pos[rows[a], 0] - pos[cols[b], 0]
            dy = pos[rows[a], 1] - pos[cols[b], 1]
            out[a, b] = math.sqrt(dx * dx + dy * dy)
    return out


@jit
def count_round(sent, delivered, corrupted, dropped, senders, receivers, reach, ok, bad):
    """Add one round's outcomes (rows: senders, columns: receivers) to the link counters.

    A receiver listed twice counts twice (a sender appears once per round).
    """
    for a in range(senders.shape[0]):
        s = senders[a]
        for b in range(receivers.shape[0]):
            r = receivers[b]
            sent[s, r] += reach[a, b]
            delivered[s, r] += ok[a, b]
            corrupted[s, r] += bad[a, b]
            dropped[s, r] += reach[a, b] and not ok[a, b] and not bad[a, b]


@dataclass
class LinkCounters:
    """Per directed link (sender, receiver) counts, L×L."""

    sent: np.ndarray
    delivered: np.ndarray
    dropped: np.ndarray
    corrupted: np.ndarray

    @staticmethod
    def zeros(n: int) -> LinkCounters:
        return LinkCounters(*(np.zeros((n, n), dtype=np.int64) for _ in range(4)))

    def totals(self) -> dict[str, int]:
        return {
            k: int(getattr(self, k).sum()) for k in ("sent", "delivered", "dropped", "corrupted")
        }


class Medium:
    """Broadcast channel with per-receiver Bernoulli delivery, delay and bit errors."""

    def __init__(
        self,
        params: Params,
        model: LossModel,
        codec: BatchCodec,
        rng: np.random.Generator,
        schedule: Scheduler,
    ) -> None:
        self.model = model
        self.codec = codec
        self.rng = rng
        self.schedule = schedule
        self.latency_s = params.latency_s
        self.bitrate_bps = params.bitrate_bps
        self.ber = params.bit_error_rate
        self.counters = LinkCounters.zeros(params.L)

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
        dist = distance_matrix(
            np.ascontiguousarray(pos, dtype=np.float64),
            np.asarray(senders, dtype=np.intp),
            np.asarray(receivers, dtype=np.intp),
        )
        reach, delivered = self.model.deliver(dist, senders, receivers, pos, t_s, self.rng)
        delivered &= reach
        corrupted = self._corrupt(batch, delivered)
        delivered &= ~corrupted
        self._count(senders, receivers, reach, delivered, corrupted)
        delays = self.delay_us(batch.lengths())
        for delay in np.unique(delays):
            rows = np.flatnonzero(delays == delay)
            self._schedule_rows(int(delay), batch, rows, senders, receivers, delivered, on_deliver)

    def _schedule_rows(self, delay, batch, rows, senders, receivers, delivered, on_deliver):
        sub = batch if len(rows) == len(batch) else batch.select(rows)
        got = delivered[rows]

        def deliver() -> None:
            parsed = self.codec.parse(sub)
            ok = got & parsed.valid[:, None]
            on_deliver(parsed, senders[rows], receivers, ok)

        self.schedule(delay, deliver)

    def _corrupt(self, batch: FrameBatch, delivered: np.ndarray) -> np.ndarray:
        """Copies hit by at least one bit error: flipped, parsed, counted if the CRC fails."""
        corrupted = np.zeros_like(delivered)
        if self.ber <= 0:
            return corrupted
        bits = 8 * batch.lengths()
        p_hit = -np.expm1(bits * math.log1p(-self.ber))
        hit = (self.rng.random(delivered.shape) < p_hit[:, None]) & delivered
        for k, r in zip(*np.nonzero(hit), strict=True):
            frame = bytearray(batch.frame(int(k)))
            bit = int(self.rng.integers(bits[k]))
            frame[bit // 8] ^= 1 << (bit % 8)
            corrupted[k, r] = not self.codec.parse(FrameBatch.from_frames([bytes(frame)])).valid[0]
        return corrupted

    def _count(self, senders, receivers, reach, delivered, corrupted) -> None:
        c = self.counters
        count_round(
            c.sent, c.delivered, c.corrupted, c.dropped,
            np.asarray(senders, dtype=np.intp), np.asarray(receivers, dtype=np.intp),
            reach, delivered, corrupted,
        )  # fmt: skip
