"""`cosim sweep SWEEP.toml`: a sweep file's runs on a local pool or a dask LocalCluster give
the same tables, a restarted sweep skips finished runs, bad files exit 2 naming the key,
a failed run is reported without stopping the others, and the tables read back."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from cosim.app.cli import main
from cosim.app.sweep import run_sweep, run_task, sweep_file_main
from cosim.app.sweepfile import load_sweep, run_hash, toml_literal
from cosim.core.errors import ScenarioError
from cosim.core.types import Sample

TINY = """\
scenario = "paper"
mode = "kernel"
seeds = {seeds}
[set]
M = 200
duration_s = 1.0
[grid]
L = [10, 12]
radio_model = ["ideal", "bump"]
"""


def _file(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _sweep(path: Path, out: Path, *extra: str) -> int:
    return main(["sweep", str(path), "--out", str(out), "--quiet", *extra])


def test_toml_literal_round_trips_through_overrides():
    import tomllib

    for v in (3, 2.5, 1e-300, True, "bump", [1, 2.0], [{"t_s": 10.0, "fraction": 0.2}]):
        assert tomllib.loads(f"v = {toml_literal(v)}")["v"] == v


def test_plan_is_grid_times_modes_times_seeds(tmp_path):
    plan = load_sweep(_file(tmp_path, TINY.format(seeds='"0-2"')))
    assert len(plan.runs) == 2 * 2 * 3
    assert len({r.hash for r in plan.runs}) == 12
    r = plan.runs[0]
    assert r.hash == run_hash(r.params, r.seed, r.mode)
    assert r.params["L"] == 10 and r.params["M"] == 200 and r.params["radio_model"] == "ideal"


def test_local_pool_and_local_cluster_give_identical_tables(tmp_path):
    path = _file(tmp_path, TINY.format(seeds="[0, 1]"))
    assert _sweep(path, tmp_path / "pool", "--workers", "2") == 0
    assert _sweep(path, tmp_path / "dask", "--workers", "2", "--local-cluster") == 0
    a = pq.read_table(tmp_path / "pool" / "runs.parquet").drop(["wall_s"])
    b = pq.read_table(tmp_path / "dask" / "runs.parquet").drop(["wall_s"])
    assert a.num_rows == 8 and a.equals(b)
    sa = pq.read_table(tmp_path / "pool" / "samples.parquet")
    sb = pq.read_table(tmp_path / "dask" / "samples.parquet")
    assert sa.equals(sb)
    assert (tmp_path / "pool" / "samples.csv").read_bytes() == (
        tmp_path / "dask" / "samples.csv"
    ).read_bytes()


def test_interrupted_sweep_resumes_skipping_finished_runs(tmp_path):
    out = tmp_path / "out"
    half = _file(tmp_path, TINY.format(seeds="[0]"), "half.toml")
    full = _file(tmp_path, TINY.format(seeds='"0-1"'), "full.toml")
    assert _sweep(half, out) == 0
    done = {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    assert len(done) == 4
    rep = run_sweep(load_sweep(full), out, workers=2)
    assert (rep["skipped"], rep["ran"], rep["failed"]) == (4, 4, [])
    after = {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    assert len(after) == 8
    assert all(after[name] == t for name, t in done.items())  # not rewritten
    rep = run_sweep(load_sweep(full), out, workers=2)
    assert (rep["skipped"], rep["ran"]) == (8, 0)
    assert pq.read_table(out / "runs.parquet").num_rows == 8


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ('scenario = "paper"\nseeds = [0]\nbogus = 1\n', "bogus"),
        ('scenario = "paper"\nseeds = [0]\n[grid]\nL = [10, 0]\n', "L"),
        ('scenario = "paper"\nseeds = "0-x"\n', "seeds"),
        ('scenario = "paper"\nseeds = [0, -1]\n', "seeds"),
        ('scenario = "paper"\nseeds = "5-3"\n', "seeds"),
        ('scenario = "paper"\nmode = "fast"\nseeds = [0]\n', "mode"),
        ('scenario = "paper"\nseeds = [0]\n[grid]\nradio_model = ["nope"]\n', "radio_model"),
        ('scenario = "paper"\nseeds = [0]\n[grid]\nL = 10\n', "grid.L"),
        ('scenario = "paper"\nseeds = [0]\n[set]\nbogus_key = 1\n', "bogus_key"),
    ],
)
def test_bad_sweep_file_exits_2_naming_the_key(tmp_path, capsys, text, key):
    code = _sweep(_file(tmp_path, text), tmp_path / "out")
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert repr(key) in err or f" {key} " in err, err
    assert not (tmp_path / "out").exists()  # nothing started


def flaky_task(scenario, overrides, mode, seed):
    """run_task, except seed 1 fails (runs in the worker processes)."""
    if seed == 1:
        raise RuntimeError("injected failure\nsecond line")
    return run_task(scenario, overrides, mode, seed)


def test_failed_run_is_reported_and_others_finish(tmp_path):
    plan = load_sweep(_file(tmp_path, TINY.format(seeds="[0, 1, 2]")))
    out = tmp_path / "out"
    rep = run_sweep(plan, out, workers=2, task=flaky_task)
    assert rep["ran"] == 8 and len(rep["failed"]) == 4
    assert {f["seed"] for f in rep["failed"]} == {1}
    f = rep["failed"][0]
    assert f["error"] == "RuntimeError: injected failure second line"
    assert set(f["grid"]) == {"L", "radio_model"} and f["mode"] == "kernel"
    assert json.loads((out / "failures.json").read_text()) == rep["failed"]
    assert len(list((out / "runs").glob("*.json"))) == 8
    assert pq.read_table(out / "runs.parquet").num_rows == 8
    # the failed runs are retried on the next start, the others skipped
    rep = run_sweep(plan, out, workers=2)
    assert (rep["skipped"], rep["ran"], rep["failed"]) == (8, 4, [])


def test_command_exit_1_and_one_line_per_failure(tmp_path, capsys):
    path = _file(tmp_path, TINY.format(seeds="[0, 1]"))
    code = sweep_file_main(path, tmp_path / "out", quiet=True, task=flaky_task)
    err = capsys.readouterr().err.splitlines()
    assert code == 1
    assert len(err) == 4 and all("failed: run" in e and "seed=1" in e for e in err)
    assert all("RuntimeError: injected failure" in e for e in err)


def test_tables_one_row_per_run_and_sample_with_grid_columns(tmp_path):
    out = tmp_path / "out"
    assert _sweep(_file(tmp_path, TINY.format(seeds="[3, 1]")), out) == 0
    samples = pq.read_table(out / "samples.parquet")
    runs = pq.read_table(out / "runs.parquet")
    head = ["run", "L", "radio_model", "mode", "seed"]
    assert samples.column_names == [*head, *Sample.columns()]
    assert runs.column_names == [*head, *Sample.columns(), "wall_s"]
    assert runs.num_rows == 8
    records = {p.stem: json.loads(p.read_text()) for p in (out / "runs").glob("*.json")}
    assert set(runs.column("run").to_pylist()) == set(records)
    n = {h: len(r["samples"]["t_s"]) for h, r in records.items()}
    assert all(v == n[next(iter(n))] > 1 for v in n.values())
    assert samples.num_rows == sum(n.values())
    # sorted by grid values (L, radio_model), mode, seed
    key = list(zip(*(runs.column(c).to_pylist() for c in ("L", "radio_model", "seed")),
                   strict=True))  # fmt: skip
    assert key == sorted(key)
    assert runs.column("L").to_pylist()[:4] == [10] * 4
    # final values equal the last sample of each run, and equal the result files
    rows = runs.to_pylist()
    for row in rows:
        rec = records[row["run"]]
        assert rec["params"]["L"] == row["L"] and rec["seed"] == row["seed"]
        assert row["coverage"] == rec["final"]["coverage"] == rec["samples"]["coverage"][-1]
    # the CSV holds the same table
    csv = pacsv.read_csv(out / "samples.csv")
    assert csv.num_rows == samples.num_rows
    assert csv.column("coverage").to_pylist() == samples.column("coverage").to_pylist()


def test_workers_must_be_positive(tmp_path):
    with pytest.raises(ScenarioError, match="--workers"):
        run_sweep(load_sweep(_file(tmp_path, TINY.format(seeds="[0]"))), tmp_path / "o", 0)


def test_sweep_killed_half_way_resumes_and_skips_finished_runs(tmp_path):
    """A real `cosim sweep` process, SIGKILLed once some runs are written, then restarted."""
    import os
    import signal
    import subprocess
    import sys
    import time

    text = TINY.format(seeds='"0-9"').replace("duration_s = 1.0", "duration_s = 4.0")
    path = _file(tmp_path, text)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cosim", "sweep", str(path), "--out", str(out), "--quiet",
           "--workers", "1"]  # fmt: skip
    proc = subprocess.Popen(cmd, start_new_session=True, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list((out / "runs").glob("*.json"))) < 3:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    done = {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    assert 3 <= len(done) < 40, len(done)  # killed half-way
    for p in (out / "runs").glob("*.json"):  # every file written is whole (atomic rename)
        assert json.loads(p.read_text())["samples"]["t_s"][-1] == pytest.approx(4.0)
    assert not (out / "runs.parquet").exists()  # the tables come at the end
    rep = run_sweep(load_sweep(path), out, workers=2)
    assert (rep["skipped"], rep["ran"], rep["failed"]) == (len(done), 40 - len(done), [])
    after = {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    assert len(after) == 40 and all(after[n] == t for n, t in done.items())
    assert pq.read_table(out / "runs.parquet").num_rows == 40
