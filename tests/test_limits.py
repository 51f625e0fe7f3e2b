"""Resource limits up front: finite keys, bounded times, a memory estimate that refuses
a run that cannot fit (unless --force), and a warning before a long one."""

from __future__ import annotations

import json
import logging
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import cosim.app.resources as resources
from cosim import scenarios
from cosim.app.cli import main
from cosim.core.errors import ScenarioError
from cosim.core.params import Params
from tests.cli_process import ENV, ROOT, cosim

GB = 1e9


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    """The single stderr line of a refused run (exit 2, no traceback)."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("cosim: error: ")
    return lines[0]


# --- the user's three observations -----------------------------------------------------------


def test_huge_msd_count_is_refused_in_one_line_naming_m_and_the_estimate(tmp_path):
    # M is an integer key: `1e12` is a TOML float, refused (no float → int): the digits
    line = one_line_error(cosim("run", "paper", "--set", "M=1000000000000", "--out", str(tmp_path)))
    assert re.search(r"M=1e12: the run needs about [\d.]+ [TP]B of memory \(MSDs", line)
    assert "available (MemAvailable)" in line or "available (" in line
    assert "--force" in line
    assert not (tmp_path / "summary.json").exists()  # refused before anything is written


def test_huge_map_count_is_refused_before_it_runs_silently(tmp_path):
    line = one_line_error(cosim("run", "paper", "--set", "L=100000000", "--out", str(tmp_path)))
    assert "L=1e8" in line and "MAP tables" in line


def test_infinite_r_is_refused_naming_r():
    line = one_line_error(cosim("run", "paper", "--set", "r=inf"))
    assert "'r'" in line and "finite" in line


# --- every float key is finite (bitrate_bps may be inf) --------------------------------------

FLOAT_KEYS = [
    name
    for name, field in Params.model_fields.items()
    if field.annotation in (float, float | None) and name != "bitrate_bps"
]


@pytest.mark.parametrize("value", ["inf", "-inf", "nan"])
@pytest.mark.parametrize("key", FLOAT_KEYS)
def test_float_keys_must_be_finite(key, value):
    with pytest.raises(ScenarioError, match=f"key '{key}'.*finite"):
        scenarios.load("paper", [f"{key}={value}"])


@pytest.mark.parametrize(
    "override, key",
    [
        ("msd_means_m=[[0.0, inf], [0.0, 0.0], [1.0, 1.0]]", "msd_means_m.0.1"),
        ("init_pos_box_m=[-inf, 100.0]", "init_pos_box_m.0"),
        ("failures=[{t_s = inf}]", "failures.0.t_s"),
        ("jamming=[{radius_m = inf}]", "jamming.0.radius_m"),
    ],
)
def test_nested_floats_must_be_finite(override, key):
    with pytest.raises(ScenarioError, match=f"key '{key}'.*finite"):
        scenarios.load("paper", [override])


def test_bitrate_may_be_inf_meaning_no_airtime():
    assert math.isinf(scenarios.load("paper", ["bitrate_bps=inf"]).params.bitrate_bps)
    with pytest.raises(ScenarioError, match="'bitrate_bps'"):
        scenarios.load("paper", ["bitrate_bps=nan"])


@pytest.mark.parametrize(
    "override, key",
    [
        ("neighbor_timeout_s=1e300", "neighbor_timeout_s"),  # was an OverflowError traceback
        ("latency_s=2e9", "latency_s"),
        ("failures=[{t_s = 1e10}]", "failures.0.t_s"),
        ("jamming=[{t_start_s = 1.0, t_end_s = 1e12}]", "jamming.0.t_end_s"),
        ("bitrate_bps=1e-300", "bitrate_bps"),  # a frame's airtime past the µs clock
        ("r=1e200", "r"),  # r² overflows
    ],
)
def test_times_and_lengths_that_overflow_the_clock_or_a_float_are_refused(override, key):
    with pytest.raises(ScenarioError, match=f"key '{key}'"):
        scenarios.load("paper", [override])


def test_keys_command_states_the_limits():
    lines = {line.split()[0]: line for line in scenarios.describe_keys()}
    assert "allowed: finite, > 0" in lines["r"]
    assert "integer, ≥ 1" in lines["M"]
    assert "or inf" in lines["bitrate_bps"] and "finite" not in lines["bitrate_bps"]
    assert "< r" in lines["d"] and "≤ 1e9" in lines["latency_s"]
    assert "t_s: finite, ≥ 0" in lines["failures"]


# --- the estimate and the check --------------------------------------------------------------


def paper(*overrides: str) -> Params:
    return scenarios.load("paper", list(overrides)).params


def test_estimate_grows_linearly_in_msds_and_quadratically_in_maps_in_cosim():
    est = resources.estimate_resources
    msd = [est(paper(f"M={m}"), "cosim").parts["MSDs"] for m in (1000, 2000, 4000)]
    assert msd[2] / msd[1] == pytest.approx(2.0) and msd[1] / msd[0] == pytest.approx(2.0)
    # in the paper's fixed world a larger swarm is a denser one: each MAP hears more
    tables = [est(paper(f"L={n}"), "cosim").parts["MAP tables"] for n in (1000, 2000)]
    assert 2.5 < tables[1] / tables[0] <= 4.0
    assert est(paper(), "kernel").parts["MAP tables"] == 0.0  # the kernel has none
    # a world scaled with the swarm (scale-1000, scale-10000): a MAP hears a few dozen
    scaled = [est(scenarios.load(n).params, "cosim").parts["MAP tables"]
              for n in ("scale-1000", "scale-10000")]  # fmt: skip
    assert scaled[1] / scaled[0] < 10 * 1.5 and scaled[1] < 1e9
    with_rrd = est(paper(), "cosim", recording=True, figures=True)
    assert with_rrd.memory_bytes > est(paper(), "cosim").memory_bytes + resources.RERUN_BYTES


def test_check_refuses_what_does_not_fit_and_force_lets_it_through(monkeypatch, caplog):
    need = resources.estimate_resources(paper("M=1000000"), "cosim").memory_bytes
    monkeypatch.setattr(resources, "available_memory", lambda: (0.9 * need, "test"))
    with pytest.raises(ScenarioError) as refused:
        resources.check_resources(paper("M=1000000"), "cosim")
    assert "M=1e6" in str(refused.value) and "available (test)" in str(refused.value)
    with caplog.at_level(logging.WARNING, logger="cosim.app.resources"):
        forced = resources.check_resources(paper("M=1000000"), "cosim", force=True)
    assert forced.memory_bytes == need and "--force" in caplog.text
    monkeypatch.setattr(resources, "available_memory", lambda: (1.1 * need, "test"))
    assert resources.check_resources(paper("M=1000000"), "cosim").memory_bytes == need


def test_force_flag_runs_a_borderline_case(monkeypatch, tmp_path, capsys):
    args = ["run", "paper", "--mode", "kernel", "--set", "duration_s=0.3", "--set", "M=300",
            "--no-figures", "--quiet", "--out", str(tmp_path)]  # fmt: skip
    need = resources.estimate_resources(paper("duration_s=0.3", "M=300"), "kernel").memory_bytes
    monkeypatch.setattr(resources, "available_memory", lambda: (need - 1.0, "test"))
    assert main(args) == 2
    assert "the run needs about" in capsys.readouterr().err
    assert not (tmp_path / "summary.json").exists()
    assert main([*args, "--force"]) == 0
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "complete"


def test_unknown_available_memory_checks_nothing(monkeypatch):
    monkeypatch.setattr(resources, "available_memory", lambda: (None, "unknown"))
    assert resources.check_resources(paper("M=1000000000000"), "kernel").memory_bytes > 1e14


def test_available_memory_reads_meminfo_and_a_cgroup_limit(monkeypatch, tmp_path):
    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal:  8000000 kB\nMemAvailable:  4000000 kB\n")
    monkeypatch.setattr(resources, "MEMINFO", meminfo)
    monkeypatch.setattr(resources, "CGROUP", tmp_path / "no-cgroup")
    assert resources.available_memory() == (4000000 * 1024.0, "MemAvailable")
    cgroup = tmp_path / "cgroup"
    cgroup.mkdir()
    (cgroup / "memory.max").write_text("3000000000\n")
    (cgroup / "memory.current").write_text("1000000000\n")
    monkeypatch.setattr(resources, "CGROUP", cgroup)
    assert resources.available_memory() == (2e9, "cgroup memory limit")
    (cgroup / "memory.max").write_text("max\n")
    assert resources.available_memory()[1] == "MemAvailable"
    monkeypatch.setattr(resources, "MEMINFO", tmp_path / "no-meminfo")  # elsewhere: sysconf
    have, source = resources.available_memory()
    assert have is None or (have > 0 and "physical memory" in source)


def test_long_run_is_announced_with_its_estimate(caplog):
    with caplog.at_level(logging.WARNING, logger="cosim.app.resources"):
        resources.check_resources(paper("duration_s=100000"), "cosim")
    assert "of computation" in caplog.text and "duration_s=100000" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="cosim.app.resources"):
        resources.check_resources(paper("duration_s=100000"), "serve", paced=True)  # wall-paced
        resources.check_resources(paper(), "cosim")  # the paper: a few seconds
    assert caplog.text == ""


def test_progress_is_reported_off_a_terminal(monkeypatch, capsys):
    from cosim.app.progress import Progress

    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    progress = Progress("paper seed 0", enabled=True, every_s=0.0)
    progress(0.5)
    assert "50.0 %" in capsys.readouterr().err


# --- the estimate against the peak RSS it stands for ----------------------------------------


def peak_rss_and_estimate(tmp_path: Path, *args: str) -> tuple[float, float, float]:
    """(peak RSS, lowest and highest memory the estimate allows for this run).

    Other work on this tree may leave numba's cache stale, or freshen it, between the
    estimate and the load; a run that compiled (loading alone takes ~0.3 s) may have
    needed up to the compiler's share, whatever the estimate foresaw.
    """
    cmd = [sys.executable, "-m", "cosim", "run", "paper", *args, "--out", str(tmp_path),
           "--quiet", "--no-figures"]  # fmt: skip
    err = tmp_path / "stderr.txt"
    with err.open("w") as fh:
        proc = subprocess.Popen(cmd, cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL, stderr=fh)
        _, status, usage = os.wait4(proc.pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, err.read_text()
    summary = json.loads((tmp_path / "summary.json").read_text())
    estimate = summary["estimate"]
    runtime = estimate["memory_parts_bytes"]["runtime"]
    foreseen = runtime > resources.BASE_BYTES + resources.RERUN_BYTES
    base = estimate["memory_bytes"] - (resources.COMPILE_BYTES if foreseen else 0.0)
    compiled = summary["load_s"] > 1.0 or "compil" in err.read_text()
    top = base + resources.COMPILE_BYTES if compiled else base
    return float(summary.get("peak_rss_bytes") or usage.ru_maxrss * 1024.0), base, top


@pytest.mark.parametrize(
    "args",
    [("--set", "duration_s=2"), ("--set", "M=300000", "--set", "L=400", "--set", "duration_s=2")],
    ids=["paper", "M=3e5,L=400"],
)
def test_estimate_is_within_a_factor_of_the_measured_peak(tmp_path, args):
    """benchmarks/bench_memory.py measures more sizes (0.93–1.24× there)."""
    peak, low, high = peak_rss_and_estimate(tmp_path, *args)
    assert 0.7 * peak <= high and low <= 1.5 * peak, (peak, low, high)
