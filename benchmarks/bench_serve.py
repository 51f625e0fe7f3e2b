"""`cosim serve` speed: CPU share at a given speed, and the highest speed it keeps up at.

    python benchmarks/bench_serve.py [--scenario paper] [--wall-s 6] [--speeds 1 5 10 20 40]

Each speed runs the served swarm (PX4 layer, UDP sockets on loopback, streams to the
push and GCS ports; no client attached unless --client) for about --wall-s seconds of
wall time, and reports the process's CPU time per wall second and the largest lag
behind speed × wall time. "Keeps up" means the lag stayed under 0.25 s × speed. With
--client a pymavlink client listens on vehicle 7's push port and streams setpoints to
it at 20 Hz (a takeover), as a MAVSDK offboard script would.
"""

from __future__ import annotations

import argparse
import platform
import threading
import time

import cosim.app  # noqa: F401  (single-threaded BLAS, as the CLI)
from cosim.app.warmup import warm_up
from cosim.live.served import LAG_WARN_S, Served, ServeOptions
from cosim.scenarios import load


def client(stop: threading.Event, port: int) -> None:
    """Listen on a push port and stream 20 Hz position setpoints to that vehicle."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    if conn.wait_heartbeat(timeout=5) is None:
        return
    while not stop.is_set():
        conn.mav.set_position_target_local_ned_send(
            0, conn.target_system, 1, 1, 0x9F8, 10.0, 10.0, -20.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
        while conn.recv_match(blocking=False) is not None:
            pass
        time.sleep(0.05)
    conn.close()


def run(scenario: str, speed: float, wall_s: float, with_client: bool) -> tuple[float, float]:
    """(CPU seconds per wall second, largest lag [sim s]) of one served run."""
    params = load(scenario, [f"duration_s={wall_s * speed}"]).params
    served = Served(
        params,
        0,
        [],
        ServeOptions(
            speed=speed,
            vehicle_base_port=45540,
            api_base_port=44540,
            gcs=("127.0.0.1", 44999),
            radio_base_port=46540,  # away from the defaults: a served run may be up alongside
        ),
    )
    stop = threading.Event()
    thread = threading.Thread(target=client, args=(stop, 44547), daemon=True)
    if with_client:
        thread.start()
    cpu0, wall0 = time.process_time(), time.monotonic()
    served.run(None, None)
    cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    stop.set()
    if with_client:
        thread.join(timeout=2)
    return cpu / wall, served.max_lag_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--wall-s", type=float, default=6.0)
    ap.add_argument("--speeds", type=float, nargs="+", default=[1, 5, 10, 20, 40])
    ap.add_argument("--client", action="store_true", help="attach a setpoint-streaming client")
    args = ap.parse_args()
    warm_up()
    print(
        f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}"
    )
    best = 0.0
    for speed in args.speeds:
        share, lag = run(args.scenario, speed, args.wall_s, args.client)
        keeps = lag < LAG_WARN_S * max(speed, 1.0)
        best = speed if keeps else best
        print(
            f"speed {speed:5g}x: {100 * share:5.1f} % of one core, largest lag {lag:6.3f} s"
            f"{'' if keeps else '  (falls behind)'}"
        )
    print(f"highest speed kept up: {best:g}x" + (" (client attached)" if args.client else ""))


if __name__ == "__main__":
    main()
