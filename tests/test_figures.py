"""Run figures: metrics.png and snapshots.png after every run, `cosim plot DIR` redraws them."""

from __future__ import annotations

import time

import numpy as np
import pytest
from matplotlib.image import imread

from cosim import scenarios
from cosim.app.cli import main
from cosim.observe.figures import SNAPSHOTS, metrics_plot, render, snapshot_times, snapshots_plot
from cosim.observe.output import read_metrics

T_FAIL = 1.5
OVERRIDES = ["duration_s=3", f'failures=[{{t_s={T_FAIL}, fraction=0.2, kind="random"}}]']


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig") / "run"
    argv = ["run", "paper", "--mode", "kernel", "--out", str(out), "--quiet"]
    for o in OVERRIDES:
        argv += ["--set", o]
    assert main(argv) == 0
    return out


def _is_real_picture(path, min_px: int) -> np.ndarray:
    img = imread(path)
    assert img.ndim == 3 and min(img.shape[:2]) >= min_px
    rgb = img[..., :3].reshape(-1, 3)
    assert rgb.std() > 0.05  # not a blank canvas
    packed = (rgb * 255).astype(np.uint32) @ np.array([1 << 16, 1 << 8, 1], dtype=np.uint32)
    assert len(np.unique(packed)) > 50
    return rgb


def test_every_run_gets_both_figures(run_dir):
    for name in ("metrics.png", "snapshots.png", SNAPSHOTS, "metrics.csv", "summary.json"):
        assert (run_dir / name).is_file(), name
    _is_real_picture(run_dir / "metrics.png", 600)
    rgb = _is_real_picture(run_dir / "snapshots.png", 700)
    red = (rgb[:, 0] > 0.8) & (rgb[:, 1] < 0.45) & (rgb[:, 2] < 0.4)  # unserved MSDs / marks
    green = (rgb[:, 1] > 0.5) & (rgb[:, 0] < 0.3) & (rgb[:, 2] < 0.45)  # alive MAPs
    assert red.sum() > 50 and green.sum() > 500


def test_snapshots_are_taken_around_the_failure(run_dir):
    d = np.load(run_dir / SNAPSHOTS)
    np.testing.assert_allclose(d["t_s"], [0.0, 0.8, 1.4, 1.5, 2.3, 3.0])
    alive = d["alive"].sum(axis=1)
    np.testing.assert_array_equal(alive, [80, 80, 80, 64, 64, 64])
    assert d["y"].shape == (6, 2000, 2) and d["served"].shape == (6, 2000)
    assert np.all(np.diff(d["link_offsets"]) > 0)


def test_snapshot_times_of_the_paper_failure_scenario():
    prm = scenarios.load("paper-failure-20").params
    assert snapshot_times(prm) == [0.0, 5.0, 9.9, 10.0, 17.5, 25.0]
    assert snapshot_times(scenarios.load("paper").params) == [0.0, 5.0, 10.0, 15.0, 20.0, 25.0]


def test_cosim_plot_redraws_them(run_dir, capsys):
    for name in ("metrics.png", "snapshots.png"):
        (run_dir / name).unlink()
    t0 = time.perf_counter()
    assert main(["plot", str(run_dir)]) == 0
    assert time.perf_counter() - t0 < 10.0  # the budget is ~1.5 s; slack for a busy machine
    assert "metrics.png" in capsys.readouterr().out
    _is_real_picture(run_dir / "metrics.png", 600)
    _is_real_picture(run_dir / "snapshots.png", 700)


def test_plot_of_a_directory_without_a_run_is_one_line(tmp_path, capsys):
    assert main(["plot", str(tmp_path)]) == 2
    assert main(["plot", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 2 and "Traceback" not in err


def test_metrics_png_without_snapshots(run_dir, tmp_path):
    (tmp_path / "metrics.csv").write_bytes((run_dir / "metrics.csv").read_bytes())
    assert [p.name for p in render(tmp_path)] == ["metrics.png"]


def test_link_pairs_dense_path_equals_the_pair_list():
    from cosim.core.params import Params
    from cosim.observe.views import link_pairs
    from cosim.swarm.grid import neighbor_pairs
    from cosim.swarm.law import pair_strength

    prm = Params()
    rng = np.random.default_rng(2)
    q = rng.uniform(0, 90, (60, 2))
    alive = rng.random(60) < 0.8
    i, j, a = link_pairs(q, alive, prm)
    idx = np.flatnonzero(alive)
    pi, pj = neighbor_pairs(q[idx], prm.r)
    keep = pi < pj
    pi, pj = idx[pi[keep]], idx[pj[keep]]
    d = q[pj] - q[pi]
    pa = pair_strength(np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]), prm)
    np.testing.assert_array_equal(i, pi[pa > 0])
    np.testing.assert_array_equal(j, pj[pa > 0])
    np.testing.assert_array_equal(a, pa[pa > 0])
    assert len(i) > 20


