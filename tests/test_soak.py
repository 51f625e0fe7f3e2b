"""A short soak of `cosim serve`: its memory must not grow with simulated time.

`cosim serve paper` runs as fast as it can (a --speed it cannot keep up with) for a few
hundred simulated seconds with a tlog, the GCS link (a socket here reads it) and
pymavlink clients that come and go from new source ports, streaming setpoints. The
server's resident memory (VmRSS, /proc/PID/status) is sampled against its simulated
time (metrics.csv's last row); past the first `WARM_S` (start-up) the least-squares
slope must stay under `RSS_SLOPE_MAX_B_PER_S`. Before issue 24 the tlog writer kept
every served datagram in memory (+600–700 KB per simulated second with these outputs,
benchmarks/soak.md); the fixed server measures ≤ 1 KB. The longer, fuller soak is
benchmarks/bench_soak.py.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

import numpy as np

from tests.serve_client import Client, Server, Streamer, allocate_block

SIM_S = 400.0  # simulated seconds asked for
#: the test's own bound: it stops the server if still running by then (COSIM_SOAK_WALL_S
#: lengthens it, e.g. to soak a slower server long enough to judge it)
WALL_MAX_S = float(os.environ.get("COSIM_SOAK_WALL_S", "33"))
WARM_S = 20.0  # simulated seconds of start-up left out of the slope
#: simulated seconds the slope must span to be believed (the served paper with a tlog
#: runs ~2–3× real time on the 2-core VM: ~90 s simulated in the wall-clock bound)
MIN_SPAN_S = 30.0
#: the stated bound, between the fixed server (~0–1 KB/s) and the old writer (>100 KB/s),
#: with room for the allocator's noise over a short window
RSS_SLOPE_MAX_B_PER_S = 20_000.0
CLIENT_WALL_S = 2.0  # each client lives this long, then a new one (new source port)


def rss_b(pid: int) -> int:
    """VmRSS of a process in bytes (0 once gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def last_t_s(csv: Path) -> float:
    """t_s of metrics.csv's last whole row (NaN before any)."""
    try:
        with csv.open("rb") as fh:
            fh.seek(max(0, csv.stat().st_size - 4096))
            lines = fh.read().split(b"\n")[:-1]
    except OSError:
        return float("nan")
    rows = [r for r in lines if r[:1].isdigit()]
    return float(rows[-1].split(b",")[0]) if rows else float("nan")


def gcs_reader(port: int, stop: threading.Event) -> None:
    """A ground station that reads and forgets the server's GCS stream."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        s.settimeout(0.2)
        while not stop.is_set():
            try:
                s.recv(4096)
            except TimeoutError:
                continue


def clients(port: int, stop: threading.Event) -> None:
    """Clients that speak to vehicle 3 from a new source port, stream setpoints, go."""
    while not stop.is_set():
        with Client.speak_first(port) as c, Streamer(c, target=4, pos=(5.0, 5.0, -20.0)):
            stop.wait(CLIENT_WALL_S)


def test_served_memory_does_not_grow_with_simulated_time(tmp_path):
    """RSS slope per simulated second after start-up ≤ RSS_SLOPE_MAX_B_PER_S."""
    stop = threading.Event()
    # paper's 80 vehicles need more ports than a Server's block: one more block (of the
    # same grid, so the locks keep every test's blocks apart) for each kind of port
    vehicles, pushes, radios = (allocate_block() for _ in range(3))
    server = Server("paper", tmp_path, duration_s=SIM_S, speed=200.0, gcs=True, extra=(
        "--tlog", str(tmp_path / "run.tlog"),  # the last of a repeated flag wins:
        "--vehicle-base-port", str(vehicles), "--api-base-port", str(pushes),
        "--radio-base-port", str(radios),
    ))  # fmt: skip
    server.vehicle_base, server.api_base = vehicles, pushes
    threads = [threading.Thread(target=gcs_reader, args=(server.gcs_port, stop), daemon=True)]
    t_s, rss = [], []
    try:
        threads[0].start()
        server.wait_ready()
        threads.append(threading.Thread(target=clients, daemon=True,
                                        args=(server.vehicle_port(3), stop)))  # fmt: skip
        threads[1].start()
        csv, deadline = tmp_path / "run" / "metrics.csv", time.monotonic() + WALL_MAX_S
        while server.proc.poll() is None and time.monotonic() < deadline:
            now_s, now_b = last_t_s(csv), rss_b(server.proc.pid)
            if now_s >= WARM_S and now_b:
                t_s.append(now_s)
                rss.append(now_b)
            time.sleep(0.25)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=3)
        server.stop()
    span_s = t_s[-1] - t_s[0] if t_s else 0.0
    slope = float(np.polyfit(t_s, rss, 1)[0]) if len(t_s) >= 3 else float("nan")
    growth = f"{slope:.0f} B per simulated s over {span_s:.0f} s ({len(t_s)} samples)"
    print(f"RSS slope: {growth}; {rss[0] / 2**20:.1f} → {rss[-1] / 2**20:.1f} MiB" if rss else "")
    assert span_s >= MIN_SPAN_S, f"only {span_s:.0f} s simulated after warm-up\n{server.output()}"
    assert slope <= RSS_SLOPE_MAX_B_PER_S, f"served RSS grows {growth}"
    assert (tmp_path / "run.tlog").stat().st_size > 0
