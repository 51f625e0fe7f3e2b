"""`cosim replay`: the MAP topology timeline rebuilt from a tlog alone equals the run's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cosim import scenarios
from cosim.app.cli import main
from cosim.app.runner import run_scenario
from cosim.mavlink.messages import BEACON_NAME, DEBUG_ARRAY, RX_NAME
from cosim.mavlink.tlog_networks import message_fields, scan_file
from cosim.observe.delivery import LinkDelivery
from cosim.observe.frame import MAP_FAILED, MAP_OVER_CAPACITY
from cosim.observe.output import read_metrics
from cosim.observe.replay import ReplayError, replay
from cosim.observe.timekeys import KEY_SHIFT
from cosim.observe.timeline import telemetry_timeline
from tests.rrd_read import read_rrd

T_FAIL = 1.5
OVERRIDES = ["duration_s=3", f'failures=[{{t_s={T_FAIL}, fraction=0.2, kind="random"}}]']
ROOT = Path(__file__).resolve().parents[1]


class Capture:
    """World state at every sample of the run that writes the tlog."""

    def __init__(self) -> None:
        self.snaps: list[dict] = []

    def on_sample(self, snap) -> None:
        over = np.zeros(len(snap.world.q), dtype=bool)
        over[snap.alive_idx] = snap.n_users > 80
        self.snaps.append(
            {
                "t": snap.t_s,
                "q": snap.world.q.copy(),
                "alive": snap.world.alive.copy(),
                "over": over,
                "centers": np.array(snap.world.centers),
            }
        )

    def close(self) -> None:
        pass


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replay")
    scenario = scenarios.load("paper", OVERRIDES)
    cap = Capture()
    tlog = tmp / "run.tlog"
    run_scenario(scenario, 0, tmp, "cosim", observers=[cap], tlog=tlog, figures=False)
    rrd = tmp / "replay.rrd"
    stats = replay(tlog, rrd)
    return SimpleNamespace(
        tmp=tmp,
        tlog=tlog,
        rrd=rrd,
        stats=stats,
        data=read_rrd(rrd),
        snaps=cap.snaps,
        csv=read_metrics(tmp / "metrics.csv"),
    )


def test_replay_has_the_runs_sample_grid(replayed):
    assert replayed.stats["maps"] == 80 and replayed.stats["samples"] == 31
    t, _ = replayed.data["/world/maps"]["Points3D:positions"]
    np.testing.assert_allclose(t, replayed.csv["t_s"], atol=1e-9)
    assert "/world/msds" not in replayed.data  # a tlog carries no ground devices
    assert "/world/links/delivery" in replayed.data  # from the receivers' RXCOUNT reports


def test_rx_reports_in_the_tlog_count_every_delivered_beacon(tmp_path):
    """Beacons heard per RXCOUNT report sum to the medium's delivered count, link by link,
    and the replay's per-link delivery lies in [0, 1]."""
    from cosim.mavlink.tlog import TlogWriter
    from cosim.observe.replay import frames, replay_params
    from cosim.scenarios import load
    from cosim.sim.engine import CoSimulation

    writer = TlogWriter(tmp_path / "run.tlog")
    delivered_before_round = {}
    sim = CoSimulation(
        load("paper", ["duration_s=2.0"]).params,
        0,
        [lambda t, _link, b, _owner: writer.write(t, b)],
    )
    orig = sim._beacons

    def spy():  # the medium counts a copy when it is sent; the receiver when it arrives
        delivered_before_round[sim.env.now] = sim.medium.counters.delivered.copy()
        orig()

    sim._beacons = spy
    sim.run()
    writer.close()
    tl = telemetry_timeline(scan_file(tmp_path / "run.tlog"), 0.1)
    d = tl.delivery
    assert d is not None and d.reports == 2 * 80  # every MAP reports at 1 s and 2 s
    # heard(k, j) is what report k's receiver heard from MAP j since its previous report
    last = d.at[:, -1, None]  # each MAP's report at t = 2 s
    first = d.at[:, 10, None]  # ... and at t = 1 s
    senders = np.arange(80)[None, :]
    counts_2s = delivered_before_round[2_000_000].T  # [receiver, sender], rounds ≤ 1.9 s
    np.testing.assert_array_equal(d.heard(last, senders) + d.heard(first, senders), counts_2s)
    vals = np.concatenate([f.delivery for f in frames(tl, replay_params([])) if f.t_s >= 1.0])
    assert np.nanmin(vals) >= 0.0 and np.nanmax(vals) <= 1.0 and np.isfinite(vals).any()