def _lines(fig) -> dict:
    return {line.get_label(): line for ax in fig.axes for line in ax.get_lines()}


def test_metrics_figure_plots_the_csv_columns_and_marks_the_failure(run_dir):
    """Each curve of metrics.png is its metrics.csv column against t, exactly; the
    failure is a vertical line at its time on every panel."""
    m = read_metrics(run_dir / "metrics.csv")
    fig = metrics_plot(run_dir)
    lines = _lines(fig)
    series = {"coverage": "coverage", "information penetration": "info_penetration",
              "Fiedler value λ2": "fiedler", "alive MAPs": "alive_maps",
              "components": "components"}  # fmt: skip
    for label, column in series.items():
        np.testing.assert_array_equal(lines[label].get_xdata(), m["t_s"], err_msg=label)
        np.testing.assert_array_equal(lines[label].get_ydata(), m[column], err_msg=label)
    assert m["alive_maps"][-1] == 64 and m["coverage"].std() > 0  # the columns differ
    for ax in fig.axes[:3]:
        marks = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
        assert [tuple(ln.get_xdata()) for ln in marks] == [(T_FAIL, T_FAIL)]


def _points(ax, gid: str) -> np.ndarray:
    for artist in [*ax.get_lines(), *ax.collections]:
        if artist.get_gid() == gid:
            if hasattr(artist, "get_offsets"):
                return np.asarray(artist.get_offsets(), dtype=float).reshape(-1, 2)
            return np.column_stack([artist.get_xdata(), artist.get_ydata()]).astype(float)
    raise AssertionError(f"no artist {gid!r}")


def test_snapshots_figure_draws_what_the_snapshots_hold(run_dir, ref):
    """Each panel draws the saved MSDs (served / unserved as the SPEC's nearest rule with
    capacity says, recomputed here), the MAPs by state and the links between alive MAPs
    with a_ij > 0."""
    d = np.load(run_dir / SNAPSHOTS)
    prm = scenarios.load("paper", OVERRIDES).params
    fig = snapshots_plot(run_dir)
    panels = [ax for ax in fig.axes if ax.get_visible()][: len(d["t_s"])]
    for k, ax in enumerate(panels):
        y, q, alive = d["y"][k].astype(float), d["q"][k].astype(float), d["alive"][k]
        asp = np.full(len(y), -1)
        idx = np.flatnonzero(alive)
        asp_alive, n_users, served_count = ref.match_nearest(y, q[idx], prm)
        asp[asp_alive >= 0] = idx[asp_alive[asp_alive >= 0]]
        served = d["served"][k]
        assert served.sum() == served_count  # Σ min(N_u, N_max)
        assert np.all(asp[served] >= 0)  # only MSDs in range of an alive MAP
        np.testing.assert_array_equal(_points(ax, "served"), y[served].astype(np.float32))
        np.testing.assert_array_equal(_points(ax, "unserved"), y[~served].astype(np.float32))
        over = np.zeros(len(q), dtype=bool)
        over[idx] = n_users > prm.n_max
        np.testing.assert_array_equal(_points(ax, "map"), q[alive & ~over].astype(np.float32))
        np.testing.assert_array_equal(_points(ax, "failed map"), q[~alive].astype(np.float32))
        segs = next(c for c in ax.collections if c.get_gid() == "links").get_segments()
        pairs = {tuple(sorted((tuple(a), tuple(b)))) for a, b in (np.round(s, 3) for s in segs)}
        want = {
            tuple(sorted((tuple(np.round(q[i], 3)), tuple(np.round(q[j], 3)))))
            for i in idx for j in idx
            if i < j and ref.link(float(np.hypot(*(q[i] - q[j]))), prm) > 0
        }  # fmt: skip
        assert pairs == want
