"""`cosim serve` soak: does a long session's memory, descriptors, peers and lag stay flat?

    python benchmarks/bench_soak.py [--speed 30] [--sim-s 3600] [--no-tlog] [--no-rrd]
                                    [--no-gcs] [--no-client] [--sample-wall-s 2]

Starts `python -m cosim serve paper` as a subprocess on private loopback ports, as fast as
it keeps up (`--speed`), for `--sim-s` simulated seconds (or `--wall-s` of wall time),
with a tlog, a rerun recording and the GCS link (a socket here drains it) unless told
otherwise. A pymavlink client
connects to vehicle 7 from a new source port, streams position setpoints at 20 Hz and
disappears, once every `--client-period-s` simulated seconds. Every `--sample-wall-s` of
wall time it samples the server's resident memory (VmRSS in /proc/PID/status), open
descriptors (/proc/PID/fd), learned peers per vehicle (the server's "new peer" and "forgot
peer" log lines; it runs with -v), simulated time (metrics.csv's last row), lag (speed ×
wall time since the first sample − simulated time) and the output files' sizes.

At the end it prints each quantity's least-squares slope per simulated second over the
samples after the first simulated minute (start-up, caches and the numba code loading are
excluded), and the targets: RSS ≤ 1 KB per simulated second, descriptors and peers flat,
lag bounded. `--json FILE` also writes the samples and slopes.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cosim.testing import free_base_ports

log = logging.getLogger("bench_soak")

REPO = Path(__file__).resolve().parents[1]
WARM_S = 60.0  # simulated seconds left out of the slopes (start-up)
RSS_TARGET_B_PER_S = 1024.0
CLIENT_VEHICLE = 7
SETPOINT_HZ = 20.0
EXIT_TERMINATED = 143  # cosim's exit code after SIGTERM (outputs closed)
PEER_RE = re.compile(r"vehicle (\d+): (new|forgot) peer")


@dataclass
class Point:
    """One sample of the server process."""

    wall_s: float
    sim_s: float
    rss_b: int
    fds: int
    peers_max: int  # learned peers of the vehicle that has most
    lag_s: float
    tlog_b: int
    rrd_b: int
    csv_b: int


def proc_rss_b(pid: int) -> int:
    """VmRSS of a process in bytes (0 once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def proc_fds(pid: int) -> int:
    """Open descriptors of a process (0 once it is gone)."""
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return 0


def last_t_s(csv_path: Path) -> float:
    """t_s of metrics.csv's last whole row (NaN before the first)."""
    try:
        with csv_path.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 4096))
            lines = fh.read().split(b"\n")
    except OSError:
        return float("nan")
    rows = [line for line in lines[:-1] if line and not line.startswith(b"t_s")]
    return float(rows[-1].split(b",")[0]) if rows else float("nan")


class PeerCount:
    """Learned peers per vehicle, from the server's log lines (read incrementally)."""

    def __init__(self, path: Path) -> None:
        self.path, self.offset = path, 0
        self.count: dict[int, int] = defaultdict(int)

    def most(self) -> int:
        """Read what was logged since the last call; the largest table's size."""
        try:
            with self.path.open("rb") as fh:
                fh.seek(self.offset)
                data = fh.read()
        except OSError:
            return 0
        end = data.rfind(b"\n") + 1
        self.offset += end
        for m in PEER_RE.finditer(data[:end].decode(errors="replace")):
            self.count[int(m.group(1))] += 1 if m.group(2) == "new" else -1
        return max(self.count.values(), default=0)


def size_b(path: Path | None) -> int:
    """Size of a file, 0 if absent."""
    try:
        return path.stat().st_size if path is not None else 0
    except OSError:
        return 0


def drain(sock: socket.socket, stop: threading.Event) -> None:
    """Read and forget what arrives on the GCS port (a listening ground station)."""
    sock.settimeout(0.2)
    while not stop.is_set():
        try:
            sock.recv(4096)
        except TimeoutError:
            continue
        except OSError:
            return


