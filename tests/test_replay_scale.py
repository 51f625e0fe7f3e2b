"""`cosim replay` at 10 000 MAPs: per-link delivery and silence limits without n² memory
or a Python loop per MAP, equal to the per-MAP computation they replace."""

from __future__ import annotations

import tracemalloc

import numpy as np

from cosim.mavlink.messages import BEACON_NAME, RX_NAME
from cosim.observe.delivery import LinkDelivery
from cosim.observe.timekeys import KEY_SHIFT, group_keys
from cosim.observe.timeline import LOST_MIN_S, LOST_PERIODS, lost_after_us

N = 10_000
PAIRS = 29  # (sender, count) pairs of one RXCOUNT frame


def synthetic_debug(rng: np.random.Generator, seconds: int = 2) -> dict[str, np.ndarray]:
    """DEBUG_FLOAT_ARRAY fields of a run of N MAPs: beacons at 10 Hz, one RXCOUNT report
    per MAP per second naming 29 random senders."""
    beacon_t = np.repeat(np.arange(1, 10 * seconds + 1) * 100_000, N)
    beacon_id = np.tile(np.arange(N), 10 * seconds)
    rx_t = np.repeat(np.arange(1, seconds + 1) * 1_000_000, N)
    rx_id = np.tile(np.arange(N), seconds)
    data = np.zeros((len(rx_t), 2 * PAIRS), dtype=np.float32)
    data[:, 0::2] = rng.integers(0, N, (len(rx_t), PAIRS))
    data[:, 1::2] = rng.integers(0, 11, (len(rx_t), PAIRS))
    beacons = np.zeros((len(beacon_t), 2 * PAIRS), dtype=np.float32)
    names = np.r_[np.full(len(beacon_t), BEACON_NAME), np.full(len(rx_t), RX_NAME)]
    t = np.r_[beacon_t, rx_t]
    order = np.argsort(t, kind="stable")
    return {
        "name": names[order],
        "array_id": np.r_[beacon_id, rx_id][order],
        "data": np.concatenate([beacons, data])[order],
        "t_us": t[order],
    }


def test_delivery_of_10000_maps_is_sparse():
    """Two reports per MAP at N = 10 000: dense R×n heard and sent would be 3.2 GB; the
    sparse form stays under 100 MB and answers per (report, sender) pair exactly."""
    rng = np.random.default_rng(0)
    dbg = synthetic_debug(rng)
    maps, grid_us = np.arange(N), np.arange(0, 21) * 100_000
    tracemalloc.start()
    d = LinkDelivery.from_reports(dbg, maps, grid_us)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert d is not None and d.reports == 2 * N
    assert peak < 100e6, peak
    k = rng.integers(0, d.reports, 500)
    receiver, second = k // 2, k % 2  # reports sorted by (receiver, time)
    frame = second * N + receiver  # RXCOUNT frames in time order, then by receiver
    rx = dbg["data"][dbg["name"] == RX_NAME][frame]
    for kk, pairs in zip(k, rx, strict=True):
        want = np.zeros(N)
        np.add.at(want, pairs[0::2].astype(int), pairs[1::2])
        np.testing.assert_array_equal(d.heard(np.full(N, kk), maps), want)
    np.testing.assert_array_equal(d.sent(k, rng.integers(0, N, 500)), 10.0)  # 10 Hz, 1 s
    np.testing.assert_array_equal(d.at[:, 9], -1)  # no report before 1 s
    np.testing.assert_array_equal(d.at[:, 10], 2 * maps)
    np.testing.assert_array_equal(d.at[:, 20], 2 * maps + 1)


def test_silence_limits_equal_the_per_map_median():
    """The vectorised per-MAP median period equals np.median MAP by MAP, including MAPs
    with repeated stamps, with too few stamps, and with none."""
    rng = np.random.default_rng(1)
    n = 300
    group = rng.integers(0, n - 10, 20_000)  # the last MAPs never speak
    group[:3] = n - 8  # one MAP with a single stamp repeated three times
    t = rng.integers(0, 10_000_000, len(group))
    t[:3] = 7
    t[3:40] = t[40:77]  # repeated stamps within and across MAPs
    _, keys = group_keys(group, t)
    got = lost_after_us(keys, n)[:, 0]
    want = np.full(n, LOST_MIN_S * 1e6)
    for g in range(n):
        u = np.unique(t[group == g])
        if len(u) > 2:
            want[g] = max(LOST_PERIODS * float(np.median(np.diff(u))), LOST_MIN_S * 1e6)
    np.testing.assert_array_equal(got, want)
    assert got[n - 8] == LOST_MIN_S * 1e6 and keys.max() < n * KEY_SHIFT
