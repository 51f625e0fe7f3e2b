"""Delivery probabilities the radio models promise, held to exact binomial intervals.

Each statistical test checks a delivery ratio against the configured value with a
Clopper–Pearson interval (99.9 % for the family) and shows it has power: the same
interval rejects the value a plausible one-line bug would give. Link strengths come
from the SPEC oracle (`ref.link`), never from the library; the last test watches a
running co-simulation's ground link."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.core.params import Params
from cosim.radio.ground import LossyGround, make_ground_model
from cosim.radio.models import GilbertElliottLoss, make_loss_model
from cosim.sim.engine import CoSimulation
from tests.test_radio import Harness, beacon_frames, clopper_pearson

FAMILY = 0.999  # confidence for all the intervals of one test together

# --- Gilbert–Elliott: the bad state's delivery probability --------------------------------

BAD_PDR = 0.3
GE_DISTANCES = (3.0, 14.0, 20.0)  # a_ij = 1 (plateau), ≈ 0.63 (> bad_pdr), ≈ 0.13 (< bad_pdr)
GE_SENDERS, GE_ROUNDS = 50, 400  # 20 000 packets per distance


def test_gilbert_elliott_bad_state_delivers_min_of_a_ij_and_bad_pdr(ref):
    """With p(good → bad) = 1 and p(bad → good) = 0 every link is bad from its first packet
    on, so each packet is an independent Bernoulli(min(a_ij, bad_pdr)): bad_pdr where the
    link is stronger (plateau and slope), a_ij where it is weaker."""
    n_rx = len(GE_DISTANCES)
    prm = Params(
        L=GE_SENDERS + n_rx,
        radio_model="gilbert-elliott",
        ge_p_good_bad=1.0,
        ge_p_bad_good=0.0,
        ge_bad_pdr=BAD_PDR,
    )
    model = make_loss_model(prm)
    assert isinstance(model, GilbertElliottLoss)
    pos = np.zeros((prm.L, 2))  # senders at the origin, one receiver per distance on x
    pos[GE_SENDERS:, 0] = GE_DISTANCES
    senders, receivers = np.arange(GE_SENDERS), np.arange(GE_SENDERS, prm.L)
    h = Harness(prm, model, seed=31)
    batch = beacon_frames(senders)
    for k in range(GE_ROUNDS):
        h.broadcast(0.1 * k, batch, senders, receivers, pos)
    n = GE_SENDERS * GE_ROUNDS
    conf = 1 - (1 - FAMILY) / n_rx
    for r, dist in enumerate(GE_DISTANCES):
        a = ref.link(dist, prm)
        expected = min(a, BAD_PDR)
        col = GE_SENDERS + r
        assert int(h.counters.sent[:GE_SENDERS, col].sum()) == n
        delivered = int(h.got[:GE_SENDERS, col].sum())
        lo, hi = clopper_pearson(delivered, n, conf)
        assert lo <= expected <= hi, f"d={dist} m: expected {expected:.4f}, {delivered}/{n}"
        # power: rejects a lossless bad state (0), an ignored bad state (a_ij) and, where
        # the min matters, bad_pdr itself; and any error of ±0.04
        wrong = {0.0, expected - 0.04, expected + 0.04} | ({a} if a > BAD_PDR else {BAD_PDR})
        for value in wrong:
            assert not lo <= value <= hi, f"d={dist} m: {value:.4f} not rejected"
    assert ref.link(3.0, prm) == 1.0 and ref.link(20.0, prm) < BAD_PDR < ref.link(14.0, prm)


# --- the lossy ground link ---------------------------------------------------------------

GROUND_RX, GROUND_ROUNDS = 200, 200  # 40 000 copies


@pytest.mark.parametrize("pdr", [0.7, 0.9, 0.25])
def test_lossy_ground_delivers_with_probability_pdr(pdr):
    """Each MAP gets each centre broadcast with probability ground_pdr; every MAP is
    reached. The interval rejects 1 − pdr (an inverted draw) and pdr ± 0.02."""
    model = make_ground_model(Params(ground_link="lossy", ground_pdr=pdr))
    assert isinstance(model, LossyGround)
    rng = np.random.default_rng(int(pdr * 100))
    gcs, receivers = np.array([-1]), np.arange(GROUND_RX)
    pos = np.zeros((GROUND_RX, 2))
    delivered = 0
    for k in range(GROUND_ROUNDS):
        reach, got = model.deliver(None, gcs, receivers, pos, 0.1 * k, rng)
        assert reach.shape == got.shape == (1, GROUND_RX) and reach.all()
        delivered += int(got.sum())
    n = GROUND_RX * GROUND_ROUNDS
    lo, hi = clopper_pearson(delivered, n, FAMILY)
    assert lo <= pdr <= hi, f"pdr={pdr}: {delivered}/{n} delivered"
    for value in (1 - pdr, pdr - 0.02, pdr + 0.02):
        assert not lo <= value <= hi, f"pdr={pdr}: {value:.3f} not rejected"


def test_lossy_ground_extremes_are_exact():
    """pdr = 1 delivers every copy and pdr = 0 none (the draws are uniform on [0, 1))."""
    receivers = np.arange(GROUND_RX)
    rng = np.random.default_rng(5)
    for pdr, want in ((1.0, True), (0.0, False)):
        for k in range(20):
            _, got = LossyGround(pdr).deliver(None, np.array([-1]), receivers, None, k, rng)
            assert (got == want).all(), f"pdr={pdr}: {int(got.sum())}/{got.size} delivered"


# --- the lossy ground link inside a running co-simulation --------------------------------


def test_cosim_lossy_ground_reaches_each_map_with_probability_pdr():
    """Every CENTERS broadcast reaches each alive MAP with probability ground_pdr: the
    receivers the controllers are handed, summed over broadcasts, are Binomial(broadcasts ×
    alive, pdr). The interval rejects 1 − pdr (an inverted draw) and the ideal link (1)."""
    pdr = 0.7
    prm = Params(L=30, M=200, duration_s=3.0, ground_link="lossy", ground_pdr=pdr)
    sim = CoSimulation(prm, 3)
    handed: list[np.ndarray] = []
    on_centers = sim.controllers.on_centers

    def counting(parsed, receivers):
        handed.append(np.asarray(receivers).copy())
        on_centers(parsed, receivers)

    sim.controllers.on_centers = counting
    sim.run()
    assert len(handed) == sim.frames["ground"] == round(prm.duration_s / prm.centroid_period_s) + 1
    for rx in handed:
        assert len(np.unique(rx)) == len(rx) and set(rx) <= set(range(prm.L))
    got, n = sum(len(rx) for rx in handed), len(handed) * prm.L  # nobody fails
    lo, hi = clopper_pearson(got, n, 0.999)
    assert lo <= pdr <= hi, f"{got}/{n} centre copies delivered, pdr = {pdr}"
    assert not lo <= 1 - pdr <= hi and hi < 1.0