def client_loop(port: int, stop: threading.Event, period_wall_s: float) -> None:
    """Connect to a vehicle from a new source port, stream setpoints, disappear; repeat."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    while not stop.is_set():
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                          source_component=190)  # fmt: skip
        end = time.monotonic() + period_wall_s
        while not stop.is_set() and time.monotonic() < end:
            conn.mav.heartbeat_send(6, 8, 0, 0, 0)
            conn.mav.set_position_target_local_ned_send(
                0, CLIENT_VEHICLE + 1, 1, 1, 0x9F8, 10.0, 10.0, -20.0, 0, 0, 0, 0, 0, 0, 0, 0
            )
            while conn.recv_match(blocking=False) is not None:
                pass
            time.sleep(1.0 / SETPOINT_HZ)
        conn.close()  # gone: the next one comes from another source port


def slope(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope of y over x (NaN with fewer than 3 points)."""
    if len(x) < 3:
        return float("nan")
    return float(np.polyfit(x, y, 1)[0])


def server_command(args, base: int, out: Path) -> list[str]:
    """The `cosim serve` command line of this soak."""
    cmd = [
        sys.executable, "-m", "cosim", "-v", "serve", args.scenario,
        "--speed", repr(args.speed), "--duration-s", repr(args.sim_s),
        "--vehicle-base-port", str(base), "--api-base-port", str(base + 100),
        "--radio-base-port", str(base + 200),
        "--gcs", "none" if args.no_gcs else f"127.0.0.1:{base + 300}",
        "--out", str(out / "run"), "--no-figures",
    ]  # fmt: skip
    if not args.no_tlog:
        cmd += ["--tlog", str(out / "run.tlog")]
    if not args.no_rrd:
        cmd += ["--rrd", str(out / "run.rrd")]
    if args.rrd_period_s is not None:
        cmd += ["--rrd-period-s", repr(args.rrd_period_s)]
    return cmd


