"""The MAP controllers' sparse knowledge: a control tick visits the entries heard and
not expired (not L per MAP), memory grows with the entries heard, and the slots act as
the dense L×L semantics (tests/reference/controller.py `Dense`)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.core.params import Params
from cosim.mavlink.messages import DEBUG_ARRAY
from cosim.sim.controller import ControllerBank
from cosim.swarm.law import _heard_row
from tests.reference import controller as ref_controller

SPACING_M = 6.0  # grid spacing of the spread MAPs: a handful within radio reach


class CountingReads(np.ndarray):
    """An int64 array that counts its element reads (the uncompiled law's work)."""

    reads = 0

    def __getitem__(self, key):
        CountingReads.reads += 1
        return super().__getitem__(key)


def _spread_bank(n: int, params: Params) -> ControllerBank:
    """n MAPs on a square grid; each heard, at t = 0, the beacons of the MAPs within r."""
    bank = ControllerBank(params, n)
    side = int(np.ceil(np.sqrt(n)))
    ids = np.arange(n)
    bank.own_q[:] = SPACING_M * (ids % side + 1j * (ids // side))
    bank.centers[:] = 0.0
    dist = np.abs(bank.own_q[:, None] - bank.own_q[None, :])
    frame, receiver = np.nonzero((dist <= params.r) & (dist > 0))
    bank.on_beacons(DEBUG_ARRAY.parse(bank.beacons(ids, 0)), frame, receiver, 0)
    return bank


def _heard_us_reads(bank: ControllerBank, ids: np.ndarray, t_us: int) -> int:
    """Reads of heard_us by one tick of the uncompiled `control_heard` (same arguments
    as `ControllerBank.control`)."""
    k = bank.known
    heard_us = k.heard_us.view(CountingReads)
    CountingReads.reads = 0
    centers = bank.centers.view(np.float64).reshape(bank.n, -1, 2)
    for i in ids:  # `control_heard`'s rows, uncompiled (a row per MAP: `_heard_row`)
        _heard_row.py_func(
            i, k.cols, k.count, k.floor_us, heard_us, t_us - bank.timeout_us, k.q, k.p, k.nu,
            bank.own_q, bank.own_p, centers, bank.params.law_record,
        )  # fmt: skip
    return CountingReads.reads


def test_tick_work_is_proportional_to_entries_heard():
    """At L = 2 000 spread MAPs a tick reads heard_us once per heard entry (keep or drop),
    as at L = 200 — not L per MAP; expired entries are read once more, then gone. The
    knowledge's memory is a few slots per MAP, not L."""
    params = Params()
    per_map, width = {}, {}
    for n in (200, 2000):
        bank = _spread_bank(n, params)
        ids = np.arange(n)
        heard = int(bank.known.count.sum())
        assert heard == np.count_nonzero(bank.knowledge_tables().heard_us > -(2**60))
        per_map[n] = _heard_us_reads(bank, ids, 10_000) / n
        assert per_map[n] == pytest.approx(heard / n)
        assert bank.known.count.sum() == heard  # nothing expired yet
        late = 1 + bank.timeout_us  # every entry expired: dropped on this tick
        assert _heard_us_reads(bank, ids, late) == heard
        assert bank.known.count.sum() == 0
        assert _heard_us_reads(bank, ids, late) == 0
        width[n] = bank.known.cols.shape[1]
    assert per_map[200] >= 2 and per_map[2000] <= 1.2 * per_map[200]
    assert width[2000] == width[200] <= 64  # slots per MAP: what one MAP hears, not n


def _random_round(bank: ControllerBank, dense, rng: np.random.Generator, t_us: int) -> None:
    """Some MAPs beacon from new random states; each copy delivered with p = 0.3, into
    the bank and into the dense reference."""
    n = bank.n
    bank.own_q[:] = rng.uniform(0, 40, n) + 1j * rng.uniform(0, 40, n)
    bank.own_p[:] = rng.normal(0, 1, n) + 1j * rng.normal(0, 1, n)
    bank.own_users[:] = rng.integers(0, 40, n)
    senders = np.flatnonzero(rng.random(n) < 0.5)
    if rng.random() < 0.5:  # frames in any order: the store's ascending-sender hint off
        senders = rng.permutation(senders)
    receivers = np.flatnonzero(rng.random(n) < 0.8)
    frame, col = np.nonzero(rng.random((len(senders), len(receivers))) < 0.3)
    parsed = DEBUG_ARRAY.parse(bank.beacons(senders, t_us))
    bank.on_beacons(parsed, frame, receivers[col], t_us)
    ref_controller.on_beacons(dense, parsed, frame, receivers[col], t_us)


@pytest.mark.parametrize("seed", range(4))
def test_sparse_knowledge_equals_dense_semantics(seed):
    """Random beacon rounds and control ticks of random subsets over several timeouts:
    u equals the dense numpy oracle bit for bit, and after a tick each MAP's list is
    exactly its fresh columns, ascending, holding the dense tables' values; the RXCOUNT
    counts equal the dense counts."""
    rng = np.random.default_rng(seed)
    params = Params(L=60, neighbor_timeout_s=0.3)
    bank = ControllerBank(params, params.L)
    bank.centers[:] = rng.uniform(0, 40, (bank.n, params.k)) * (1 + 1j)
    dense = ref_controller.Dense(bank.n)
    t_us = t_tick = 0
    for _ in range(60):
        t_us += int(rng.integers(10_000, 120_000))
        _random_round(bank, dense, rng, t_us)
        if rng.random() < 0.3:
            continue  # several rounds between ticks: lists grow, rows overflow
        ids = np.flatnonzero(rng.random(bank.n) < 0.7)
        t_tick = max(t_tick, t_us + int(rng.integers(0, 50_000)))  # ticks never go back
        want = ref_controller.control(bank, ids, t_tick, dense.tables())
        np.testing.assert_array_equal(bank.control(ids, t_tick), want)
        since = t_tick - bank.timeout_us
        got = bank.knowledge_tables()
        for i in ids:
            fresh = np.flatnonzero(dense.heard_us[i] >= since)
            k = bank.known
            np.testing.assert_array_equal(k.cols[i, : k.count[i]], fresh)
            for mine, theirs in zip(got, dense.tables(), strict=True):
                np.testing.assert_array_equal(mine[i, fresh], theirs[i, fresh])
        if rng.random() < 0.2:  # RXCOUNT reports of some MAPs: the others keep counting
            reporters = np.flatnonzero(rng.random(bank.n) < 0.5)
            receiver, sender, counts = bank.rx_counts()
            rx = np.zeros((bank.n, bank.n), dtype=np.int64)
            rx[receiver, sender] = counts
            np.testing.assert_array_equal(rx, dense.rx_count)
            bank.rx_reports(reporters, t_us)
            dense.rx_count[reporters] = 0
    assert bank.known.cols.shape[1] > 16  # some row outgrew the first slots


def test_rx_tally_folds_its_keys_and_counts_as_a_raw_log_would(monkeypatch):
    """The RXCOUNT tally folds the stored beacons' keys into counts (a run without a tlog
    never reports: a raw key log grew without end); counts and `take` are what a plain
    log of every key gives, across folds."""
    from cosim.sim import reports

    monkeypatch.setattr(reports, "FOLD_AT", 50)
    rng = np.random.default_rng(4)
    tally, log = reports.RxTally(9), []
    for _ in range(40):
        r, s = rng.integers(0, 9, 7), rng.integers(0, 9, 7)
        tally.add(r, s)
        log.append(r * 9 + s)
    assert len(tally._keys) <= 81 and tally._pending_len < 50  # folded, bounded by n²
    keys, counts = np.unique(np.concatenate(log), return_counts=True)
    receiver, sender, got = tally.counts()
    np.testing.assert_array_equal(receiver * 9 + sender, keys)
    np.testing.assert_array_equal(got, counts)
    ids = np.array([0, 3, 8])
    receiver, sender, got = tally.take(ids)
    mine = np.isin(keys // 9, ids)
    np.testing.assert_array_equal(receiver * 9 + sender, keys[mine])
    np.testing.assert_array_equal(got, counts[mine])
    receiver, sender, got = tally.counts()
    np.testing.assert_array_equal(receiver * 9 + sender, keys[~mine])
    np.testing.assert_array_equal(got, counts[~mine])
