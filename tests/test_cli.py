"""The `cosim` command line, run as a user would: a subprocess of `python -m cosim`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cosim import scenarios
from cosim.app.cli import main
from cosim.core.params import Params

# one BLAS thread: much faster on a small shared machine, and the same for every run
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
CORE_COLUMNS = ["t_s", "coverage", "info_penetration", "fiedler", "alive_maps"]


def cosim(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cosim", *args],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=cwd,
        timeout=120,
    )


def cosim_many(arg_lists: list[list[str]], jobs: int = 3) -> list[subprocess.CompletedProcess]:
    """Several `cosim` invocations, a few at a time (each one is mostly start-up time)."""
    results: list[subprocess.CompletedProcess | None] = [None] * len(arg_lists)
    pending = list(enumerate(arg_lists))
    running: list[tuple[int, list[str], subprocess.Popen]] = []
    while pending or running:
        while pending and len(running) < jobs:
            k, args = pending.pop(0)
            cmd = [sys.executable, "-m", "cosim", *args]
            popen = subprocess.Popen(
                cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV
            )
            running.append((k, cmd, popen))
        k, cmd, popen = running.pop(0)
        out, err = popen.communicate(timeout=120)
        results[k] = subprocess.CompletedProcess(cmd, popen.returncode, out, err)
    return results  # type: ignore[return-value]


def read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    lines = path.read_text(encoding="utf-8").splitlines()
    return lines[0].split(","), [line.split(",") for line in lines[1:]]


# --- bad input: exit 2, one line naming the key, no traceback --------------------------------

BAD = [
    (["--set", "L=0"], "'L'"),
    (["--set", "d=30"], "'d'"),
    (["--set", "gamma=1.5"], "'gamma'"),
    (["--set", "ts=0"], "'ts'"),
    (["--set", "ts=-1"], "'ts'"),
    (["--set", "failures=[{t_s = 10.0, fraction = 1.0}]"], "fraction"),
    (["--set", "failures=[{t_s = 10.0, fraction = -0.1}]"], "fraction"),
    (["--set", "bogus_key=1"], "bogus_key"),
    (["--set", 'L="abc"'], "'L'"),
    (["--set", "pair_force=x"], "pair_force"),
]

# the same checks in-process through cosim.cli.main (cheap: no interpreter start-up)
BAD_IN_PROCESS = [
    (["--set", "L=abc"], "'L'"),
    (["--set", "noequals"], "noequals"),
    (["--set", "seed=3"], "seed"),
    (["--set", "duration_s=1e9"], "duration_s"),
    (["--set", "init_pos_box_m=[5.0, -5.0]"], "init_pos_box_m"),
    (["--set", "failures=[{t_s = -1.0}]"], "t_s"),
    (["--set", 'failures=[{kind = "smart"}]'], "kind"),
    (["--set", "jamming=[{t_start_s = 5.0, t_end_s = 1.0}]"], "t_end_s"),
    (["--set", "coverage_distance=3d"], "coverage_distance"),
    (["--set", "M=2.5"], "'M'"),
    (["--seed", "-1"], "--seed"),
    (["--seed", "x"], "--seed"),
    (["--mode", "warp"], "--mode"),
]


@pytest.fixture(scope="module")
def bad_runs(tmp_path_factory):
    """Every BAD invocation, run concurrently once: (process, its --out directory)."""
    base = tmp_path_factory.mktemp("cli_bad")
    outs = [base / f"out{k}" for k in range(len(BAD))]
    procs = cosim_many(
        [
            ["run", "paper", "--out", str(o), "--quiet", "--mode", "kernel", *extra]
            for o, (extra, _) in zip(outs, BAD, strict=True)
        ]
    )
    return list(zip(procs, outs, strict=True))


@pytest.mark.parametrize("case", range(len(BAD)), ids=[" ".join(b[0]) for b in BAD])
def test_bad_input_exits_2_naming_the_key(bad_runs, case):
    proc, out = bad_runs[case]
    key = BAD[case][1]
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert key in lines[0]
    assert not out.exists()  # nothing written for a run that never started


@pytest.mark.parametrize(
    ("extra", "key"), BAD_IN_PROCESS, ids=[" ".join(b[0]) for b in BAD_IN_PROCESS]
)
def test_bad_input_in_process(tmp_path, capsys, extra, key):
    out = tmp_path / "out"
    try:
        code = main(["run", "paper", "--out", str(out), "--quiet", "--mode", "kernel", *extra])
    except SystemExit as exc:  # argparse usage errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert key in lines[0]
    assert not out.exists()


def test_malformed_toml_file(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text('description = "x"\nL = = 3\n[[failures]\n')
    proc = cosim("run", str(bad), "--out", str(tmp_path / "o"), "--quiet", "--mode", "kernel")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "broken.toml" in proc.stderr


def test_file_with_bad_value_names_key(tmp_path):
    f = tmp_path / "frac.toml"
    f.write_text('extends = "paper"\n[[failures]]\nt_s = 10.0\nfraction = 1.0\n')
    proc = cosim("run", str(f), "--out", str(tmp_path / "o"), "--quiet", "--mode", "kernel")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "fraction" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_nonexistent_scenario(tmp_path):
    proc = cosim(
        "run", "no-such-scenario", "--out", str(tmp_path / "o"), "--quiet", "--mode", "kernel"
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "no-such-scenario" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


# --- listing commands -----------------------------------------------------------------------


def test_scenarios_command_lists_builtins():
    proc = cosim("scenarios")
    assert proc.returncode == 0
    listed = {line.split()[0] for line in proc.stdout.splitlines() if line.strip()}
    assert listed == set(scenarios.builtin_names())


def test_keys_command_lists_every_parameter():
    proc = cosim("keys")
    assert proc.returncode == 0
    listed = {line.split()[0] for line in proc.stdout.splitlines() if line.strip()}
    assert set(Params.model_fields) <= listed


# --- runs and their outputs --------------------------------------------------------------------


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Three short paper runs: seed 5 twice, seed 6 once."""
    base = tmp_path_factory.mktemp("cli_runs")
    seeds = {"a": "5", "b": "5", "c": "6"}
    procs = cosim_many(
        [
            [
                "run",
                "paper",
                "--seed",
                seed,
                "--out",
                str(base / name),
                "--quiet",
                "--mode",
                "kernel",
                "--set",
                "duration_s=0.5",
            ]
            for name, seed in seeds.items()
        ]
    )
    for proc in procs:
        assert proc.returncode == 0, proc.stderr
    return {name: base / name for name in seeds}


