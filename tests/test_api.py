"""The Python library (`import cosim`) against the CLI it sits under: same runs, same
files, byte for byte; overrides validated as the CLI's; sweeps, replay, a served swarm."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from pymavlink import mavutil

import cosim
from cosim.testing import free_base_ports
from tests.cli_process import ENV, ROOT
from tests.cli_process import cosim as cosim_cli

MACHINE_FIELDS = ("wall_time_s", "total_wall_time_s", "load_s", "steps_per_s", "realtime_factor",
                  "started_at", "ended_at", "pid", "host", "peak_rss_bytes", "estimate", "tlog",
                  "rrd", "threads")  # fmt: skip
SMALL = {"duration_s": 1.0, "L": 10, "M": 200}


def _summary(path: Path) -> dict:
    summary = json.loads(path.read_text())
    return {k: v for k, v in summary.items() if k not in MACHINE_FIELDS}


def test_the_issue_example_equals_the_cli(tmp_path):
    """`cosim.run(cosim.scenario("paper", duration_s=5.0), seed=3).metrics` is the CLI's
    metrics.csv of `cosim run paper --set duration_s=5.0 --seed 3`, and with `out` and
    `tlog` the API writes the same files byte for byte."""
    cli_dir = tmp_path / "cli"
    proc = cosim_cli("run", "paper", "--set", "duration_s=5.0", "--seed", "3", "--out",
                     str(cli_dir), "--tlog", str(cli_dir / "run.tlog"), "--no-figures")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    run = cosim.run(cosim.scenario("paper", duration_s=5.0), seed=3)
    assert run.out is None
    pd.testing.assert_frame_equal(run.metrics, pd.read_csv(cli_dir / "metrics.csv"))
    assert len(run.metrics) == 51 and run.metrics.columns[0] == "t_s"
    api_dir = tmp_path / "api"
    again = cosim.run(cosim.scenario("paper", duration_s=5.0), seed=3, out=api_dir,
                      tlog=api_dir / "run.tlog")  # fmt: skip
    for name in ("metrics.csv", "run.tlog"):
        assert (api_dir / name).read_bytes() == (cli_dir / name).read_bytes(), name
    assert _summary(api_dir / "summary.json") == _summary(cli_dir / "summary.json")
    assert again.summary["final"] == run.final
    assert again.final["coverage"] == run.metrics["coverage"].iloc[-1]


@pytest.mark.parametrize("mode", ["kernel", "cosim"])
def test_metrics_kept_as_columns_equal_the_csv(tmp_path, mode):
    """Without `out`, `Run.metrics` is built from the compact columns the run kept
    (`MetricsTable`), equal to its metrics.csv read by pandas, dtypes included, with a
    failure in the run; `keep_metrics=False` keeps none and says so in one line."""
    scn = cosim.scenario("paper", failures=[{"t_s": 0.5, "fraction": 0.2}], **SMALL)
    run = cosim.run(scn, seed=2, mode=mode)
    on_disk = cosim.run(scn, seed=2, mode=mode, out=tmp_path / mode)
    pd.testing.assert_frame_equal(run.metrics, pd.read_csv(tmp_path / mode / "metrics.csv"))
    assert len(run.metrics) == 11 and run.summary["recovery"] == on_disk.summary["recovery"]
    bare = cosim.run(scn, seed=2, mode=mode, keep_metrics=False)
    assert bare.final == run.final
    with pytest.raises(cosim.ScenarioError, match="not kept"):
        _ = bare.metrics


def test_run_writes_nothing_unasked(tmp_path, monkeypatch):
    """Without out/tlog/rrd no file appears (the scratch directory is removed)."""
    monkeypatch.chdir(tmp_path)
    run = cosim.run("paper", seed=1, mode="kernel", **{})  # a name works too
    assert list(tmp_path.iterdir()) == []
    assert run.mode == "kernel" and run.seed == 1
    assert run.final["t_s"] == 25.0
    assert [s["t_s"] for s in run.snapshots] == [0.0, 5.0, 10.0, 15.0, 20.0, 25.0]
    assert {"q", "alive", "y", "served"} <= set(run.snapshots[0])


def test_events_and_stats_of_a_failure_run():
    run = cosim.run(cosim.scenario("paper-failure-20", duration_s=11.0, L=20, M=300), seed=2)
    (failure,) = [e for e in run.events if e["kind"] == "failure"]
    assert failure["t_s"] == pytest.approx(10.0) and len(failure["maps"]) == 4
    assert run.final["alive_maps"] == 16
    assert set(cosim.app.api.STATS_KEYS) >= set(run.stats)
    assert run.stats["radio"]["sent"] > 0


def test_figures_only_where_asked(tmp_path):
    cosim.run(cosim.scenario("paper", **SMALL), out=tmp_path / "a")
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["metrics.csv", "summary.json"]
    cosim.run(cosim.scenario("paper", **SMALL), out=tmp_path / "b", figures=True)
    names = {p.name for p in (tmp_path / "b").iterdir()}
    assert {"metrics.png", "snapshots.png", "snapshots.npz"} <= names


def test_progress_callable_sees_the_run_through():
    seen: list[float] = []
    run = cosim.run(cosim.scenario("paper", **SMALL), mode="kernel", progress=seen.append,
                    keep_snapshots=False)  # fmt: skip
    assert seen and seen[-1] == pytest.approx(1.0) and seen == sorted(seen)
    assert run.snapshots == []  # as the CLI runs: nothing kept it does not draw


def test_observers_see_every_sample():
    class Count:
        def __init__(self) -> None:
            self.n, self.closed = 0, False

        def on_sample(self, snap) -> None:
            self.n += 1

        def close(self) -> None:
            self.closed = True

    count = Count()
    run = cosim.run(cosim.scenario("paper", **SMALL), observers=[count])
    assert count.n == len(run.metrics) == 11 and count.closed


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"L": "forty"}, "key 'L': value 'forty'"),  # a wrong type
        ({"L": 0}, "key 'L': value 0"),  # out of range
        ({"gamma": 1.5}, "key 'gamma'"),
        ({"d": 40.0}, "key 'd'"),  # a rule between keys: d < r
        ({"radio_model": "perfect"}, "key 'radio_model'"),  # not one of the choices
        ({"failures": [{"t_s": 10.0, "fraction": 2.0}]}, "failures"),  # inside an event
        ({"duration_s": float("nan")}, "key 'duration_s'"),
        ({"nonsense": 1}, "unknown key 'nonsense'"),
        ({"seed": 3}, "'seed' is a scenario meta key"),
    ],
)
def test_each_bad_override_names_its_key(overrides, needle):
    with pytest.raises(cosim.ScenarioError) as info:
        cosim.scenario("paper", **overrides)
    text = str(info.value)
    assert needle in text and "\n" not in text
    assert text.startswith("cosim.scenario('paper', ")
    assert isinstance(info.value, ValueError)


def test_overrides_are_python_values_and_stack():
    s = cosim.scenario("paper", L=40, radio_model="gilbert-elliott",
                       failures=[{"t_s": 10, "fraction": 0.2}])  # fmt: skip
    assert (s.params.L, s.params.radio_model) == (40, "gilbert-elliott")
    assert s.params.failures[0].fraction == 0.2
    t = cosim.scenario(s, M=500)  # a scenario overridden further keeps the earlier keys
    assert (t.params.L, t.params.M, t.params.radio_model) == (40, 500, "gilbert-elliott")
    with pytest.raises(cosim.ScenarioError, match="no such file or built-in scenario"):
        cosim.scenario("papr")


def test_params_copies_are_validated_and_fresh():
    """`Params.model_copy(update=…)` validates and recomputes the law's cached constants."""
    params = cosim.scenario("paper").params
    assert params.law.repulsive
    lattice = params.model_copy(update={"pair_force": "lattice", "r": 30.0})
    assert not lattice.law.repulsive and lattice.law.r2 == 900.0
    assert lattice.law_record["r2"][0] == 900.0
    with pytest.raises(ValueError, match="L"):
        params.model_copy(update={"L": 0})


