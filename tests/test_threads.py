"""One run on several threads gives the same bytes as on one (issue 23).

The parallel copy of every `parallel_jit` loop against its serial copy (a whole run with
every call forced parallel, in process); `cosim run --threads 1, 2, 4` byte for byte
(metrics.csv, summary.json minus the machine's fields, the tlog) on a world past every
threshold; the MSD walk drawn in chunks is the one stream's draws; the choice between
the paths; the thread budget of sweeps; bad counts in one line.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import cosim
from cosim.app.run_threads import Threaded, threads_per_run, worker_threads
from cosim.core import threads
from cosim.core.errors import ScenarioError
from cosim.core.params import FailureEvent, Params
from cosim.mavlink.tlog import TlogWriter
from cosim.sim.engine import CoSimulation
from cosim.swarm import underlay
from tests.cli_process import ENV, ROOT

MACHINE = {"wall_time_s", "total_wall_time_s", "load_s", "steps_per_s", "realtime_factor",
           "started_at", "ended_at", "pid", "host", "peak_rss_bytes", "estimate", "tlog",
           "threads"}  # fmt: skip
#: past every loop's threshold: 600 MAPs (control law, frames, vehicles), 60 000 MSDs
#: (walk, matching)
BIG = ("L=600", "M=60000", "n_max=150", "duration_s=0.4", "init_pos_box_m=[-250.0, 250.0]")
SMALL = Params(M=3000, L=30, duration_s=0.6, init_pos_box_m=(-60.0, 60.0),
               failures=(FailureEvent(t_s=0.4, fraction=0.2),))  # fmt: skip


def _cosim_bytes(tmp_path, name: str) -> tuple[list, bytes]:
    """Samples and tlog bytes of SMALL, co-simulated in this process."""
    path = tmp_path / f"{name}.tlog"
    writer = TlogWriter(path)
    result = CoSimulation(SMALL, 3, [lambda t, _l, b, owner: writer.write(t, b, owner)]).run()
    writer.close()
    return result.samples, path.read_bytes()


def test_every_loop_forced_parallel_gives_the_serial_bytes(tmp_path):
    """A co-simulation whose every parallel loop (and the walk) takes its parallel copy
    on 2 threads: the same samples and the same tlog as all serial."""
    with threads.threads_set(1):
        serial = _cosim_bytes(tmp_path, "serial")
    with threads.threads_set(min(2, threads.most_threads())), threads.every_call_parallel():
        parallel = _cosim_bytes(tmp_path, "parallel")
    assert parallel[0] == serial[0]
    assert parallel[1] == serial[1] and len(serial[1]) > 10_000


def _run_cli(tmp_path, n: int) -> dict[str, bytes]:
    out = tmp_path / f"t{n}"
    env = {**ENV, "NUMBA_NUM_THREADS": "4"}  # 4 threads even on a 2-core machine
    argv = [sys.executable, "-m", "cosim", "run", "paper", *[a for s in BIG for a in ("--set", s)],
            "--threads", str(n), "--out", str(out), "--tlog", str(out / "run.tlog"),
            "--no-figures", "--quiet", "--force"]  # fmt: skip
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["threads"] == n
    kept = {k: v for k, v in summary.items() if k not in MACHINE}
    return {
        "metrics.csv": (out / "metrics.csv").read_bytes(),
        "summary.json": json.dumps(kept, sort_keys=True).encode(),
        "run.tlog": (out / "run.tlog").read_bytes(),
    }


def test_cli_threads_1_2_4_byte_identical(tmp_path):
    """`cosim run --threads N` for N = 1, 2, 4 on 600 MAPs and 60 000 MSDs."""
    outputs = {n: _run_cli(tmp_path, n) for n in (1, 2, 4)}
    for n in (2, 4):
        for name, data in outputs[1].items():
            assert outputs[n][name] == data, f"--threads {n}: {name} differs from --threads 1"


@pytest.mark.parametrize("n_threads", [2, 3])
def test_walk_in_chunks_is_the_one_stream(n_threads):
    """The walk drawn by chunks of MSDs (each from an advanced copy of the generator)
    equals one `rng.random` call, and leaves the generator where that call would."""
    if n_threads > threads.most_threads():
        pytest.skip(f"numba runs at most {threads.most_threads()} threads here")
    y = np.random.default_rng(1).normal(size=(underlay.PARALLEL_MSDS + 7, 2))
    serial = underlay.RandomWalk(0.3, np.random.default_rng(9))
    chunked = underlay.RandomWalk(0.3, np.random.default_rng(9))
    with threads.threads_set(1):
        a = serial.step(serial.step(y))
    with threads.threads_set(n_threads), threads.every_call_parallel():
        b = chunked.step(chunked.step(y))
    assert np.array_equal(a, b)
    assert serial.rng.random() == chunked.rng.random()


def test_chunk_bounds_cover_every_item_once():
    for n, parts in ((0, 2), (1, 2), (10, 3), (100_003, 4)):
        bounds = threads.chunk_bounds(n, parts)
        assert len(bounds) == parts and bounds[0][0] == 0 and bounds[-1][1] == n
        assert all(b0 == a1 for (_, a1), (b0, _) in itertools.pairwise(bounds))


def test_chooser_takes_the_faster_path_and_probes_the_other():
    c = threads.Chooser()
    c.warm = [True, True]  # (each path's first call is not counted: tested below)
    assert c.pick_parallel() is True
    c.record(True, 1e-3, 100)  # parallel: 10 µs per item
    assert c.pick_parallel() is False
    c.record(False, 1e-4, 100)  # serial: 1 µs per item, faster
    picks = []
    for _ in range(4000):  # parallel stays slower: tried after 32 calls, then 64, 128, …
        p = c.pick_parallel()
        picks.append(p)
        c.record(p, 1e-3 if p else 1e-4, 100)
    tries = [k for k, p in enumerate(picks) if p]
    assert 3 <= len(tries) <= 8, tries
    assert all(b - a >= 60 for a, b in itertools.pairwise(tries[1:])), tries
    c.cost = [1e-5, 1e-6]  # now parallel is faster: taken at the next try, then kept
    c.next_probe = c.calls + 1
    picks = []
    for _ in range(200):
        p = c.pick_parallel()
        picks.append(p)
        c.record(p, 1e-5 if p else 1e-3, 100)
    assert picks[0] is False and all(picks[1:60])  # the due try of serial, then parallel
    c.cost, c.interval = [1e-6, 1.1e-6], 512  # serial a little faster; a try of parallel
    c.next_probe = c.calls + 1
    assert c.pick_parallel() is True
    c.record(True, 1e-5, 100)  # wins: parallel from now on, tries of serial every 32 again
    assert c.pick_parallel() is True and c.interval == threads.Chooser.PROBE_EVERY
    fresh = threads.Chooser()
    order = []
    for _ in range(4):  # a first call of each path (a pool starting) is not counted
        p = fresh.pick_parallel()
        order.append(p)
        fresh.record(p, 1.0, 1)
    assert order == [True, True, False, False] and fresh.cost == [1.0, 1.0]


def test_below_the_threshold_or_on_one_thread_the_serial_copy_runs(monkeypatch):
    from cosim.swarm.law import control_heard

    calls = []
    monkeypatch.setattr(control_heard, "chooser", type("C", (), {
        "run": lambda self, n, s, p: calls.append(n)})())  # fmt: skip
    with threads.threads_set(1):
        assert not threads.wants_parallel(10**6, 10)
    with threads.threads_set(min(2, threads.most_threads())):
        assert threads.wants_parallel(10**6, 10) == (threads.threads() > 1)
        assert not threads.wants_parallel(9, 10)


def test_sweep_threads_never_oversubscribe(monkeypatch):
    monkeypatch.setattr("cosim.app.run_threads.available_cpus", lambda: 8)
    assert threads_per_run(2, None) == 4
    assert threads_per_run(3, None) == 2
    assert threads_per_run(16, None) == 1
    monkeypatch.setattr("cosim.app.run_threads.check_threads", lambda n: n)
    assert threads_per_run(2, 4) == 4
    with pytest.raises(ScenarioError, match=r"--threads 8 × --workers 2 = 16 threads on 8 CPUs"):
        threads_per_run(2, 8)
    assert threads_per_run(2, 8, force=True) == 8


def test_a_task_sets_its_threads_and_outside_dask_takes_every_cpu():
    seen = Threaded(threads.threads, 1)()
    assert seen == 1
    assert worker_threads() == threads.available_cpus()
    threads.set_threads(None)


def test_bad_thread_counts_one_line(tmp_path):
    cases = (("0", "--threads 0: must be a whole number ≥ 1"), ("999", "NUMBA_NUM_THREADS=999"),
             ("two", "'two': not a whole number"))  # fmt: skip
    for bad, needle in cases:
        proc = subprocess.run(
            [sys.executable, "-m", "cosim", "run", "paper", "--threads", bad, "--out",
             str(tmp_path / bad)], capture_output=True, text=True, env=ENV, cwd=ROOT,
            timeout=120,
        )  # fmt: skip
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, proc.stderr
        assert needle in lines[0] and "Traceback" not in proc.stderr, lines[0]
        assert not (tmp_path / bad).exists(), "nothing written before the refusal"
    with pytest.raises(ScenarioError, match="must be a whole number"):
        cosim.set_threads(0)


def test_sweep_refuses_more_threads_than_cpus(tmp_path):
    cpus = threads.available_cpus()
    proc = subprocess.run(
        [sys.executable, "-m", "cosim.sweep", "paper", "--seeds", "0-1", "--workers", "2",
         "--threads", str(cpus), "--set", "duration_s=0.2"],
        capture_output=True, text=True, env={**ENV, "NUMBA_NUM_THREADS": str(2 * cpus)},
        cwd=ROOT, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert f"× --workers 2 = {2 * cpus} threads on {cpus} CPUs" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_set_threads_in_the_api_and_the_default():
    assert cosim.set_threads(1) == 1 and threads.threads() == 1
    assert cosim.set_threads(None) == threads.default_threads()
    assert threads.default_threads() == min(len(os.sched_getaffinity(0)), threads.most_threads())


@pytest.mark.parametrize("parallel", [False, True])
def test_frames_packed_and_checked_in_blocks_match_pymavlink(parallel):
    """600 frames (more than two CRC blocks of 256): every checksum is pymavlink's, and
    every frame checks valid, serially and forced parallel."""
    from pymavlink.dialects.v20 import common as mav

    from cosim.mavlink.messages import LOCAL_POSITION

    n = 600
    with threads.threads_set(min(2, threads.most_threads())):
        ctx = threads.every_call_parallel() if parallel else threads.threads_set(1)
        with ctx:
            batch = LOCAL_POSITION.pack({"x": np.arange(n, dtype=float), "vy": 0.5}, sysid=7)
            parsed = LOCAL_POSITION.parse(batch)
    assert parsed.valid.all() and len(parsed.valid) == n
    reader = mav.MAVLink(None)
    msgs = reader.parse_buffer(bytes(batch.buf)) or []
    assert len(msgs) == n and reader.total_receive_errors == 0
    assert [m.x for m in msgs] == list(range(n))


def _pack_forced(n: int) -> int:
    """In a pool worker: a batch packed with every loop forced parallel (OpenMP used)."""
    from cosim.mavlink.messages import LOCAL_POSITION

    with threads.every_call_parallel():
        return len(LOCAL_POSITION.pack({"x": np.arange(float(n))}, sysid=1).buf)


def test_threaded_pool_workers_are_spawned_not_forked():
    """After this process used OpenMP (a parallel loop on 2 threads), a pool whose runs
    use threads still works: its workers are spawned — GNU OpenMP aborts a forked child
    that uses it after its parent did (`cosim.run`, then `cosim.run_sweep`)."""
    from cosim.app.sweep import process_pool

    if threads.most_threads() < 2:
        pytest.skip("one thread here")
    with threads.threads_set(2):
        expected = _pack_forced(3000)
        with process_pool(1, Threaded(_pack_forced, 2)) as pool:
            assert list(pool.map(Threaded(_pack_forced, 2), [3000, 3000])) == [expected] * 2
