"""Benchmark: the runner's memory estimate against the peak RSS each run really reaches.

Run as ``.venv/bin/python benchmarks/bench_memory.py [--quick] [--only NAME…]``. Each case
is one `cosim run` in a subprocess; its peak RSS comes from `os.wait4` (the kernel's
accounting of that child alone), its estimate from the summary.json it wrote
(`estimate.memory_bytes`, `cosim.app.runner.estimate_resources`). Prints one line per
case: peak, estimate, estimate / peak, wall time (whole process) and its estimate
(`estimate.work_s`: the computation, without start-up). Measured on a 2-core VM: the
memory estimate within 0.93–1.24× of the peak in every case; the time within ~3×.
About 4 min for all cases (--quick: the two small ones, ~10 s).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: name → `cosim run` arguments after the scenario: `paper`, unless the first names
#: another (every case writes to its own --out)
CASES: dict[str, list[str]] = {
    "paper": [],
    "paper-kernel": ["--mode", "kernel"],
    "M=3e5": ["--set", "M=300000", "--set", "duration_s=3", "--no-figures"],
    "M=1e6": ["--set", "M=1000000", "--set", "duration_s=3", "--no-figures"],
    "M=5e5-10s": ["--set", "M=500000", "--set", "duration_s=10", "--no-figures"],
    "M=1e6-kernel": ["--mode", "kernel", "--set", "M=1000000", "--set", "duration_s=2",
                     "--no-figures"],
    "M=1e6-figures": ["--set", "M=1000000", "--set", "duration_s=3"],
    "M=1e6-rrd": ["--set", "M=1000000", "--set", "duration_s=4", "--no-figures", "--rrd", "RRD"],
    "L=1000": ["--set", "L=1000", "--set", "duration_s=1", "--no-figures"],
    "L=3000": ["--set", "L=3000", "--set", "duration_s=0.3", "--no-figures"],
    "L=6000-kernel": ["--mode", "kernel", "--set", "L=6000", "--set", "duration_s=0.2",
                      "--no-figures"],
    "scale-1000": ["scale-1000", "--set", "duration_s=5", "--no-figures"],
    "scale-1000-kernel": ["scale-1000", "--mode", "kernel", "--set", "duration_s=5",
                          "--no-figures"],
    "scale-10000": ["scale-10000", "--set", "duration_s=3", "--no-figures"],
    "scale-10000-kernel": ["scale-10000", "--mode", "kernel", "--set", "duration_s=3",
                           "--no-figures"],
    "scale-1000-rrd": ["scale-1000", "--set", "duration_s=5", "--no-figures", "--rrd", "RRD"],
}  # fmt: skip
QUICK = ("paper", "M=3e5")


def measure(args: list[str], out: Path) -> tuple[float, float, float, float]:
    """(peak RSS, its estimate, wall seconds, their estimate) of `cosim run [SCENARIO] ARGS`."""
    args = [str(out.with_suffix(".rrd")) if a == "RRD" else a for a in args]
    named = bool(args) and not args[0].startswith("-")
    scenario, args = (args[0], args[1:]) if named else ("paper", args)
    cmd = [sys.executable, "-m", "cosim", "run", scenario, *args, "--out", str(out), "--quiet"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode() if proc.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {err.strip()}")
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    est = summary["estimate"]
    peak = float(summary.get("peak_rss_bytes") or usage.ru_maxrss * 1024.0)
    return peak, float(est["memory_bytes"]), wall, float(est["work_s"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the two small cases")
    ap.add_argument("--only", nargs="*", default=None, help="case names")
    opts = ap.parse_args()
    names = opts.only or (list(QUICK) if opts.quick else list(CASES))
    print(f"{'case':15s} {'peak RSS':>10s} {'estimate':>10s} {'est/peak':>8s} {'wall':>7s} "
          f"{'estimate':>8s}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            peak, est, wall, work = measure(CASES[name], Path(tmp) / name.replace("=", ""))
            print(f"{name:15s} {peak / 1e6:8.0f}MB {est / 1e6:8.0f}MB {est / peak:8.2f} "
                  f"{wall:6.1f}s {work:7.1f}s", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
