"""The rerun recording of a run: read back with RrdReader and checked against the run."""

from __future__ import annotations

import subprocess
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import rerun_cli

from cosim import scenarios
from cosim.app.runner import run_scenario
from cosim.core.params import Params
from cosim.observe.delivery import DeliveryWindow
from cosim.observe.events import event_text
from cosim.observe.frame import MAP_ALIVE, MAP_FAILED, MAP_OVER_CAPACITY, MSD_SERVED
from cosim.observe.observer import RerunObserver
from cosim.observe.output import read_metrics
from cosim.observe.recorder import ramp
from cosim.observe.views import served_mask
from cosim.swarm.matching import CoverageTracker, match
from tests.rrd_read import read_rrd

T_FAIL = 1.5
OVERRIDES = ["duration_s=3", f'failures=[{{t_s={T_FAIL}, fraction=0.2, kind="random"}}]']
RERUN = str(Path(rerun_cli.__file__).parent / "rerun")


class Capture:
    """Copies what the run looked like at every sample."""

    def __init__(self) -> None:
        self.snaps: list[dict] = []

    def on_sample(self, snap) -> None:
        self.snaps.append(
            {
                "t": snap.t_s,
                "q": snap.world.q.copy(),
                "alive": snap.world.alive.copy(),
                "n_users": snap.n_users.copy(),
                "alive_idx": snap.alive_idx.copy(),
            }
        )

    def close(self) -> None:
        pass


def _record(tmp: Path, mode: str):
    scenario = scenarios.load("paper", OVERRIDES)
    cap = Capture()
    rrd = tmp / "run.rrd"
    obs = RerunObserver(rrd, scenario.params, cosim=mode == "cosim", title="test")
    summary = run_scenario(scenario, 0, tmp, mode, observers=[obs, cap], figures=False)
    return SimpleNamespace(
        params=scenario.params,
        rrd=rrd,
        data=read_rrd(rrd),
        csv=read_metrics(tmp / "metrics.csv"),
        snaps=cap.snaps,
        summary=summary,
    )


@pytest.fixture(scope="module")
def cosim_run(tmp_path_factory):
    return _record(tmp_path_factory.mktemp("rec_cosim"), "cosim")


@pytest.fixture(scope="module")
def kernel_run(tmp_path_factory):
    return _record(tmp_path_factory.mktemp("rec_kernel"), "kernel")


def _temporal(run, entity: str, component: str) -> tuple[np.ndarray, list]:
    return run.data[entity][component]


def test_entity_paths_and_blueprint(cosim_run):
    expected = {
        "/world/msds",
        "/world/maps",
        "/world/links",
        "/world/links/delivery",
        "/world/centers",
        "/metrics/coverage",
        "/metrics/info_penetration",
        "/metrics/fiedler",
        "/metrics/alive_maps",
        "/metrics/radio_pdr",
        "/metrics/components",
        "/events",
    }
    assert expected <= set(cosim_run.data)
    import rerun as rr

    reader = rr.chunk.RrdReader(str(cosim_run.rrd))
    assert len(reader.recordings()) == 1
    assert len(reader.blueprints()) == 1
    assert [c.name for c in reader.store().schema().index_columns()] == ["sim_time"]


def test_one_row_per_sample_on_sim_time(cosim_run):
    n = len(cosim_run.csv["t_s"])
    assert n == 31  # 3 s at 0.1 s, both ends
    columns = [
        ("/world/maps", "Points3D:positions"),
        ("/world/msds", "Points3D:positions"),
        ("/world/links", "LineStrips3D:strips"),
        ("/metrics/coverage", "Scalars:scalars"),
        ("/world/centers", "Points3D:positions"),
        ("/world/links/delivery", "LineStrips3D:colors"),
    ]
    for entity, comp in columns:
        t, _ = _temporal(cosim_run, entity, comp)
        np.testing.assert_allclose(t, cosim_run.csv["t_s"], atol=1e-9)


def test_metric_series_equal_metrics_csv(cosim_run):
    csv = cosim_run.csv
    for key, column in [
        ("coverage", "coverage"),
        ("info_penetration", "info_penetration"),
        ("fiedler", "fiedler"),
        ("alive_maps", "alive_maps"),
        ("components", "components"),
        ("radio_pdr", "pdr"),
    ]:
        _, values = _temporal(cosim_run, f"/metrics/{key}", "Scalars:scalars")
        got = np.array([v[0] for v in values])
        np.testing.assert_array_equal(got, csv[column], err_msg=key)
    assert len(set(csv["coverage"].tolist())) > 3  # the series does change


