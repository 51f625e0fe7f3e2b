"""The rerun view of the MAPs' own centres (issue 21): each MAP's held centres as faint
crosses beside the true ones, the centre series, the ground outage event, and the tlog
replay of a consensus run (no CENTERS frames) and of a ground outage."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cosim import scenarios
from cosim.app.runner import run_scenario
from cosim.observe import palette
from cosim.observe.blueprint import _plots
from cosim.observe.events import event_text
from cosim.observe.observer import RerunObserver
from cosim.observe.output import read_metrics
from cosim.observe.replay import replay
from cosim.observe.views import held_centers
from tests.rrd_read import read_rrd

SMALL = ["L=12", "M=300", "duration_s=1.5"]
HELD = "/world/centers/held"
T_OUT = 0.8


class Capture:
    """The centres every MAP held, the truth and who was alive, at every sample."""

    def __init__(self) -> None:
        self.snaps: list[SimpleNamespace] = []

    def on_sample(self, snap) -> None:
        self.snaps.append(
            SimpleNamespace(
                t=snap.t_s,
                held=snap.centers_held(),
                truth=np.array(snap.world.centers),
                alive=snap.world.alive.copy(),
            )
        )

    def close(self) -> None:
        pass


def _run(tmp: Path, name: str, mode: str, overrides: list[str], tlog: bool = False):
    """A small run with the rerun observer and a capture (and a tlog, in cosim)."""
    scenario = scenarios.load(name, SMALL + overrides)
    cap, rrd = Capture(), tmp / "run.rrd"
    obs = RerunObserver(rrd, scenario.params, cosim=mode == "cosim", title=name)
    log = tmp / "run.tlog" if tlog else None
    summary = run_scenario(scenario, 0, tmp, mode, observers=[obs, cap], tlog=log, figures=False)
    return SimpleNamespace(
        params=scenario.params,
        data=read_rrd(rrd),
        csv=read_metrics(tmp / "metrics.csv"),
        snaps=cap.snaps,
        summary=summary,
        tlog=log,
        tmp=tmp,
    )


@pytest.fixture(scope="module")
def consensus(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("cons"), "paper-consensus", "cosim", [], tlog=True)


@pytest.fixture(scope="module")
def outage(tmp_path_factory):
    over = [f"ground_outage={T_OUT}"]
    return _run(tmp_path_factory.mktemp("out"), "paper-ground-outage", "cosim", over, tlog=True)


def _crosses(run) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """(times, per sample: cross centres n×2, class ids, MAP ids) of the held entity."""
    t, strips = run.data[HELD]["LineStrips3D:strips"]
    _, classes = run.data[HELD]["LineStrips3D:class_ids"]
    _, maps = run.data[HELD]["map"]
    mids, labels, owners = [], [], []
    for s, c, m in zip(strips, classes, maps, strict=True):
        seg = np.array(s, dtype=float).reshape(-1, 2, 2, 3)  # (n, 2 strokes, 2 ends, xyz)
        mid = seg.mean(axis=2)  # both strokes of a cross share its centre
        np.testing.assert_allclose(mid[:, 0], mid[:, 1], atol=1e-4)
        mids.append(mid[:, 0, :2])
        labels.append(np.array(c)[::2])
        owners.append(np.array(m)[::2])
    return t, mids, labels, owners


def _assert_crosses_are_the_held_centres(run) -> None:
    """One row per sample, L·k crosses (nobody fails) at the centres each MAP held."""
    t, mids, labels, owners = _crosses(run)
    np.testing.assert_allclose(t, run.csv["t_s"], atol=1e-9)
    prm = run.params
    assert len(run.snaps) == len(t)
    for snap, mid, lab, own in zip(run.snaps, mids, labels, owners, strict=True):
        n = int(snap.alive.sum()) * prm.k
        assert len(mid) == n == prm.L * prm.k  # nobody fails: L·k crosses
        np.testing.assert_array_equal(lab, np.tile(np.arange(prm.k), prm.L))
        np.testing.assert_array_equal(own, np.repeat(np.arange(prm.L), prm.k))
        np.testing.assert_allclose(mid, snap.held[own, lab], atol=1e-4)  # float32 in the file
    last = mids[-1].reshape(prm.L, prm.k, 2)
    assert np.abs(last - last.mean(axis=0)).max() > 1.0  # the MAPs hold different centres


def test_consensus_run_logs_every_maps_centres_as_crosses(consensus):
    _assert_crosses_are_the_held_centres(consensus)


def test_consensus_kernel_run_logs_them_too(tmp_path):
    _assert_crosses_are_the_held_centres(_run(tmp_path, "paper-consensus", "kernel", []))


def test_held_crosses_are_the_true_centres_magenta_faint(consensus):
    _, colors = consensus.data[HELD]["LineStrips3D:colors"]
    rgba = int(np.ravel(colors[0])[0])
    r, g, b, a = (rgba >> 24) & 255, (rgba >> 16) & 255, (rgba >> 8) & 255, rgba & 255
    assert (r, g, b) == palette.CENTER and a < 128
    _, true_pos = consensus.data["/world/centers"]["Points3D:positions"]
    assert len(true_pos[-1]) == consensus.params.k  # the true centres are still drawn


def test_centre_series_recorded_and_plotted(consensus):
    for key in ("center_error_m", "center_disagreement_m", "consensus_bytes_per_s"):
        _, values = consensus.data[f"/metrics/{key}"]["Scalars:scalars"]
        np.testing.assert_allclose([v[0] for v in values], consensus.csv[key], err_msg=key)
    assert consensus.csv["consensus_bytes_per_s"].max() > 0
    views, _ = _plots(("coverage", "center_error_m", "center_disagreement_m"))
    assert len(views) == 2  # the centre series share one plot


def test_ground_outage_is_worded_and_crosses_start_there(outage):
    level, text = event_text({"t_s": 1.0, "kind": "ground_outage"})
    assert level == "WARN" and text.startswith("ground station lost")
    t, lines = outage.data["/events"]["TextLog:text"]
    at = [tt for tt, line in zip(t, lines, strict=True) if "ground station lost" in line[0]]
    assert at == [pytest.approx(T_OUT)]
    t, mids, _, _ = _crosses(outage)
    counts = np.array([len(m) for m in mids])
    assert not counts[t < T_OUT - 1e-9].any()  # the MAPs held the ground's (true) centres
    assert (counts[t >= T_OUT - 1e-9] == outage.params.L * outage.params.k).all()
    last = outage.snaps[-1]
    np.testing.assert_allclose(mids[-1], last.held.reshape(-1, 2), atol=1e-4)
    assert np.abs(mids[-1] - np.tile(last.truth, (outage.params.L, 1))).max() > 1e-3


def test_replay_of_a_consensus_tlog_shows_no_centres_and_says_why(consensus):
    rrd = consensus.tmp / "replay.rrd"
    stats = replay(consensus.tlog, rrd)
    assert stats["maps"] == consensus.params.L and stats["samples"] == len(consensus.csv["t_s"])
    data = read_rrd(rrd)
    _, centres = data["/world/centers"]["Points3D:positions"]
    assert all(len(c) == 0 for c in centres)
    _, lines = data["/events"]["TextLog:text"]
    assert any("no CENTERS frames" in line[0] for line in lines)
    assert HELD not in data
    assert len(data["/world/maps"]["Points3D:positions"][1][-1]) == consensus.params.L


def test_replay_of_a_ground_outage_marks_the_silent_ground_station(outage):
    rrd = outage.tmp / "replay.rrd"
    replay(outage.tlog, rrd)
    data = read_rrd(rrd)
    t, lines = data["/events"]["TextLog:text"]
    silent = [tt for tt, line in zip(t, lines, strict=True) if "ground station silent" in line[0]]
    assert len(silent) == 1 and T_OUT < silent[0] < T_OUT + 1.0
    _, centres = data["/world/centers"]["Points3D:positions"]
    assert len(centres[-1]) == outage.params.k  # the last centres stay shown


def test_plain_ground_run_records_no_held_centres(tmp_path):
    run = _run(tmp_path, "paper", "kernel", ["duration_s=0.5"])
    assert HELD not in run.data
    assert "/metrics/center_error_m" not in run.data  # flat zeros are not plotted


def test_held_centers_drops_dead_maps_and_nan_rows_and_the_truth():
    truth = np.array([[0.0, 0.0], [10.0, 0.0]])
    held = np.broadcast_to(truth, (4, 2, 2)).copy()
    alive = np.array([True, True, False, True])
    xy, label, maps = held_centers(held + 1e-5, alive, truth)
    assert len(xy) == 0  # all the ground's centres, to float32 rounding
    held[0] += 3.0
    held[3] = np.nan
    xy, label, maps = held_centers(held, alive, truth)
    np.testing.assert_array_equal(maps, [0, 0, 1, 1])
    np.testing.assert_array_equal(label, [0, 1, 0, 1])
    np.testing.assert_allclose(xy, [[3, 3], [13, 3], [0, 0], [10, 0]])