def test_importing_cosim_is_cheap():
    """`import cosim` loads no numpy, pydantic or engine; a public name loads its module."""
    code = ("import sys, cosim; heavy = [m for m in ('numpy', 'pydantic', 'cosim.app.api') "
            "if m in sys.modules]; assert not heavy, heavy; cosim.Scenario; "
            "assert 'cosim.scenarios' in sys.modules; print(sorted(cosim.__all__))")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=ENV, cwd="/")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "'run'" in proc.stdout and "'serve'" in proc.stdout
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        cosim.nope  # noqa: B018


def test_run_sweep_tables(tmp_path):
    """A grid × seeds sweep: the tables as DataFrames, one run row each; resumable."""
    sweep = cosim.run_sweep(cosim.scenario("paper", **SMALL), seeds=[0, 1], grid={"L": [5, 10]},
                            modes=["kernel"], workers=2, out=tmp_path)  # fmt: skip
    assert sweep.failed == []
    assert sorted(zip(sweep.runs["L"], sweep.runs["seed"], strict=True)) == [
        (5, 0), (5, 1), (10, 0), (10, 1)]  # fmt: skip
    assert len(sweep.samples) == 4 * 11
    alone = cosim.run(cosim.scenario("paper", **{**SMALL, "L": 5}), seed=1, mode="kernel")
    row = sweep.runs[(sweep.runs["L"] == 5) & (sweep.runs["seed"] == 1)].iloc[0]
    assert row["coverage"] == alone.final["coverage"]
    again = cosim.run_sweep(cosim.scenario("paper", **SMALL), seeds=[0, 1], grid={"L": [5, 10]},
                            modes=["kernel"], out=tmp_path)  # fmt: skip
    pd.testing.assert_frame_equal(again.runs.drop(columns="wall_s"),
                                  sweep.runs.drop(columns="wall_s"))  # fmt: skip


