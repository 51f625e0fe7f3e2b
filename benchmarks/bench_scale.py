"""Cost per simulated second against the swarm's size, kernel and co-simulation.

    python benchmarks/bench_scale.py [--sizes 80,320,1000,3000,10000] [--modes kernel,cosim]
                                     [--threads 1,2] [--repeat 3] [--out benchmarks/scale.md]

Each size is the paper's world with every length scaled by √(L/80) (as the built-in
`scale-1000` and `scale-10000`; `scaled_overrides`), with M MSDs from `MSDS`. Each
(L, mode) runs twice in a fresh process (`cosim run … --no-figures --quiet`): over the
transient's first `TRANSIENT_S` and over the whole duration; the loop's wall time comes
from summary.json, peak memory from the child's max RSS. Transient cost = wall(5 s) / 5 s;
formed-swarm cost = (wall(T) − wall(5 s)) / (T − 5 s). Best of --repeat. The last column
divides the cost by (M + L)·log₂ L, normalised to L = 80: it stays flat or falls when the
cost grows no faster than that. Each row runs with `--threads N` for every N of
--threads (BLAS stays single-threaded); speed-up = whole cost on 1 thread / on N, parallel
efficiency = speed-up / N. The last columns are the whole process (`/usr/bin/time`-like:
from fork to exit, what a user waits for) and its peak memory.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MSDS = {80: 2000, 320: 32_000, 1000: 100_000, 3000: 200_000, 10_000: 250_000}
DURATION_S = {80: 25.0, 320: 25.0, 1000: 25.0, 3000: 10.0, 10_000: 10.0}
TRANSIENT_S = 5.0
N_MAX = 120  # capacity L·N_max ≥ M at every size above 80


def scaled_overrides(L: int, M: int, duration_s: float) -> list[str]:
    """`--set` overrides of the paper scenario scaled to L MAPs (lengths × √(L/80))."""
    if L == 80:
        return [f"M={M}", f"duration_s={duration_s}"]
    s = math.sqrt(L / 80)

    def pts(values: list[tuple[float, float]], k: float) -> str:
        return "[" + ", ".join(f"[{round(a * k, 3)}, {round(b * k, 3)}]" for a, b in values) + "]"

    return [
        f"L={L}", f"M={M}", f"n_max={N_MAX}", f"duration_s={duration_s}",
        "msd_means_m=" + pts([(50.0, 20.0), (0.0, -50.0), (-40.0, 40.0)], s),
        "msd_vars_m2=" + pts([(200.0, 100.0), (500.0, 200.0), (150.0, 300.0)], s * s),
        "group_goals_m=" + pts([(80.0, 60.0), (20.0, -90.0), (-90.0, 10.0)], s),
        f"init_pos_box_m=[{round(-100 * s, 3)}, {round(100 * s, 3)}]",
    ]  # fmt: skip


def run_once(L: int, mode: str, duration_s: float, threads: int) -> tuple[float, float, float]:
    """(loop wall time [s], whole process [s], peak RSS [MiB]) of one fresh `cosim run`."""
    with tempfile.TemporaryDirectory() as tmp:
        sets = [a for o in scaled_overrides(L, MSDS[L], duration_s) for a in ("--set", o)]
        cmd = [sys.executable, "-m", "cosim", "run", "paper", "--mode", mode, "--no-figures",
               "--quiet", "--out", tmp, "--threads", str(threads), *sets]  # fmt: skip
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd)
        _, status, usage = os.wait4(proc.pid, 0)  # this child's own rusage
        whole_s = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            raise SystemExit(f"bench_scale: {' '.join(cmd)} exited {proc.returncode}")
        summary = json.loads((Path(tmp) / "summary.json").read_text())
        peak_b = summary.get("peak_rss_bytes") or usage.ru_maxrss * 1024  # ru_maxrss: KiB
        return summary["wall_time_s"], whole_s, peak_b / 2**20


def measure(L: int, mode: str, repeat: int, threads: int = 1) -> dict[str, float]:
    """Best-of-repeat transient and formed costs [wall s per simulated s], the whole
    process's best time and the peak memory, on `threads` threads."""
    T = DURATION_S[L]
    short = [run_once(L, mode, TRANSIENT_S, threads) for _ in range(repeat)]
    full = [run_once(L, mode, T, threads) for _ in range(repeat)]
    w5, wT = min(r[0] for r in short), min(r[0] for r in full)
    return {"L": L, "M": MSDS[L], "mode": mode, "threads": threads, "T": T,
            "transient": w5 / TRANSIENT_S, "formed": max(wT - w5, 0.0) / (T - TRANSIENT_S),
            "whole": wT / T, "rt_factor": T / wT, "process_s": min(r[1] for r in full),
            "peak_mib": max(r[2] for r in full)}  # fmt: skip


def table(rows: list[dict[str, float]]) -> str:
    """Markdown table; `norm` = whole cost / ((M + L)·log₂ L), relative to L = 80's (same
    mode and threads); speed-up and efficiency against 1 thread at the same L and mode."""
    base, one = {}, {}
    for r in rows:
        r["per_n"] = r["whole"] / ((r["M"] + r["L"]) * math.log2(r["L"]))
        base.setdefault((r["mode"], r["threads"]), r["per_n"])
        if r["threads"] == 1:
            one[(r["L"], r["mode"])] = r["whole"]
    cols = ("L", "M", "mode", "threads", "T [s]", "transient [s/s]", "formed [s/s]",
            "whole [s/s]", "× real time", "speed-up", "efficiency", "process [s]",
            "peak RSS [MiB]", "cost / ((M+L)·log L), rel.")  # fmt: skip
    head = "| " + " | ".join(cols) + " |\n|" + "---|" * len(cols)
    lines = [head]
    for r in rows:
        ref = one.get((r["L"], r["mode"]))
        up = f"{ref / r['whole']:.2f}" if ref else "—"
        eff = f"{ref / r['whole'] / r['threads']:.2f}" if ref else "—"
        lines.append(f"| {r['L']} | {r['M']} | {r['mode']} | {r['threads']} | {r['T']:g} | "
                     f"{r['transient']:.3f} | {r['formed']:.3f} | {r['whole']:.3f} | "
                     f"{r['rt_factor']:.2f} | {up} | {eff} | {r['process_s']:.1f} | "
                     f"{r['peak_mib']:.0f} | "
                     f"{r['per_n'] / base[(r['mode'], r['threads'])]:.2f} |")  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="80,320,1000,3000,10000")
    ap.add_argument("--modes", default="kernel,cosim")
    ap.add_argument("--threads", default="1,2", help="thread counts, e.g. 1,2")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args()
    rows = []
    for L in (int(x) for x in args.sizes.split(",")):
        for mode in args.modes.split(","):
            for n in (int(x) for x in args.threads.split(",")):
                rows.append(measure(L, mode, args.repeat, n))
                print(f"L={L} {mode} threads={n}: {rows[-1]}", file=sys.stderr, flush=True)
    text = f"{platform.processor() or platform.machine()}, Python {platform.python_version()}\n\n"
    text += table(rows) + "\n"
    sys.stdout.write(text)
    if args.out:
        args.out.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