def test_failed_maps_carry_failed_class_at_their_last_place(cosim_run):
    failure = next(e for e in cosim_run.summary["events"] if e["kind"] == "failure")
    victims = np.array(failure["maps"])
    assert failure["t_s"] == pytest.approx(T_FAIL) and len(victims) == 16
    t, classes = _temporal(cosim_run, "/world/maps", "Points3D:class_ids")
    _, positions = _temporal(cosim_run, "/world/maps", "Points3D:positions")
    at_fail = np.flatnonzero(t >= T_FAIL - 1e-9)[0]
    for k, cls in enumerate(classes):
        cls = np.array(cls)
        assert len(cls) == 80
        if t[k] < T_FAIL - 1e-9:
            assert not np.any(cls == MAP_FAILED)
        else:
            assert set(np.flatnonzero(cls == MAP_FAILED)) == set(victims)
            np.testing.assert_allclose(
                np.array(positions[k])[victims], np.array(positions[at_fail])[victims]
            )
    assert np.all(np.array(positions[-1])[:, 2] == cosim_run.params.h)


def test_alive_map_classes_follow_capacity(cosim_run):
    _, classes = _temporal(cosim_run, "/world/maps", "Points3D:class_ids")
    n_max = cosim_run.params.n_max
    seen_over = False
    for snap, cls in zip(cosim_run.snaps, classes, strict=True):
        cls = np.array(cls)[snap["alive_idx"]]
        want = np.where(snap["n_users"] > n_max, MAP_OVER_CAPACITY, MAP_ALIVE)
        np.testing.assert_array_equal(cls, want)
        seen_over |= bool(np.any(want == MAP_OVER_CAPACITY))
    assert seen_over


def test_msd_classes_count_the_served(cosim_run):
    _, classes = _temporal(cosim_run, "/world/msds", "Points3D:class_ids")
    _, positions = _temporal(cosim_run, "/world/msds", "Points3D:positions")
    served = [int(np.sum(np.array(c) == MSD_SERVED)) for c in classes]
    np.testing.assert_array_equal(served, cosim_run.csv["served_msds"])
    assert all(len(p) == 2000 and np.all(np.array(p)[:, 2] == 0) for p in positions[::10])


def test_links_are_the_pairs_in_range(cosim_run):
    t, strips = _temporal(cosim_run, "/world/links", "LineStrips3D:strips")
    _, delivery = _temporal(cosim_run, "/world/links/delivery", "LineStrips3D:strips")
    r = cosim_run.params.r
    for k in range(0, len(t), 6):
        snap = cosim_run.snaps[k]
        q = snap["q"][snap["alive"]]
        d = np.hypot(*(q[:, None, :] - q[None, :, :]).transpose(2, 0, 1))
        n_pairs = int(np.sum(np.triu(d < r, 1)))
        assert len(strips[k]) == n_pairs > 0
        assert delivery[k] == strips[k]
        seg = np.array(strips[k])
        np.testing.assert_allclose(
            np.hypot(*(seg[:, 0, :2] - seg[:, 1, :2]).T).max(), r, atol=r * 0.1
        )


def test_events_log_failure_and_graph_changes(cosim_run):
    t, text = _temporal(cosim_run, "/events", "TextLog:text")
    lines = [v[0] for v in text]
    fail = [k for k, s in enumerate(lines) if s.startswith("failure: 16 MAP(s)")]
    assert len(fail) == 1 and t[fail[0]] == pytest.approx(T_FAIL)
    comps = cosim_run.csv["components"]
    changes = int(np.count_nonzero(np.diff(comps)))
    graph = [s for s in lines if s.startswith(("partition:", "merge:"))]
    assert len(graph) == changes