def test_replay_of_a_tlog(tmp_path):
    """`cosim.replay` of a library-written tlog. In a child process, as a user's script:
    rerun's threads stay out of this one (they hold back the suite's wall-clock tests)."""
    code = f"""
import cosim
from pathlib import Path
folder = Path({str(tmp_path)!r})
cosim.run(cosim.scenario("paper", duration_s=1.0, L=10, M=200), tlog=folder / "run.tlog")
rep = cosim.replay(folder / "run.tlog", rrd=folder / "replay.rrd")
print(rep.maps, rep.networks, rep.duration_s, rep.samples)
try:
    cosim.replay(folder / "missing.tlog", rrd=folder / "x.rrd")
except cosim.ScenarioError as err:
    print("error:", err)
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=ENV, cwd=ROOT, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    first, error = proc.stdout.strip().splitlines()
    maps, networks, duration_s, samples = first.split()
    assert (int(maps), int(networks), int(samples)) == (10, 1, 11)
    assert float(duration_s) == pytest.approx(1.0, abs=0.11)
    assert (tmp_path / "replay.rrd").stat().st_size > 0
    assert error.startswith("error: ") and "missing.tlog" in error


def _ports(n: int) -> dict[str, int]:
    vehicle, api, radio = free_base_ports(n)
    return {"vehicle_base_port": vehicle, "api_base_port": api, "radio_base_port": radio}


def test_serve_in_a_thread_answers_pymavlink(tmp_path):
    """`cosim.serve` yields the endpoint table of a live swarm; a pymavlink client gets
    PX4 heartbeats from a vehicle; leaving the block stops the run and keeps its summary."""
    ports = _ports(3)
    with cosim.serve(cosim.scenario("paper", L=3, M=200), gcs=None, out=tmp_path,
                     **ports) as swarm:  # fmt: skip
        assert [e["map"] for e in swarm.endpoints] == [0, 1, 2]
        assert swarm.endpoints[1]["vehicle_port"] == ports["vehicle_base_port"] + 1
        link = mavutil.mavlink_connection(swarm.url(1), source_system=255)
        try:
            link.mav.heartbeat_send(6, 8, 0, 0, 0)
            beat = link.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        finally:
            link.close()
    assert beat is not None and beat.get_srcSystem() == 2 and beat.autopilot == 12
    assert swarm.summary["status"] == "interrupted"
    assert swarm.summary["interruption"] == "stopped"
    assert (tmp_path / "metrics.csv").is_file()


def test_serve_refuses_a_taken_port():
    ports = _ports(2)
    first = cosim.serve(cosim.scenario("paper", L=2, M=100), gcs=None, **ports)
    second = cosim.serve(cosim.scenario("paper", L=2, M=100), gcs=None, **ports)
    with first, pytest.raises(cosim.ScenarioError, match=r"vehicle port|in use"), second:
        pass


@pytest.mark.cosim_swarm("paper", L=4, M=300, speed=2.0)
def test_the_fixture_serves_a_swarm_a_pymavlink_test_flies(cosim_swarm):
    """`cosim_swarm` (the installed pytest plugin): MAP 2 is taken over by a pymavlink
    setpoint stream and flies toward the target while the others flock on."""
    assert len(cosim_swarm.endpoints) == 4
    link = mavutil.mavlink_connection(cosim_swarm.url(2), source_system=255)
    target = np.array([40.0, -30.0])
    try:
        link.mav.heartbeat_send(6, 8, 0, 0, 0)
        start = _position(link, sysid=3, within_s=5.0)
        t_end = time.monotonic() + 6.0
        while time.monotonic() < t_end:
            link.mav.set_position_target_local_ned_send(
                0, 3, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 0x9F8,
                target[0], target[1], -15.0, 0, 0, 0, 0, 0, 0, 0, 0)  # fmt: skip
            end = _position(link, sysid=3, within_s=0.05)
    finally:
        link.close()
    assert end is not None and start is not None
    assert np.linalg.norm(end - target) < np.linalg.norm(start - target) - 5.0, (start, end)


def _position(link, sysid: int, within_s: float) -> np.ndarray | None:
    """The newest LOCAL_POSITION_NED of `sysid` that arrived within the next within_s."""
    newest, t_end = None, time.monotonic() + within_s
    while (left := t_end - time.monotonic()) > 0:
        msg = link.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=left)
        if msg is not None and msg.get_srcSystem() == sysid:
            newest = np.array([msg.x, msg.y])
            if within_s > 1.0:
                break
    return newest


def test_the_plugin_is_registered_for_pytest():
    from importlib.metadata import entry_points

    (ep,) = [e for e in entry_points(group="pytest11") if e.name == "cosim"]
    assert ep.value == "cosim.testing"


def test_the_fixture_reads_its_marker():
    from cosim.testing import swarm_arguments

    assert swarm_arguments(None) == ("paper", {"L": 4, "M": 400}, {"gcs": None})
    mark = pytest.mark.cosim_swarm("single", speed=3.0, h=20.0).mark
    assert swarm_arguments(mark) == ("single", {"h": 20.0}, {"speed": 3.0, "gcs": None})
    mark = pytest.mark.cosim_swarm(scenario="paper", L=8, gcs="127.0.0.1:14999").mark
    assert swarm_arguments(mark) == ("paper", {"L": 8}, {"gcs": "127.0.0.1:14999"})


def test_the_repository_root_is_not_needed():
    """The library runs from any directory (an installed user's notebook)."""
    code = ("import cosim; r = cosim.run(cosim.scenario('paper', duration_s=0.5, L=5, M=50),"
            " mode='kernel'); print(len(r.metrics))")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=ENV, cwd=str(ROOT.parent))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "6"


def test_serve_writes_the_rerun_recording_it_is_asked_for(tmp_path):
    """cosim.serve(..., rrd=PATH) records as `cosim serve --rrd` does (it wrote nothing)."""
    rrd = tmp_path / "live.rrd"
    scn = cosim.scenario("single", duration_s=0.5)
    with cosim.serve(scn, speed=5.0, gcs=None, rrd=rrd, **_ports(1)) as swarm:
        assert swarm.endpoints
    assert rrd.is_file() and rrd.stat().st_size > 1000