def test_same_seed_byte_identical_csv(runs):
    a = (runs["a"] / "metrics.csv").read_bytes()
    assert a == (runs["b"] / "metrics.csv").read_bytes()
    assert a != (runs["c"] / "metrics.csv").read_bytes()


def test_outputs_are_consistent(runs):
    header, rows = read_csv(runs["a"] / "metrics.csv")
    assert header[:5] == CORE_COLUMNS
    assert len(rows) == 6  # t = 0, 0.1, …, 0.5
    assert [float(r[0]) for r in rows] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    col = {name: k for k, name in enumerate(header)}
    for r in rows:
        assert len(r) == len(header)
        assert 0.0 <= float(r[col["coverage"]]) <= 1.0
        assert int(r[col["alive_maps"]]) == 80
    summary = json.loads((runs["a"] / "summary.json").read_text())
    assert summary["seed"] == 5 and summary["scenario"] == "paper"
    assert summary["parameters"]["L"] == 80 and summary["parameters"]["duration_s"] == 0.5
    final = summary["final"]
    for name in CORE_COLUMNS:
        assert final[name] == pytest.approx(float(rows[-1][col[name]]))


def test_cli_failure_run_drops_alive_maps(tmp_path):
    out = tmp_path / "f20"
    proc = cosim(
        "run",
        "paper-failure-20",
        "--seed",
        "0",
        "--out",
        str(out),
        "--quiet",
        "--mode",
        "kernel",
        "--set",
        "duration_s=10.2",
    )
    assert proc.returncode == 0, proc.stderr
    header, rows = read_csv(out / "metrics.csv")
    t = [float(r[0]) for r in rows]
    alive = [int(r[header.index("alive_maps")]) for r in rows]
    assert all(a == 80 for ti, a in zip(t, alive, strict=True) if ti < 10.0 - 1e-9)
    assert all(a == 64 for ti, a in zip(t, alive, strict=True) if ti >= 10.0 - 1e-9)
    assert alive[t.index(10.0)] == 64
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["events"]) == 1 and len(summary["events"][0]["maps"]) == 16
    assert "recovery" in summary