def test_rrd_verify_passes(cosim_run):
    res = subprocess.run(
        [RERUN, "rrd", "verify", str(cosim_run.rrd)], capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stderr


def test_kernel_mode_has_no_radio(kernel_run):
    assert "/world/links/delivery" not in kernel_run.data
    assert "/metrics/radio_pdr" not in kernel_run.data
    _, values = _temporal(kernel_run, "/metrics/coverage", "Scalars:scalars")
    np.testing.assert_array_equal([v[0] for v in values], kernel_run.csv["coverage"])


# ---------------------------------------------------------------- small pieces


def test_served_mask_equals_the_assignment():
    prm = Params(M=600, L=12, n_max=30)
    rng = np.random.default_rng(3)
    y = rng.normal(0, 20, (600, 2))
    q = rng.normal(0, 20, (12, 2))
    assignment, n_users, served = match(y, q, prm)
    assert np.any(n_users > prm.n_max)  # the capacity rule is exercised
    snap = SimpleNamespace(
        world=SimpleNamespace(y=y, q=q), alive_idx=np.arange(12), n_users=n_users
    )
    mask = served_mask(snap, prm)
    np.testing.assert_array_equal(mask, assignment >= 0)
    assert mask.sum() == served
    tracker = CoverageTracker(prm)  # the runs' snapshots hand over the tracker's answers
    tracker.update(y, q)
    snap.aspirations = lambda: tracker.nearest
    np.testing.assert_array_equal(served_mask(snap, prm), mask)


@pytest.mark.parametrize("seed", range(4))
def test_served_mask_keeps_the_nearest_with_ties_as_the_assignment(seed):
    """Positions on a coarse grid (many equal distances) and small N_max: the capped
    MAPs keep their N_max nearest, ties to the lower MSD index, as the matching does."""
    prm = Params(M=900, L=15, n_max=8 + seed)
    rng = np.random.default_rng(seed)
    y = np.round(rng.normal(0, 12, (900, 2)))
    q = np.round(rng.normal(0, 12, (15, 2)))
    assignment, n_users, _ = match(y, q, prm)
    assert np.count_nonzero(n_users > prm.n_max) >= 3
    snap = SimpleNamespace(
        world=SimpleNamespace(y=y, q=q), alive_idx=np.arange(15), n_users=n_users
    )
    np.testing.assert_array_equal(served_mask(snap, prm), assignment >= 0)


def test_delivery_window_counts_both_directions_over_the_window():
    w = DeliveryWindow(3, samples=2)
    sent, got = np.zeros((3, 3), int), np.zeros((3, 3), int)
    i, j = np.array([0, 1]), np.array([1, 2])
    assert np.all(np.isnan(w.ratio(w.sparse(sent, got), i, j)))
    sent[0, 1], sent[1, 0], got[0, 1] = 2, 2, 3
    np.testing.assert_allclose(w.ratio(w.sparse(sent, got), i, j), [0.75, np.nan])
    w.ratio(w.sparse(sent, got), i, j)
    sent[1, 2], got[1, 2] = 4, 1  # the 0–1 counts are now older than the window
    np.testing.assert_allclose(w.ratio(w.sparse(sent, got), i, j), [np.nan, 0.25])


def test_ramp_and_event_text():
    c = ramp(np.array([0.0, 0.5, 1.0]), ((0.0, (0, 0, 0)), (1.0, (200, 100, 0))))
    np.testing.assert_array_equal(c, [[0, 0, 0, 255], [100, 50, 0, 255], [200, 100, 0, 255]])
    level, text = event_text(
        {"t_s": 1.0, "kind": "refused", "reason": "bad frame", "vehicles": [1, 2]}
    )
    assert level == "ERROR" and text == "2 setpoint(s) refused: bad frame"
    level, text = event_text(
        {"t_s": 10.0, "kind": "jamming_start", "center_m": (5.0, -3.0), "radius_m": 30.0}
    )
    assert level == "WARN" and "(5, -3)" in text and "30 m" in text
    level, text = event_text({"t_s": 3.0, "kind": "geofence_breach", "maps": [4], "by": "mission",
                              "action": "return", "north_m": 20.1, "east_m": -3.0})  # fmt: skip
    assert level == "WARN" and text == (
        "geofence breach: MAP 4 at (20.1, -3) m, flown by its mission: return"
    )
    assert event_text({"kind": "takeover", "maps": [2], "by": "mission"})[1] == (
        "takeover: MAP 2 flown by its mission"
    )


def test_events_wait_for_their_time_and_refusals_are_summed(tmp_path):
    obs = RerunObserver(tmp_path / "ev.rrd", Params(L=4, M=10), title="t")
    jam = (
        {"t_s": 0.2, "kind": "jamming_start", "center_m": (0.0, 0.0), "radius_m": 30.0},
        {"t_s": 0.4, "kind": "jamming_end", "center_m": (0.0, 0.0)},
    )
    refused = tuple(
        {"t_s": 0.1, "kind": "refused", "reason": "force setpoint (type_mask 512)", "vehicles": [v]}
        for v in (1, 2, 2)
    )

    def snap(t, events, comps):
        return SimpleNamespace(
            t_s=t, events=events, sample=SimpleNamespace(components=comps, alive_maps=4)
        )

    log = [
        obs.events.lines(snap(0.0, jam, 1)),
        obs.events.lines(snap(0.1, jam + refused, 1)),
        obs.events.lines(snap(0.2, jam + refused, 2)),
        obs.events.lines(snap(0.3, jam + refused, 1)),
        obs.events.lines(snap(0.4, jam + refused, 1)),
    ]
    texts = [[e[2] for e in step] for step in log]
    assert texts[0] == ["start: t"]  # the jamming at 0.2 s is not announced at 0
    assert texts[1] == ["3 setpoint(s) refused by 2 vehicle(s): force setpoint (type_mask 512)"]
    assert texts[2][0].startswith("jamming starts") and texts[2][1].startswith("partition:")
    assert texts[3] == ["merge: MAP graph now 1 component(s) (was 2)"]
    assert texts[4] == ["jamming ends: disk at (0, 0) m"]
    obs.close()


def test_recording_thread_writes_what_the_inline_recorder_writes(tmp_path):
    """Big swarms build their frames on a recording thread: the recording read back is
    the inline one's, value for value (a 600-MSD subset of 1 500 drawn, capped MAPs)."""
    scenario = scenarios.load("paper", [*OVERRIDES, "M=1500", "n_max=10"])
    data = {}
    for threaded in (False, True):
        rrd = tmp_path / f"{threaded}.rrd"
        obs = RerunObserver(rrd, scenario.params, title="t", threaded=threaded, msd_display_max=600)
        assert (obs._pool is not None) == threaded
        run_scenario(scenario, 0, tmp_path / str(threaded), "cosim", observers=[obs],
                     figures=False)  # fmt: skip
        data[threaded] = read_rrd(rrd)
    inline, thread = data[False], data[True]
    assert inline.keys() == thread.keys() and "/world/msds" in inline
    for entity, components in inline.items():
        if entity.startswith("/__"):
            continue  # the recording's own properties (its start time)
        assert components.keys() == thread[entity].keys(), entity
        for name, (t, rows) in components.items():
            t2, rows2 = thread[entity][name]
            np.testing.assert_array_equal(t, t2)
            assert len(rows) == len(rows2), (entity, name)
            for a, b in zip(rows, rows2, strict=True):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=entity)
    _, shown = inline["/world/msds"]["Points3D:positions"]
    assert all(len(rows) == 500 for rows in shown)  # every 3rd of 1 500