def soak(args) -> list[Point]:
    """Run the server and sample it until it ends; the samples."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = free_base_ports(310, kinds=1)[0]  # the block every port below is offset in
    stop = threading.Event()
    threads = []
    gcs = None
    if not args.no_gcs:
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs.bind(("127.0.0.1", base + 300))
        threads.append(threading.Thread(target=drain, args=(gcs, stop), daemon=True))
    stderr_path = out / "stderr.txt"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    with stderr_path.open("wb") as err:
        proc = subprocess.Popen(server_command(args, base, out), cwd=REPO, env=env,
                                stdout=subprocess.DEVNULL, stderr=err,
                                stdin=subprocess.DEVNULL)  # fmt: skip
    if not args.no_client:
        period_wall_s = args.client_period_s / args.speed
        threads.append(
            threading.Thread(
                target=client_loop, daemon=True, args=(base + CLIENT_VEHICLE, stop, period_wall_s)
            )
        )
    for t in threads:
        t.start()
    csv_path, peers = out / "run" / "metrics.csv", PeerCount(stderr_path)
    points: list[Point] = []
    t0, stopped = None, False
    stop_at = time.monotonic() + args.wall_s if args.wall_s else float("inf")
    try:
        while proc.poll() is None:
            if time.monotonic() >= stop_at:  # SIGTERM: SIGINT may be ignored (`cmd &`)
                proc.send_signal(signal.SIGTERM)
                stopped = True
                break
            time.sleep(args.sample_wall_s)
            sim_s = last_t_s(csv_path)
            if np.isnan(sim_s):
                continue
            now = time.monotonic()
            t0 = now - sim_s / args.speed if t0 is None else t0
            rss_b, fds = proc_rss_b(proc.pid), proc_fds(proc.pid)
            if not rss_b or proc.poll() is not None:
                break  # gone (or going) meanwhile: not a sample of the running server
            points.append(Point(
                now - t0, sim_s, rss_b, fds, peers.most(), args.speed * (now - t0) - sim_s,
                size_b(out / "run.tlog"), size_b(out / "run.rrd"), size_b(csv_path),
            ))  # fmt: skip
            log.info("%s", points[-1])
    except KeyboardInterrupt:
        proc.send_signal(signal.SIGTERM)
        stopped = True
    finally:
        stop.set()
        rc = proc.wait(timeout=60)
        for t in threads:
            t.join(timeout=2)
        if gcs is not None:
            gcs.close()
    if rc != 0 and not (stopped and rc == EXIT_TERMINATED):
        sys.stderr.write(stderr_path.read_text(errors="replace")[-3000:])
        raise SystemExit(f"bench_soak: the server exited with {rc}")
    return points


def report(points: list[Point], args) -> dict[str, float]:
    """Slopes per simulated second after the first minute, printed with the targets."""
    end_s = max((p.sim_s for p in points), default=0.0)  # at the end: closing, not running
    late = [p for p in points if WARM_S <= p.sim_s < end_s]
    x = np.array([p.sim_s for p in late])
    slopes = {
        name: slope(x, np.array([getattr(p, name) for p in late], dtype=float))
        for name in ("rss_b", "fds", "peers_max", "lag_s", "tlog_b", "rrd_b", "csv_b")
    }
    lag_max = max((p.lag_s for p in points), default=float("nan"))
    sim_end = points[-1].sim_s if points else 0.0
    print(f"soak: {args.scenario} at {args.speed:g}x, {sim_end:.0f} s simulated, "
          f"{len(points)} samples ({len(late)} after {WARM_S:g} s)")  # fmt: skip
    rss_ok = slopes["rss_b"] <= RSS_TARGET_B_PER_S
    first_mib, last_mib = (late[k].rss_b / 2**20 if late else 0.0 for k in (0, -1))
    print(
        f"  RSS        {slopes['rss_b']:10.1f} B per simulated s   (target ≤ "
        f"{RSS_TARGET_B_PER_S:.0f}: {'ok' if rss_ok else 'OVER'}); "
        f"{first_mib:.1f} → {last_mib:.1f} MiB"
    )
    print(
        f"  descriptors {slopes['fds']:9.5f} per simulated s   "
        f"({min(p.fds for p in late)}–{max(p.fds for p in late)})"
        if late
        else ""
    )
    print(
        f"  peers      {slopes['peers_max']:10.5f} per simulated s   "
        f"(most on a vehicle: {max((p.peers_max for p in points), default=0)})"
    )
    print(f"  lag        {slopes['lag_s']:10.5f} s per simulated s   (largest {lag_max:.2f} s)")
    for name, key in (("tlog", "tlog_b"), ("rrd", "rrd_b"), ("metrics.csv", "csv_b")):
        print(
            f"  {name:11s}{slopes[key]:10.1f} B per simulated s   "
            f"({slopes[key] * 3600 / 2**20:.1f} MiB per simulated hour)"
        )
    return {**slopes, "lag_max_s": lag_max, "sim_s": sim_end}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--speed", type=float, default=30.0, help="factor of real time")
    ap.add_argument("--sim-s", type=float, default=3600.0, help="simulated seconds")
    ap.add_argument(
        "--wall-s",
        type=float,
        default=None,
        help="stop the server (SIGTERM) after this much wall time",
    )
    ap.add_argument("--sample-wall-s", type=float, default=2.0, help="wall s between samples")
    ap.add_argument(
        "--client-period-s",
        type=float,
        default=30.0,
        help="simulated s each client lives before the next one (new port)",
    )
    ap.add_argument("--rrd-period-s", type=float, default=None, help="passed to cosim serve")
    ap.add_argument("--no-tlog", action="store_true")
    ap.add_argument("--no-rrd", action="store_true")
    ap.add_argument("--no-gcs", action="store_true")
    ap.add_argument("--no-client", action="store_true")
    ap.add_argument("--out", default="out/bench-soak", help="where the server writes")
    ap.add_argument("--json", type=Path, default=None, help="also write samples and slopes")
    ap.add_argument(
        "--report",
        type=Path,
        default=None,
        metavar="JSON",
        help="print the slopes of the samples a --json file holds; run nothing",
    )
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="bench_soak: %(message)s")
    if args.report is not None:
        saved = json.loads(args.report.read_text())
        args.scenario, args.speed = saved["args"]["scenario"], saved["args"]["speed"]
        report([Point(**p) for p in saved["points"] if p["rss_b"] > 0], args)
        return
    points = soak(args)
    slopes = report(points, args)
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {
                    "args": vars(args) | {"json": str(args.json)},
                    "slopes": slopes,
                    "points": [asdict(p) for p in points],
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
