"""Nothing lost on interruption: SIGINT / SIGTERM / an exception mid-run leave valid files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rerun_cli
from pymavlink.dialects.v20 import common as mav

from cosim import scenarios
from cosim.app.runner import run_scenario
from cosim.mavlink.tlog import read_tlog
from cosim.observe.output import read_metrics
from cosim.observe.record import RerunObserver
from tests.rrd_read import read_rrd

RERUN = str(Path(rerun_cli.__file__).parent / "rerun")
ROOT = Path(__file__).resolve().parents[1]


def _rows(csv: Path) -> int:
    try:
        return max(0, len(csv.read_text(encoding="utf-8").splitlines()) - 1)
    except OSError:
        return 0


def _interrupted_run(tmp: Path, sig: int) -> tuple[int, str, Path]:
    """Start `cosim run paper` with every output, signal it once samples are on disk."""
    out = tmp / "out"
    cmd = [
        sys.executable,
        "-m",
        "cosim",
        "run",
        "paper",
        "--set",
        "duration_s=100",  # long enough to be caught mid-run however fast the engine gets
        "--out",
        str(out),
        "--rrd",
        str(tmp / "run.rrd"),
        "--tlog",
        str(tmp / "run.tlog"),
        "--quiet",
    ]
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    deadline = time.monotonic() + 120
    while _rows(out / "metrics.csv") < 50 and proc.poll() is None:  # 5 s: written each second
        assert time.monotonic() < deadline, "the run never wrote samples"
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be interrupted"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err, out


def _check_outputs(tmp: Path, out: Path, reason: str) -> None:
    verify = subprocess.run(
        [RERUN, "rrd", "verify", str(tmp / "run.rrd")], capture_output=True, text=True, timeout=120
    )
    assert verify.returncode == 0, verify.stderr
    csv = read_metrics(out / "metrics.csv")
    n = len(csv["t_s"])
    assert 50 <= n < 1001  # stopped mid-run, every row whole
    np.testing.assert_allclose(csv["t_s"], np.arange(n) * 0.1, atol=1e-9)
    data = read_rrd(tmp / "run.rrd")
    t, values = data["/metrics/coverage"]["Scalars:scalars"]
    np.testing.assert_allclose(t, csv["t_s"], atol=1e-9)  # every sample reached the .rrd
    np.testing.assert_array_equal([v[0] for v in values], csv["coverage"])
    records = read_tlog(tmp / "run.tlog")
    assert len(records) > 1000
    assert (tmp / "run.tlog").stat().st_size == sum(8 + len(f) for _, f in records)
    last = mav.MAVLink(None).parse_buffer(records[-1][1])
    assert last and last[0].get_type() != "BAD_DATA"
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["interrupted"] is True and summary["interruption"] == reason
    assert summary["final"]["t_s"] == pytest.approx(csv["t_s"][-1])
    assert summary["tlog"]["frames"] == len(records)


def test_sigint_leaves_valid_files(tmp_path):
    rc, err, out = _interrupted_run(tmp_path, signal.SIGINT)
    assert rc == 130, err
    assert "Traceback" not in err and "interrupted" in err
    _check_outputs(tmp_path, out, "KeyboardInterrupt")


def test_sigterm_leaves_valid_files(tmp_path):
    rc, err, out = _interrupted_run(tmp_path, signal.SIGTERM)
    assert rc == 143, err
    assert "Traceback" not in err and "SIGTERM" in err
    _check_outputs(tmp_path, out, "SIGTERM")


class Boom:
    """An observer that fails at a given sample time."""

    def __init__(self, t_s: float) -> None:
        self.t_s = t_s

    def on_sample(self, snap) -> None:
        if snap.t_s >= self.t_s:
            raise RuntimeError("boom")

    def close(self) -> None:
        pass


def test_exception_mid_run_still_closes_every_output(tmp_path):
    scenario = scenarios.load("paper", ["duration_s=3", "M=300", "L=20"])
    rrd = tmp_path / "run.rrd"
    obs = RerunObserver(rrd, scenario.params, cosim=False)
    with pytest.raises(RuntimeError, match="boom"):
        run_scenario(scenario, 0, tmp_path, "kernel", observers=[obs, Boom(1.0)])
    verify = subprocess.run(
        [RERUN, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120
    )
    assert verify.returncode == 0, verify.stderr
    t, _ = read_rrd(rrd)["/world/maps"]["Points3D:positions"]
    np.testing.assert_allclose(t, np.arange(11) * 0.1, atol=1e-9)  # the rrd sees the 1.0 s
    # sample (its observer ran before the failing one); the CSV too
    assert len(read_metrics(tmp_path / "metrics.csv")["t_s"]) == 11
    summary = json.loads((tmp_path / "summary.json").read_text(encoding="utf-8"))
    assert summary["interrupted"] is True and summary["interruption"] == "RuntimeError"
    assert (tmp_path / "snapshots.npz").is_file()  # `cosim plot` can still draw what was seen


class SignalAt:
    """An observer that sends this process a signal at a given sample time, mid-run."""

    def __init__(self, t_s: float) -> None:
        self.t_s, self.sent_at = t_s, None

    def on_sample(self, snap) -> None:
        if self.sent_at is None and snap.t_s >= self.t_s:
            self.sent_at = snap.t_s
            os.kill(os.getpid(), signal.SIGINT)

    def close(self) -> None:
        pass


def test_signal_during_a_run_takes_effect_between_samples(tmp_path):
    """A signal is only noted while the run computes (it could otherwise land inside
    compiled code); it raises once the sample in progress is written, and every output
    is closed."""
    scenario = scenarios.load("paper", ["duration_s=3", "M=300", "L=20"])
    with pytest.raises(KeyboardInterrupt):
        run_scenario(scenario, 0, tmp_path, "cosim", observers=[SignalAt(1.0)], figures=False)
    times = read_metrics(tmp_path / "metrics.csv")["t_s"]
    assert times[-1] == pytest.approx(1.0)  # the sample during which it came, then no more
    summary = json.loads((tmp_path / "summary.json").read_text(encoding="utf-8"))
    assert summary["interrupted"] is True and summary["interruption"] == "KeyboardInterrupt"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
