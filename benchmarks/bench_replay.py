"""Benchmark: `cosim replay` of a recorded tlog — wall time per phase and peak RSS.

Run as ``.venv/bin/python benchmarks/bench_replay.py TLOG [--rrd FILE]``, e.g. on the
tlogs of ``python -m cosim run scale-10000 --no-figures --set duration_s=3.0 --tlog
/tmp/r10k/run.tlog --out /tmp/r10k`` (10 000 MAPs, 40 network files). Prints the time
of reading, of the timeline (telemetry, beacons, per-link delivery), of the frames and
of the recording, and the process's peak resident memory after each.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import cosim.app  # noqa: F401  (single-threaded BLAS, as the CLI)
from cosim.mavlink.tlog_networks import scan_networks
from cosim.observe.recorder import TopologyRecorder
from cosim.observe.replay import SERIES, frames, replay_params
from cosim.observe.timeline import telemetry_timeline


def peak_mb() -> float:
    """Peak resident memory of this process so far [MB]."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tlog", type=Path)
    ap.add_argument("--rrd", type=Path, default=None)
    args = ap.parse_args()
    rrd = args.rrd or Path(tempfile.mkdtemp()) / "replay.rrd"
    params = replay_params([])
    t0 = time.perf_counter()

    def lap(name: str) -> None:
        print(f"{name:10s} {time.perf_counter() - t0:7.2f} s  peak {peak_mb():6.0f} MB", flush=True)

    rec, _ = scan_networks([args.tlog])
    lap("read")
    tl = telemetry_timeline(rec, 0.1)
    lap("timeline")
    fr = frames(tl, params)
    lap("frames")
    recorder = TopologyRecorder(params, rrd, series=SERIES, flush_every=100, msds=False)
    for f in fr:
        recorder.add(f)
    recorder.close()
    lap("recording")
    print(f"{len(tl.maps)} MAPs, {len(fr)} samples, {len(rec.t_us)} frames -> {rrd}")


if __name__ == "__main__":
    main()