def test_replayed_positions_equal_the_run(replayed):
    _, positions = replayed.data["/world/maps"]["Points3D:positions"]
    _, labels = replayed.data["/world/maps"]["Points3D:labels"]
    for snap, pos, lab in zip(replayed.snaps, positions, labels, strict=True):
        assert lab == [str(k) for k in range(80)]
        pos = np.array(pos)
        alive = snap["alive"]
        # LOCAL_POSITION_NED carries float32: exactly the run's positions, rounded
        np.testing.assert_array_equal(pos[alive, :2], snap["q"][alive].astype(np.float32))
        np.testing.assert_array_equal(pos[:, 2], 20.0)  # altitude from −z
        # failed MAPs stay where they were last heard: one 10 ms step before the failure
        np.testing.assert_allclose(pos[~alive, :2], snap["q"][~alive], atol=0.5)


def test_failed_maps_are_marked_after_their_telemetry_stops(replayed):
    t, classes = replayed.data["/world/maps"]["Points3D:class_ids"]
    for snap, tk, cls in zip(replayed.snaps, t, classes, strict=True):
        failed = np.array(cls) == MAP_FAILED
        if tk < T_FAIL + 0.05:  # detection takes up to one sample after the failure
            assert not failed.any()
        else:
            np.testing.assert_array_equal(failed, ~snap["alive"])
            assert failed.sum() == 16


def test_over_capacity_from_the_beacons_user_counts(replayed):
    t, classes = replayed.data["/world/maps"]["Points3D:class_ids"]
    for snap, tk, cls in list(zip(replayed.snaps, t, classes, strict=True))[1:]:
        if abs(tk - T_FAIL) < 0.05:
            continue  # the failed MAPs are not detected yet: their last beacon still counts
        over = np.array(cls) == MAP_OVER_CAPACITY
        np.testing.assert_array_equal(over, snap["over"] & snap["alive"])
    assert any(s["over"].any() for s in replayed.snaps)


def test_links_metrics_beacons_and_centres(replayed):
    t, strips = replayed.data["/world/links"]["LineStrips3D:strips"]
    _, positions = replayed.data["/world/maps"]["Points3D:positions"]
    _, classes = replayed.data["/world/maps"]["Points3D:class_ids"]
    for k in range(0, len(t), 5):
        pos = np.array(positions[k])[np.array(classes[k]) != MAP_FAILED, :2].astype(float)
        d = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
        assert len(strips[k]) == int(np.sum(np.triu(d < 24.0, 1)))
    csv = replayed.csv
    settled = (t < T_FAIL - 1e-9) | (t > T_FAIL + 0.15)
    for key in ("alive_maps", "components", "info_penetration", "fiedler"):
        _, v = replayed.data[f"/metrics/{key}"]["Scalars:scalars"]
        got = np.array([x[0] for x in v])
        np.testing.assert_allclose(
            got[settled], csv[key][settled], rtol=1e-3, atol=1e-6, err_msg=key
        )
    _, rate = replayed.data["/metrics/beacons_per_s"]["Scalars:scalars"]
    rate = np.array([x[0] for x in rate])
    np.testing.assert_allclose(rate[(t > 0.05) & (t < T_FAIL)], 800.0)  # 80 MAPs at 10 Hz
    np.testing.assert_allclose(rate[t > T_FAIL + 0.15], 640.0)
    _, centers = replayed.data["/world/centers"]["Points3D:positions"]
    for snap, c in zip(replayed.snaps, centers, strict=True):
        np.testing.assert_array_equal(np.array(c)[:, :2], snap["centers"].astype(np.float32))


