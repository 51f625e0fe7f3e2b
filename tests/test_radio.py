"""The D2D medium and its loss models (method.md §11), statistically, through `Medium`.

Link strength a_ij comes from the independent oracle in conftest (`ref.link`), the frames
from pymavlink, and the intervals from scipy (Clopper–Pearson)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav
from scipy.stats import binomtest

from cosim.core.params import JammingEvent, Params
from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.messages import DEBUG_ARRAY
from cosim.radio.medium import LinkCounters, Medium
from cosim.radio.models import (
    BumpLoss,
    GilbertElliottLoss,
    IdealLoss,
    Jamming,
    RangeLoss,
    make_loss_model,
)

CONFIDENCE = 0.99


def beacon_frames(senders) -> FrameBatch:
    """One DEBUG_FLOAT_ARRAY beacon per sender, packed by pymavlink."""
    frames = []
    for i in senders:
        link = mav.MAVLink(None, srcSystem=int(i) % 254 + 1, srcComponent=191)
        data = [float(i), -1.0, 0.5, 0.25, 3.0] + [0.0] * 53
        frames.append(link.debug_float_array_encode(123, b"BEACON", int(i), data).pack(link))
    return FrameBatch.from_frames(frames)


class Harness:
    """A Medium with a recording scheduler; deliveries summed per directed link."""

    def __init__(self, params: Params, model, seed: int = 1) -> None:
        self.queue: list[tuple[int, object]] = []
        self.medium = Medium(
            params,
            model,
            DEBUG_ARRAY,
            np.random.default_rng(seed),
            lambda delay, cb: self.queue.append((delay, cb)),
        )
        self.got = np.zeros((params.L, params.L), dtype=np.int64)
        self.delays: list[int] = []
        self.last: np.ndarray | None = None

    def _on_deliver(self, parsed, senders, frame, receiver) -> None:
        assert parsed.valid.all()  # what is handed on are the original, intact frames
        np.testing.assert_array_equal(parsed.fields["array_id"], senders)
        order = np.lexsort((receiver, frame))
        np.testing.assert_array_equal(order, np.arange(len(frame)))  # by frame, then receiver
        np.add.at(self.got, (senders[frame], receiver), 1)
        self.last[self._row[senders[frame]], self._col[receiver]] = True

    def broadcast(self, t_s, batch, senders, receivers, pos) -> np.ndarray:
        """One round; runs the scheduled deliveries; returns delivered[frame, receiver]."""
        senders, receivers = np.asarray(senders), np.asarray(receivers)
        self.last = np.zeros((len(senders), len(receivers)), dtype=bool)
        self._row = np.full(len(self.got), -1)
        self._row[senders] = np.arange(len(senders))
        self._col = np.full(len(self.got), -1)
        self._col[receivers] = np.arange(len(receivers))
        self.medium.broadcast(t_s, batch, senders, receivers, pos, self._on_deliver)
        for delay, cb in self.queue:
            self.delays.append(delay)
            cb()
        self.queue.clear()
        return self.last

    @property
    def counters(self) -> LinkCounters:
        return self.medium.counters


def clopper_pearson(k: int, n: int, confidence: float) -> tuple[float, float]:
    ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="exact")
    return ci.low, ci.high


# --- bump model (PDR = a_ij) -------------------------------------------------------------

DISTANCES = [2.0, 6.0, 9.0, 12.0, 14.0, 16.0, 18.0, 20.0, 22.0, 23.0, 23.9, 24.0, 26.0, 60.0]
N_SENDERS, ROUNDS = 50, 400  # 20 000 draws per distance


@pytest.fixture(scope="module")
def bump_run():
    """Co-located senders at the origin, one receiver per distance on the x axis."""
    n_rx = len(DISTANCES)
    prm = Params(L=N_SENDERS + n_rx)
    pos = np.zeros((prm.L, 2))
    pos[N_SENDERS:, 0] = DISTANCES
    senders, receivers = np.arange(N_SENDERS), np.arange(N_SENDERS, prm.L)
    h = Harness(prm, BumpLoss(prm), seed=2024)
    batch = beacon_frames(senders)
    seq = np.zeros((ROUNDS, N_SENDERS, n_rx), dtype=bool)
    for k in range(ROUNDS):
        seq[k] = h.broadcast(0.1 * k, batch, senders, receivers, pos)
    return prm, h, seq


def test_bump_delivery_ratio_is_a_ij(bump_run, ref):
    prm, h, _ = bump_run
    n = N_SENDERS * ROUNDS
    conf = 1 - (1 - CONFIDENCE) / len(DISTANCES)  # 99 % for the family of distances
    saw_slope = 0
    for r, dist in enumerate(DISTANCES):
        col = N_SENDERS + r
        a = ref.link(dist, prm)
        delivered = int(h.got[:N_SENDERS, col].sum())
        sent = int(h.counters.sent[:N_SENDERS, col].sum())
        assert delivered == int(h.counters.delivered[:N_SENDERS, col].sum())
        if a == 0.0:  # at and beyond r: the link does not exist
            assert dist >= prm.r
            assert sent == 0 and delivered == 0
            continue
        assert sent == n
        lo, hi = clopper_pearson(delivered, n, conf)
        assert lo <= a <= hi, f"d={dist} m: a_ij={a:.4f}, {delivered}/{n} delivered"
        if 0.02 < a < 0.98:
            saw_slope += 1
            # the test has power: it would see a ±2 % error in the probability
            assert not lo <= a + 0.02 <= hi and not lo <= a - 0.02 <= hi
    assert saw_slope >= 6
    assert ref.link(2.0, prm) == 1.0 and ref.link(6.0, prm) == 1.0  # plateau covered


def test_bump_counters_add_up(bump_run):
    _, h, _ = bump_run
    c = h.counters
    np.testing.assert_array_equal(c.sent, c.delivered + c.dropped + c.corrupted)
    assert c.corrupted.sum() == 0
    np.testing.assert_array_equal(h.got, c.delivered)
    assert c.totals() == {
        k: int(getattr(c, k).sum()) for k in ("sent", "delivered", "dropped", "corrupted")
    }


def test_bump_losses_are_independent_packet_to_packet(bump_run):
    """Loss after a loss is as likely as any loss (memoryless, unlike Gilbert–Elliott)."""
    _, _, seq = bump_run
    r = DISTANCES.index(16.0)
    lost = ~seq[:, :, r]
    prev, cur = lost[:-1].ravel(), lost[1:].ravel()
    p_marg = lost.mean()
    lo, hi = clopper_pearson(int(cur[prev].sum()), int(prev.sum()), 0.999)
    assert 0.1 < p_marg < 0.9
    assert lo <= p_marg <= hi


def test_delay_is_latency_plus_airtime(bump_run):
    prm, h, _ = bump_run
    frame_len = len(beacon_frames([0]).frame(0))
    assert set(h.delays) == {round((prm.latency_s + 8 * frame_len / prm.bitrate_bps) * 1e6)}
    m = Medium(
        Params(latency_s=0.003, bitrate_bps=math.inf),
        IdealLoss(),
        DEBUG_ARRAY,
        np.random.default_rng(0),
        lambda d, cb: None,
    )
    assert m.delay_us(np.array([10, 300])).tolist() == [3000, 3000]
    m = Medium(
        Params(latency_s=0.0, bitrate_bps=250_000.0),
        IdealLoss(),
        DEBUG_ARRAY,
        np.random.default_rng(0),
        lambda d, cb: None,
    )
    assert m.delay_us(np.array([10, 300])).tolist() == [320, 9600]


# --- range and ideal ---------------------------------------------------------------------


def test_range_model_delivers_iff_closer_than_r():
    dists = [0.5, 12.0, 23.9, 23.999, 24.0, 24.001, 30.0]
    prm = Params(L=1 + len(dists), radio_model="range")
    model = make_loss_model(prm)
    assert isinstance(model, RangeLoss)
    pos = np.zeros((prm.L, 2))
    pos[1:, 1] = dists
    h = Harness(prm, model)
    everyone = np.arange(prm.L)
    for k in range(3):
        got = h.broadcast(k * 0.1, beacon_frames([0]), [0], everyone, pos)
        assert got[0].tolist() == [False] + [d < prm.r for d in dists]
    assert h.counters.sent[0].tolist() == [0] + [3 * (d < prm.r) for d in dists]
    assert h.counters.dropped.sum() == 0


def test_ideal_model_delivers_everything_but_to_self():
    prm = Params(L=4, radio_model="ideal")
    model = make_loss_model(prm)
    assert isinstance(model, IdealLoss)
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [500.0, 0.0], [1e5, -1e5]])
    h = Harness(prm, model)
    everyone = np.arange(4)
    got = h.broadcast(0.0, beacon_frames(everyone), everyone, everyone, pos)
    np.testing.assert_array_equal(got, ~np.eye(4, dtype=bool))
    np.testing.assert_array_equal(h.counters.sent, ~np.eye(4, dtype=bool))


# --- Gilbert–Elliott ---------------------------------------------------------------------


def _ge_sequences(prm: Params, dist: float, rounds: int) -> np.ndarray:
    """delivered[round, link] of the N_SENDERS × (L − N_SENDERS) independent links from
    senders at the origin to receivers on a circle of radius `dist`."""
    n_rx = prm.L - N_SENDERS
    pos = np.zeros((prm.L, 2))
    angle = 2 * np.pi * np.arange(n_rx) / n_rx
    pos[N_SENDERS:] = dist * np.column_stack([np.cos(angle), np.sin(angle)])
    model = make_loss_model(prm)
    assert isinstance(model, GilbertElliottLoss)
    h = Harness(prm, model, seed=77)
    senders, receivers = np.arange(N_SENDERS), np.arange(N_SENDERS, prm.L)
    batch = beacon_frames(senders)
    seq = np.zeros((rounds, N_SENDERS * n_rx), dtype=bool)
    for k in range(rounds):
        seq[k] = h.broadcast(0.1 * k, batch, senders, receivers, pos).ravel()
    return seq


def test_gilbert_elliott_losses_come_in_bursts():
    """On the plateau (a_ij = 1) with bad_pdr = 0 a loss is exactly the bad state, so the
    loss process is the Markov chain itself: P(loss) = p_gb/(p_gb + p_bg),
    P(loss | loss) = 1 − p_bg, P(loss | delivered) = p_gb.

    Successive packets of a link are correlated (ρ = 1 − p_gb − p_bg = 0.65 per packet),
    so P(loss) is tested on every 25th packet only (ρ²⁵ ≈ 2e-5: independent draws, as an
    exact binomial interval needs); the conditional ratios are exact as they stand."""
    p_gb, p_bg = 0.05, 0.3
    prm = Params(
        L=N_SENDERS + 40,
        radio_model="gilbert-elliott",
        ge_p_good_bad=p_gb,
        ge_p_bad_good=p_bg,
        ge_bad_pdr=0.0,
    )
    seq = _ge_sequences(prm, 3.0, 420)  # 2 000 links
    lost = ~seq[20:]  # skip the start (all links begin good)
    prev, cur = lost[:-1].ravel(), lost[1:].ravel()
    marginal = lost.mean()
    after_loss = cur[prev].mean()
    assert after_loss > marginal + 0.3  # bursty
    stationary = p_gb / (p_gb + p_bg)
    thinned = ~seq[25::25]  # 16 rounds × 2 000 links, 32 000 draws
    lo, hi = clopper_pearson(int(thinned.sum()), thinned.size, 0.999)
    assert lo <= stationary <= hi, (int(thinned.sum()), thinned.size)
    # power: rejects an error of ±0.02 (±14 %), the memoryless p_gb and swapped p_gb, p_bg
    for wrong in (stationary - 0.02, stationary + 0.02, p_gb, p_bg / (p_gb + p_bg)):
        assert not lo <= wrong <= hi, wrong
    lo, hi = clopper_pearson(int(cur[prev].sum()), int(prev.sum()), 0.999)
    assert lo <= 1 - p_bg <= hi
    lo, hi = clopper_pearson(int(cur[~prev].sum()), int((~prev).sum()), 0.999)
    assert lo <= p_gb <= hi


def test_gilbert_elliott_on_the_slope_is_still_bursty(ref):
    """At 10 m (a_ij ≈ 0.92) a loss is mostly the bad state: P(loss | loss) ≈ 0.53 against
    P(loss) ≈ 0.21; the PDR falls below a_ij."""
    prm = Params(L=N_SENDERS + 1, radio_model="gilbert-elliott", ge_bad_pdr=0.0)
    delivered = _ge_sequences(prm, 10.0, 400)[20:]
    lost = ~delivered
    prev, cur = lost[:-1].ravel(), lost[1:].ravel()
    assert cur[prev].mean() > lost.mean() + 0.15
    assert delivered.mean() < ref.link(10.0, prm) - 0.05


# --- jamming -----------------------------------------------------------------------------


@pytest.mark.parametrize("inner", ["ideal", "bump"])
def test_jamming_silences_maps_inside_the_disk_during_the_window(inner):
    event = JammingEvent(center_m=(0.0, 0.0), radius_m=30.0, t_start_s=10.0, t_end_s=15.0)
    prm = Params(L=5, radio_model=inner, jamming=(event,))
    model = make_loss_model(prm)
    assert isinstance(model, Jamming)
    # A, B inside the disk; C, D outside (C–D and B–C 3 m apart: a_ij = 1); E far away
    pos = np.array([[0.0, 0.0], [27.0, 0.0], [31.0, 0.0], [34.0, 0.0], [500.0, 0.0]])
    inside = np.array([True, True, False, False, False])
    h = Harness(prm, model)
    everyone = np.arange(5)
    batch = beacon_frames(everyone)
    near = np.sqrt(((pos[:, None] - pos[None]) ** 2).sum(-1)) < 5.0
    np.fill_diagonal(near, False)  # pairs with a_ij = 1 under either model
    for t in (9.99, 15.0, 20.0):  # before and after the window: untouched
        got = h.broadcast(t, batch, everyone, everyone, pos)
        assert got[near].all(), t
    jammed = inside[:, None] | inside[None, :]
    dropped_before = h.counters.dropped.copy()
    for t in (10.0, 12.5, 14.99):
        got = h.broadcast(t, batch, everyone, everyone, pos)
        assert not got[jammed].any(), t
        assert got[near & ~jammed].all(), t  # C <-> D still talk
        assert got[near & ~jammed].sum() == 2
    # jammed copies count as sent and dropped, not as never sent
    new_drops = h.counters.dropped - dropped_before
    assert (new_drops[near & jammed] == 3).all()
    np.testing.assert_array_equal(h.counters.sent, h.counters.delivered + h.counters.dropped)


# --- bit errors --------------------------------------------------------------------------


def test_bit_errors_are_counted_as_corrupted_and_not_delivered():
    ber = 2e-5
    n_tx, n_rx, rounds = 40, 5, 100  # 20 000 copies
    prm = Params(L=n_tx + n_rx, radio_model="ideal", bit_error_rate=ber)
    pos = np.zeros((prm.L, 2))
    senders, receivers = np.arange(n_tx), np.arange(n_tx, prm.L)
    h = Harness(prm, IdealLoss(), seed=9)
    batch = beacon_frames(senders)
    frame_len = int(batch.lengths()[0])
    assert (batch.lengths() == frame_len).all()
    for k in range(rounds):
        h.broadcast(0.1 * k, batch, senders, receivers, pos)
    c = h.counters
    n = n_tx * n_rx * rounds
    corrupted = int(c.corrupted.sum())
    assert c.sent.sum() == n and c.dropped.sum() == 0
    np.testing.assert_array_equal(c.delivered + c.corrupted, c.sent)
    np.testing.assert_array_equal(h.got, c.delivered)  # corrupted copies never handed on
    p_hit = 1 - (1 - ber) ** (8 * frame_len)  # every single-bit flip fails the CRC
    lo, hi = clopper_pearson(corrupted, n, CONFIDENCE)
    assert lo <= p_hit <= hi, (corrupted, n, p_hit)
    assert corrupted > 100
