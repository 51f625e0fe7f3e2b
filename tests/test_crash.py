"""Crash-consistent outputs: what a `kill -9` leaves, and `cosim repair` making it whole.

summary.json says "running" from the start and is replaced atomically at the end
("complete", "interrupted", "failed"); metrics.csv and the tlog reach the disk at
least once per simulated second (the tlog after every batch), whole rows and records;
a footerless .rrd becomes a verified one with `cosim repair`, and the summary "killed".
"""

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
import rerun as rr
import rerun_cli
from pymavlink import mavutil

import cosim.observe.output as output
from cosim import scenarios
from cosim.app.runner import run_scenario
from cosim.core.types import Sample
from cosim.mavlink.tlog import read_tlog
from cosim.observe.output import MetricsCsv, read_metrics, write_summary
from cosim.observe.record import RerunObserver
from tests.cli_process import ENV, ROOT, cosim
from tests.rrd_read import read_rrd

RERUN = str(Path(rerun_cli.__file__).parent / "rerun")
LOSS_BOUND_S = 1.0  # what a kill -9 may cost metrics.csv (and the .rrd): ≤ 1 simulated second
SAMPLE_S = 0.1


def verify(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120
    )


def last_sample_s(csv: Path) -> float:
    """The time of the last row on disk (−1 before the first one)."""
    try:
        lines = csv.read_text(encoding="utf-8").splitlines()
    except OSError:
        return -1.0
    try:
        return float(lines[-1].split(",")[0]) if len(lines) > 1 else -1.0
    except ValueError:
        return -1.0


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """`cosim run paper` with every output, killed with SIGKILL once it passed t = 3 s."""
    tmp = tmp_path_factory.mktemp("killed")
    out, rrd, tlog = tmp / "out", tmp / "run.rrd", tmp / "run.tlog"
    cmd = [sys.executable, "-m", "cosim", "run", "paper", "--set", "duration_s=300",
           "--out", str(out), "--rrd", str(rrd), "--tlog", str(tlog), "--quiet"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, env=ENV, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 180
    while last_sample_s(out / "metrics.csv") < 3.0 and proc.poll() is None:
        assert time.monotonic() < deadline, "the run never got to t = 3 s"
        time.sleep(0.02)
    assert proc.poll() is None, f"the run ended before it could be killed: {proc.stderr.read()}"
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    before = {
        "verify": verify(rrd),
        "rrd_bytes": rrd.read_bytes(),
        "summary": json.loads((out / "summary.json").read_text(encoding="utf-8")),
    }
    return tmp, out, rrd, tlog, before


def test_killed_run_summary_says_running(killed):
    _, _, rrd, tlog, before = killed
    summary = before["summary"]
    assert summary["status"] == "running"
    assert (summary["scenario"], summary["seed"], summary["mode"]) == ("paper", 0, "cosim")
    assert summary["parameters"]["duration_s"] == 300.0
    assert summary["rrd"]["path"] == str(rrd) and summary["tlog"]["path"] == str(tlog)
    assert summary["estimate"]["memory_bytes"] > 0 and isinstance(summary["pid"], int)


def tlog_end_s(tlog: Path) -> tuple[float, int, int]:
    """(last record's time, records, messages pymavlink reads) of a tlog."""
    records = read_tlog(tlog)
    conn = mavutil.mavlink_connection(str(tlog))
    read = 0
    while (msg := conn.recv_match()) is not None:
        read += msg.get_type() != "BAD_DATA"
    conn.close()
    return records[-1][0] / 1e6, len(records), read


def test_killed_run_keeps_metrics_and_tlog_within_the_bound(killed):
    _, out, _, tlog, _ = killed
    csv = read_metrics(out / "metrics.csv")  # parses: only whole rows reach the file
    n = len(csv["t_s"])
    assert n >= 31
    np.testing.assert_allclose(csv["t_s"], np.arange(n) * SAMPLE_S, atol=1e-9)
    reached_s, records, read = tlog_end_s(tlog)  # the tlog: flushed after every batch
    assert records > 10_000 and read >= records - 1  # at most a record being written is cut
    assert reached_s >= csv["t_s"][-1]  # the tlog is never behind the CSV …
    assert reached_s - csv["t_s"][-1] <= LOSS_BOUND_S + SAMPLE_S  # … and the CSV ≤ 1 s behind


def test_killed_rrd_fails_verify_and_the_sdk(killed):
    _, _, rrd, _, before = killed
    assert before["verify"].returncode != 0
    assert "footer" in before["verify"].stdout + before["verify"].stderr
    cut = rrd.with_name("cut-copy.rrd")
    cut.write_bytes(before["rrd_bytes"])
    with pytest.raises(RuntimeError, match="footer"), pytest.warns(Warning, match="no footer"):
        rr.chunk.RrdReader(str(cut)).store()


@pytest.fixture(scope="module")
def repaired(killed):
    out = killed[1]
    first = cosim("repair", str(out))
    again = cosim("repair", str(out))
    return first, again


def test_repair_makes_the_rrd_verify_and_open_and_marks_the_run_killed(killed, repaired):
    _, out, rrd, _, before = killed
    first = repaired[0]
    assert first.returncode == 0, first.stderr
    assert "had no footer" in first.stdout and "running → killed" in first.stdout
    assert verify(rrd).returncode == 0
    assert len(rr.chunk.RrdReader(str(rrd)).store().schema().entity_paths()) > 3
    assert rrd.with_name("run.rrd.cut").read_bytes() == before["rrd_bytes"]  # original kept
    csv = read_metrics(out / "metrics.csv")
    t, values = read_rrd(rrd)["/metrics/coverage"]["Scalars:scalars"]
    np.testing.assert_allclose(t, np.arange(len(t)) * SAMPLE_S, atol=1e-9)
    assert t[-1] >= csv["t_s"][-1] - LOSS_BOUND_S - SAMPLE_S  # the rrd flushed each second
    k = min(len(t), len(csv["t_s"]))
    np.testing.assert_array_equal([v[0] for v in values[:k]], csv["coverage"][:k])
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["status"] == "killed" and summary["interrupted"] is True
    assert summary["sampled_until_s"] == pytest.approx(csv["t_s"][-1])
    assert summary["final"]["t_s"] == pytest.approx(csv["t_s"][-1])
    assert summary["final"]["alive_maps"] == 80 and isinstance(summary["final"]["alive_maps"], int)


def test_repair_twice_changes_nothing(killed, repaired):
    _, _, rrd, _, _ = killed
    _, again = repaired
    assert again.returncode == 0, again.stderr
    assert "fine" in again.stdout and "'killed'; unchanged" in again.stdout
    assert not rrd.with_name("run.rrd.cut-2").exists()


# --- summary.json: running, then complete / interrupted / failed, atomically ----------------


def small(*overrides: str) -> scenarios.Scenario:
    return scenarios.load("paper", ["duration_s=1", "M=300", "L=20", *overrides])


class SummaryAtFirstSample:
    """An observer that reads summary.json at the first sample (the run is going on)."""

    def __init__(self, path: Path) -> None:
        self.path, self.seen = path, None

    def on_sample(self, snap) -> None:
        if self.seen is None:
            self.seen = json.loads(self.path.read_text(encoding="utf-8"))

    def close(self) -> None:
        pass


def test_normal_run_says_running_then_complete(tmp_path):
    spy = SummaryAtFirstSample(tmp_path / "summary.json")
    returned = run_scenario(small(), 3, tmp_path, "kernel", observers=[spy], figures=False)
    assert spy.seen["status"] == "running" and spy.seen["pid"] == os.getpid()
    assert spy.seen["seed"] == 3 and spy.seen["parameters"]["M"] == 300
    on_disk = json.loads((tmp_path / "summary.json").read_text(encoding="utf-8"))
    assert on_disk["status"] == "complete" and returned["status"] == "complete"
    assert next(iter(on_disk)) == "status" and "interrupted" not in on_disk
    assert on_disk["started_at"] == spy.seen["started_at"] and "ended_at" in on_disk
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.csv", "summary.json"]


def test_complete_cli_run(tmp_path):
    proc = cosim("run", "paper", "--set", "duration_s=0.5", "--out", str(tmp_path),
                 "--no-figures", "--quiet")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "complete"


class SignalAt:
    """Sends this process a signal at a given sample time."""

    def __init__(self, t_s: float, sig: int = signal.SIGINT) -> None:
        self.t_s, self.sig, self.sent = t_s, sig, False

    def on_sample(self, snap) -> None:
        if not self.sent and snap.t_s >= self.t_s:
            self.sent = True
            os.kill(os.getpid(), self.sig)

    def close(self) -> None:
        pass


def test_sigint_gives_interrupted(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        run_scenario(small(), 0, tmp_path, "cosim", observers=[SignalAt(0.5)], figures=False)
    summary = json.loads((tmp_path / "summary.json").read_text(encoding="utf-8"))
    assert summary["status"] == "interrupted" and summary["interrupted"] is True
    assert summary["sampled_until_s"] == pytest.approx(0.5)


def test_sigint_from_outside_gives_interrupted(tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cosim", "run", "paper", "--set", "duration_s=300",
           "--out", str(out), "--quiet", "--no-figures"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, env=ENV, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 180
    while last_sample_s(out / "metrics.csv") < 1.0 and proc.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["status"] == "interrupted" and summary["interruption"] == "KeyboardInterrupt"


class Boom:
    def on_sample(self, snap) -> None:
        if snap.t_s >= 0.3:
            raise RuntimeError("boom")

    def close(self) -> None:
        pass


def test_an_error_gives_failed_with_the_error(tmp_path):
    with pytest.raises(RuntimeError):
        run_scenario(small(), 0, tmp_path, "kernel", observers=[Boom()], figures=False)
    summary = json.loads((tmp_path / "summary.json").read_text(encoding="utf-8"))
    assert summary["status"] == "failed" and summary["error"] == "RuntimeError: boom"


def test_summary_is_replaced_atomically(tmp_path, monkeypatch):
    path = tmp_path / "summary.json"
    write_summary(path, {"status": "running"})

    def crash(*_args):
        raise OSError("disk gone at the worst moment")

    monkeypatch.setattr(output.os, "replace", crash)
    with pytest.raises(OSError):
        write_summary(path, {"status": "complete"})
    assert json.loads(path.read_text()) == {"status": "running"}  # the old one, whole
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temporary left


def test_metrics_csv_reaches_the_disk_every_simulated_second(tmp_path):
    path = tmp_path / "metrics.csv"
    csv = MetricsCsv(path)
    assert path.read_text().count("\n") == 1  # the header at once
    for k in range(60):
        t = round(k * SAMPLE_S, 9)
        csv.write(Sample(t, 0.5, 0.5, 1.0, 80, 1.0, 1, 1000, 0))
        text = path.read_text()
        assert text.endswith("\n")  # whole rows only
        on_disk = float(text.splitlines()[-1].split(",")[0]) if text.count("\n") > 1 else -1
        assert t - on_disk < LOSS_BOUND_S
    csv.close()
    assert len(read_metrics(path)["t_s"]) == 60


class TlogOnDisk:
    """At each sample, the time of the last tlog record on disk (flushed so far)."""

    def __init__(self, path: Path) -> None:
        self.path, self.lag_s = path, []

    def on_sample(self, snap) -> None:
        records = read_tlog(self.path) if self.path.stat().st_size else []
        last = records[-1][0] / 1e6 if records else -1.0
        if snap.t_s >= 1.0:
            self.lag_s.append(snap.t_s - last)

    def close(self) -> None:
        pass


def test_tlog_reaches_the_disk_every_simulated_second_even_when_quiet(tmp_path):
    """One vehicle at 10 Hz: a few hundred bytes a second, far less than a write buffer."""
    quiet = small("duration_s=5", "L=1", "M=20", "telemetry_hz=10", "control_period_s=0.1")
    tlog = tmp_path / "run.tlog"
    spy = TlogOnDisk(tlog)
    run_scenario(quiet, 0, tmp_path, "cosim", observers=[spy], tlog=tlog, figures=False)
    assert spy.lag_s and max(spy.lag_s) < LOSS_BOUND_S


# --- cosim repair on what is not a killed run -------------------------------------------------


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


def test_repair_refuses_what_is_not_a_run_or_a_recording(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    (tmp_path / "fake.rrd").write_text("hello")
    (tmp_path / "empty").mkdir()
    (tmp_path / "bad-json").mkdir()
    (tmp_path / "bad-json" / "summary.json").write_text("{")
    expect = {
        tmp_path / "missing": "no such file",
        tmp_path / "notes.txt": "not a run directory or a rerun recording",
        tmp_path / "fake.rrd": "not a run directory or a rerun recording",
        tmp_path / "empty": "not a run directory",
        tmp_path / "bad-json": "cannot be read as JSON",
    }
    for path, message in expect.items():
        line = one_line_error(cosim("repair", str(path)))
        assert line.startswith("cosim: error: repair: ") and message in line, line


def test_repair_leaves_a_clean_recording_alone(tmp_path):
    scenario = small()
    rrd = tmp_path / "run.rrd"
    observer = RerunObserver(rrd, scenario.params, cosim=False)
    run_scenario(scenario, 0, tmp_path, "kernel", observers=[observer], figures=False, rrd=rrd)
    data, stat = rrd.read_bytes(), rrd.stat()
    proc = cosim("repair", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert "fine" in proc.stdout and "'complete'; unchanged" in proc.stdout
    assert rrd.read_bytes() == data and rrd.stat().st_mtime_ns == stat.st_mtime_ns
    assert not rrd.with_name("run.rrd.cut").exists()


def test_repair_does_not_touch_a_run_that_is_still_going(tmp_path):
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", "cosim"])
    try:
        write_summary(tmp_path / "summary.json", {
            "status": "running", "pid": sleeper.pid, "host": os.uname().nodename,
        })  # fmt: skip
        line = one_line_error(cosim("repair", str(tmp_path)))
        assert f"still going (pid {sleeper.pid})" in line
    finally:
        sleeper.kill()
        sleeper.wait()
    proc = cosim("repair", str(tmp_path))
    assert proc.returncode == 0 and "running → killed (no samples)" in proc.stdout
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "killed"
