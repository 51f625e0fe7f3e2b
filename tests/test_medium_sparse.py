"""The sparse D2D medium (issue 12): links found with a neighbour grid, per-link draws,
sparse link counters and Gilbert–Elliott state, against brute-force dense oracles."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.stats import binomtest

from cosim.core.params import JammingEvent, Params
from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.messages import DEBUG_ARRAY
from cosim.radio.medium import Medium
from cosim.radio.models import GilbertElliottLoss, Jamming, RangeLoss, make_loss_model
from cosim.swarm.law import pair_strength

CONFIDENCE = 0.99


def frames(n: int) -> FrameBatch:
    """n copies of one valid DEBUG_FLOAT_ARRAY frame (what is inside does not matter)."""
    from pymavlink.dialects.v20 import common as mav

    link = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    frame = link.debug_float_array_encode(1, b"BEACON", 1, [0.0] * 58).pack(link)
    return FrameBatch.from_frames([frame] * n)


class Run:
    """A Medium whose deliveries run at once; delivered[sender, receiver] per round."""

    def __init__(self, params: Params, model=None, seed: int = 3) -> None:
        self.params = params
        self.queue: list = []
        self.medium = Medium(
            params, model or make_loss_model(params), DEBUG_ARRAY, np.random.default_rng(seed),
            lambda delay, cb: self.queue.append(cb),
        )  # fmt: skip
        self.got = np.zeros((params.L, params.L), dtype=bool)

    def _on_deliver(self, parsed, senders, frame, receiver) -> None:
        self.got[senders[frame], receiver] = True

    def round(self, t_s, senders, receivers, pos) -> np.ndarray:
        """One broadcast; the L×L mask of what was delivered."""
        self.got[:] = False
        self.medium.broadcast(t_s, frames(len(senders)), senders, receivers, pos,
                              self._on_deliver)  # fmt: skip
        for cb in self.queue:
            cb()
        self.queue.clear()
        return self.got.copy()


def clustered(n: int, seed: int) -> np.ndarray:
    """Positions with dense clumps, a sparse background and exact duplicates."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-120, 120, (n, 2))
    pos[: n // 3] = rng.normal(0, 6, (n // 3, 2))
    pos[-3:] = pos[0]
    return pos


def dense_reach(pos, senders, receivers, r_m) -> np.ndarray:
    """Brute force: L×L mask of sender → receiver links closer than r_m (no self-links)."""
    d = np.linalg.norm(pos[senders][:, None] - pos[receivers][None, :], axis=2)
    ok = (d < r_m) & (senders[:, None] != receivers[None, :])
    out = np.zeros((len(pos), len(pos)), dtype=bool)
    out[np.ix_(senders, receivers)] = ok
    return out


@pytest.mark.parametrize("model", ["range", "bump", "gilbert-elliott"])
def test_reach_set_equals_brute_force(model):
    """Counted links (sent) are exactly the dense computation's pairs in reach, over
    rounds with changing senders and receivers (sparse counters, merged or not)."""
    prm = Params(L=150, radio_model=model)
    run = Run(prm)
    rng = np.random.default_rng(5)
    expect = np.zeros((prm.L, prm.L), dtype=np.int64)
    for k in range(12):
        pos = clustered(prm.L, k)
        alive = np.flatnonzero(rng.random(prm.L) < 0.8)
        senders = alive[rng.random(len(alive)) < 0.7]
        run.round(0.1 * k, senders, alive, pos)
        reach = dense_reach(pos, senders, alive, prm.r)
        expect += reach
        np.testing.assert_array_equal(run.medium.counters.sent, expect)
        c = run.medium.counters
        np.testing.assert_array_equal(c.sent, c.delivered + c.dropped + c.corrupted)
        assert run.medium.counters.totals()["sent"] == expect.sum()
    if model == "range":
        np.testing.assert_array_equal(c.delivered, expect)


def test_delivered_fraction_per_distance_band_is_a_ij():
    """Over many rounds on a fixed clumped layout, the delivered fraction in each
    distance band lies in the 99 % Clopper–Pearson interval of its draws around the
    band's mean a_ij (a Poisson-binomial count: the binomial interval is conservative)."""
    prm = Params(L=120, radio_model="bump")
    pos = clustered(prm.L, 11)
    ids = np.arange(prm.L)
    run = Run(prm, seed=21)
    rounds = 150
    delivered = sum(run.round(0.1 * k, ids, ids, pos).astype(np.int64) for k in range(rounds))
    dist = np.linalg.norm(pos[:, None] - pos[None, :], axis=2)
    a = pair_strength(dist, prm)
    np.fill_diagonal(a, 0.0)
    assert not delivered[a == 0].any()  # beyond r (and to itself): never
    edges = [0.0, 4.0, 8.0, 12.0, 16.0, 20.0, 22.0, 24.0]
    for lo_m, hi_m in itertools.pairwise(edges):
        band = (dist >= lo_m) & (dist < hi_m) & (a > 0)
        n = int(band.sum()) * rounds
        assert n > 2000, (lo_m, n)
        k = int(delivered[band].sum())
        ci = binomtest(k, n).proportion_ci(confidence_level=CONFIDENCE, method="exact")
        assert ci.low <= a[band].mean() <= ci.high, (lo_m, hi_m, k / n, a[band].mean())


def test_gilbert_elliott_mean_burst_is_one_over_p_bg():
    """On the plateau (a_ij = 1) with bad_pdr = 0 a loss is the bad state: burst lengths
    are geometric with mean 1/p_bg, delivered runs with mean 1/p_gb (±4 standard errors
    of the chain's geometric lengths; runs cut by the window's ends are left out, which
    biases the mean by about var/rounds, ≤ 0.03 here)."""
    p_gb, p_bg = 0.1, 0.25
    prm = Params(L=12, radio_model="gilbert-elliott", ge_p_good_bad=p_gb,
                 ge_p_bad_good=p_bg, ge_bad_pdr=0.0)  # fmt: skip
    rng = np.random.default_rng(2)
    pos = rng.uniform(-1.5, 1.5, (prm.L, 2))  # all within 3 m: a_ij = 1
    ids = np.arange(prm.L)
    run = Run(prm, seed=8)
    seq = np.array([run.round(0.1 * k, ids, ids, pos)[~np.eye(prm.L, dtype=bool)]
                    for k in range(3000)])  # fmt: skip
    for value, p in ((False, p_bg), (True, p_gb)):
        lengths = run_lengths(seq, value)
        se = np.sqrt((1 - p) / p**2 / len(lengths))
        assert abs(lengths.mean() - 1 / p) < 4 * se, (value, lengths.mean(), 1 / p)


def run_lengths(seq: np.ndarray, value: bool) -> np.ndarray:
    """Lengths of the complete runs of `value` down each column (runs cut by either end
    of the sequence are left out)."""
    out = []
    for col in seq.T:
        x = np.concatenate([[0], (col == value).astype(np.int8), [0]])
        starts, ends = np.flatnonzero(np.diff(x) == 1), np.flatnonzero(np.diff(x) == -1)
        keep = (starts > 0) & (ends < len(col))
        out.append((ends - starts)[keep])
    return np.concatenate(out)


def test_gilbert_elliott_state_is_sparse_and_resets_out_of_reach():
    """Only bad links are stored; a link of the round out of reach goes back to good,
    a link not in the round (its sender silent) keeps its state."""
    prm = Params(L=4, radio_model="gilbert-elliott", ge_p_good_bad=1.0, ge_p_bad_good=0.0)
    model = GilbertElliottLoss(prm, prm.L)
    pos = np.zeros((4, 2))
    rng = np.random.default_rng(0)
    model.links(pos, np.arange(4), np.arange(4), 0.0, rng)
    assert len(model.bad_keys) == 12  # p_gb = 1: every link went bad
    far = pos.copy()
    far[3] = (500.0, 0.0)
    model.links(far, np.arange(3), np.arange(4), 0.1, rng)
    bad = set(model.bad_keys.tolist())
    assert {0 * 4 + 3, 1 * 4 + 3, 2 * 4 + 3}.isdisjoint(bad)  # to MAP 3: out of reach
    assert {3 * 4 + 0, 3 * 4 + 1, 3 * 4 + 2} <= bad  # from MAP 3 (silent): kept


def test_jamming_still_blocks():
    """Inside the disk during the window nothing is delivered from or to a MAP; outside
    the window or the disk the range model's links stand."""
    event = JammingEvent(center_m=(0.0, 0.0), radius_m=10.0, t_start_s=1.0, t_end_s=2.0)
    prm = Params(L=200, radio_model="range", jamming=(event,))
    model = make_loss_model(prm)
    assert isinstance(model, Jamming) and isinstance(model.inner, RangeLoss)
    pos = clustered(prm.L, 4)
    ids = np.arange(prm.L)
    run = Run(prm, model)
    reach = dense_reach(pos, ids, ids, prm.r)
    inside = np.linalg.norm(pos, axis=1) <= 10.0
    assert inside.sum() > 10
    np.testing.assert_array_equal(run.round(0.5, ids, ids, pos), reach)
    jammed = run.round(1.5, ids, ids, pos)
    np.testing.assert_array_equal(jammed, reach & ~inside[:, None] & ~inside[None, :])
    np.testing.assert_array_equal(run.round(2.0, ids, ids, pos), reach)


@pytest.mark.parametrize("model", ["bump", "gilbert-elliott"])
def test_same_seed_same_deliveries(model):
    """Same seed: identical deliveries and counters round for round; another seed differs."""
    prm = Params(L=100, radio_model=model, bit_error_rate=1e-4)

    def trace(seed: int) -> tuple[np.ndarray, np.ndarray]:
        run = Run(prm, seed=seed)
        ids = np.arange(prm.L)
        got = np.array([run.round(0.1 * k, ids, ids, clustered(prm.L, k)) for k in range(6)])
        return got, run.medium.counters.corrupted

    a, b, c = trace(1), trace(1), trace(2)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[1].sum() > 0  # bit errors happened (their draws are in the trace)
    assert not np.array_equal(a[0], c[0])