def test_recording_period_keeps_one_sample_per_period_and_msds_less_often(tmp_path, cosim_run):
    """--rrd-period-s 0.5 on a 3 s run: the MAPs, links and metrics at 0, 0.5, …, 3 s
    (7 of the 31 samples), the MSDs every 10 periods (at 0 s only), every event line of
    the full recording still there at its own time, the file smaller and valid."""
    scenario = scenarios.load("paper", OVERRIDES)
    rrd = tmp_path / "slow.rrd"
    obs = RerunObserver(rrd, scenario.params, title="test", period_s=0.5)
    run_scenario(scenario, 0, tmp_path, "cosim", observers=[obs], figures=False)
    data = read_rrd(rrd)
    expected = np.arange(0.0, 3.01, 0.5)
    for entity, comp in [("/world/maps", "Points3D:positions"),
                         ("/world/links", "LineStrips3D:strips"),
                         ("/metrics/coverage", "Scalars:scalars")]:  # fmt: skip
        np.testing.assert_allclose(data[entity][comp][0], expected, atol=1e-9)
    np.testing.assert_allclose(data["/world/msds"]["Points3D:positions"][0], [0.0], atol=1e-9)
    full_t, full_text = _temporal(cosim_run, "/events", "TextLog:text")
    t, text = data["/events"]["TextLog:text"]
    lines = sorted(zip(t.tolist(), [v[0] for v in text], strict=True))
    assert lines == sorted(zip(full_t.tolist(), [v[0] for v in full_text], strict=True))
    assert rrd.stat().st_size < 0.5 * cosim_run.rrd.stat().st_size
    res = subprocess.run([RERUN, "rrd", "verify", str(rrd)], capture_output=True, text=True,
                         timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stderr


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "fast", ""])
def test_bad_recording_period_is_one_line_and_exit_2(tmp_path, capsys, value):
    """`--rrd-period-s` ≤ 0 or not a number: `cosim: error: --rrd-period-s …`, exit 2,
    nothing run (on cosim run and on cosim serve)."""
    from cosim.app.cli import main

    for argv in (["run", "paper", "--out", str(tmp_path / "r"), "--rrd", str(tmp_path / "a.rrd")],
                 ["serve", "paper", "--out", str(tmp_path / "s"), "--gcs", "none",
                  "--vehicle-base-port", "1", "--duration-s", "1"]):  # fmt: skip
        assert main([*argv, f"--rrd-period-s={value}"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("cosim: error: --rrd-period-s "), err
    assert not (tmp_path / "r").exists() and not (tmp_path / "s").exists()