def test_truncated_tlog_replays_what_is_whole(replayed, tmp_path):
    data = replayed.tlog.read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: len(data) // 2 + 7])  # mid-record, as a killed writer leaves it
    rec = scan_file(cut)
    assert 0 < len(rec.t_us) < len(scan_file(replayed.tlog).t_us)
    stats = replay(cut, tmp_path / "cut.rrd")
    assert 0 < stats["samples"] < 31


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    garbage = tmp_path / "garbage.tlog"
    garbage.write_bytes(b"this is not a tlog at all" * 10)
    with pytest.raises(ReplayError):
        replay(garbage, tmp_path / "x.rrd")
    for argv in (
        ["replay", str(garbage), "--rrd", str(tmp_path / "g.rrd")],
        ["replay", str(tmp_path / "missing.tlog"), "--rrd", str(tmp_path / "m.rrd")],
        ["replay", str(garbage)],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("cosim: error:") and err.count("\n") == 1
        assert "Traceback" not in err


def test_cli_replay_writes_a_verified_file(replayed, tmp_path):
    out = tmp_path / "cli.rrd"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "cosim",
            "replay",
            str(replayed.tlog),
            "--rrd",
            str(out),
            "--sample-period",
            "0.5",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert "80 MAPs, 7 samples" in res.stdout
    t, _ = read_rrd(out)["/world/maps"]["Points3D:positions"]
    np.testing.assert_allclose(t, np.arange(7) * 0.5)


# ---------------------------------------------------------------- the dense oracle


def dense_delivery(dbg: dict, maps: np.ndarray, grid_us: np.ndarray):
    """(at, heard, sent) as `LinkDelivery` computed them before it went sparse: dense R×n
    arrays and a loop per MAP. Kept as the oracle for the sparse one (small runs only)."""
    names = np.asarray(dbg["name"]).astype(bytes)
    is_rx = names == RX_NAME
    n = len(maps)
    owner, known = rows_of(maps, dbg["array_id"][is_rx])
    t_rx, data = dbg["t_us"][is_rx].astype(np.int64), np.asarray(dbg["data"])[is_rx]
    owner, t_rx, data = owner[known], t_rx[known], data[known]
    order = np.lexsort((t_rx, owner))
    owner, t_rx, data = owner[order], t_rx[order], data[order]
    uniq, report_of = np.unique(owner * KEY_SHIFT + t_rx, return_inverse=True)
    r_owner, r_time = uniq // KEY_SHIFT, uniq % KEY_SHIFT
    heard = np.zeros((len(uniq), n))
    snd, cnt = data[:, 0::2].astype(np.int64), data[:, 1::2]
    ok = cnt > 0
    rows = np.repeat(report_of, ok.sum(axis=1))
    cols, heard_known = rows_of(maps, snd[ok])
    np.add.at(heard, (rows[heard_known], cols[heard_known]), cnt[ok][heard_known])
    prev = np.where(np.r_[False, r_owner[1:] == r_owner[:-1]], np.r_[0, r_time[:-1]], 0)
    is_b = names == BEACON_NAME
    sender, b_known = rows_of(maps, dbg["array_id"][is_b])
    sender = np.where(b_known, sender, -1)
    t = dbg["t_us"][is_b].astype(np.int64)
    sent = np.zeros((len(uniq), n))
    for g in range(n):
        tg = np.sort(t[sender == g])
        sent[:, g] = np.searchsorted(tg, r_time, side="right") - np.searchsorted(
            tg, prev, side="right"
        )
    at = np.full((n, len(grid_us)), -1, dtype=np.int64)
    for g in np.unique(r_owner):
        mine = np.flatnonzero(r_owner == g)
        k = np.searchsorted(r_time[mine], grid_us, side="right") - 1
        at[g] = np.where(k >= 0, mine[np.maximum(k, 0)], -1)
    return at, heard, sent


def rows_of(maps: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(row in the sorted `maps`, whether it is there) of each MAP id."""
    ids = np.asarray(ids).astype(np.int64)
    rows = np.searchsorted(maps, ids).clip(0, len(maps) - 1)
    return rows, maps[rows] == ids


def dense_ratio(at, heard, sent, s: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """The dense `LinkDelivery.ratio` of before."""
    ki, kj = at[i, s], at[j, s]
    known = (ki >= 0) & (kj >= 0)
    ki, kj = np.maximum(ki, 0), np.maximum(kj, 0)
    got = heard[ki, j] + heard[kj, i]
    total = sent[ki, j] + sent[kj, i]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(known & (total > 0), got / total, np.nan)


def test_sparse_delivery_equals_the_dense_oracle(replayed):
    """On the recorded tlog (80 MAPs, 20 % failing at 1.5 s, so MAPs stop reporting):
    every (report, sender) count heard and sent, the latest report of every MAP at every
    sample, and the delivery of every pair of MAPs at every sample — pairs never heard,
    pairs without reports yet, failed ends included — equal the dense computation."""
    rec = scan_file(replayed.tlog)
    tl = telemetry_timeline(rec, 0.1)
    d = tl.delivery
    assert isinstance(d, LinkDelivery)
    dbg = message_fields(rec, rec.msgid(), DEBUG_ARRAY, ("name", "array_id", "data"))
    grid_us = np.rint(tl.times_s * 1e6).astype(np.int64)
    at, heard, sent = dense_delivery(dbg, tl.maps, grid_us)
    np.testing.assert_array_equal(d.at, at)
    assert d.reports == len(heard) == 3 * 80 - 2 * 16  # the failed miss the 2 s and 3 s ones
    k, j = np.arange(d.reports)[:, None], np.arange(len(tl.maps))[None, :]
    np.testing.assert_array_equal(d.heard(k, j), heard)
    np.testing.assert_array_equal(d.sent(k, j), sent)
    assert (heard == 0).any() and (heard > 0).any() and (sent == 0).any()
    i, j = (x.ravel() for x in np.meshgrid(np.arange(80), np.arange(80), indexing="ij"))
    want = [dense_ratio(at, heard, sent, s, i, j) for s in range(len(grid_us))]
    for s, w in enumerate(want):
        np.testing.assert_array_equal(d.ratio(s, i, j), w, err_msg=f"sample {s}")
    assert np.isnan(want).any() and np.isfinite(want).any() and (np.array(want) == 0).any()
