"""Start-up and whole-process times, as a user waits for them: `cosim --help`,
`import cosim`, and a whole `cosim run paper` (co-simulation) process.

    python benchmarks/bench_startup.py [--repeat 7] [--runs 3] [--root DIR]

Each figure is the best of `--repeat` (`--runs` for the paper run) fresh processes, with
`python -m cosim` started in DIR (default: this checkout), so another checkout of the
project (e.g. an older commit in a git worktree, its numba cache warmed) can be timed
with the same interpreter for a before/after comparison.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
log = logging.getLogger("bench_startup")


def best_wall_s(cmd: list[str], cwd: Path, repeat: int) -> float:
    """The shortest wall time of `repeat` runs of cmd (each a fresh process)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=cwd, env=ENV, check=True, capture_output=True)
        best = min(best, time.perf_counter() - t0)
    return best


def paper_run(cwd: Path, runs: int) -> dict[str, float]:
    """Whole-process wall time of `cosim run paper` (cosim, seed 0, no figures) and what
    its summary says of the loop (best of `runs`)."""
    best: dict[str, float] = {}
    for _ in range(runs):
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            cmd = [sys.executable, "-m", "cosim", "run", "paper", "--out", out, "--no-figures",
                   "--quiet"]  # fmt: skip
            subprocess.run(cmd, cwd=cwd, env=ENV, check=True, capture_output=True)
            wall = time.perf_counter() - t0
            summary = json.loads((Path(out) / "summary.json").read_text())
        if not best or wall < best["process_s"]:
            best = {
                "process_s": wall,
                "loop_s": summary["wall_time_s"],
                "load_s": summary["load_s"],
                "loop_realtime_factor": summary["realtime_factor"],
                "process_realtime_factor": summary["parameters"]["duration_s"] / wall,
            }
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7, help="processes per start-up figure")
    parser.add_argument("--runs", type=int, default=3, help="paper runs (best of)")
    parser.add_argument("--root", type=Path, default=ROOT, help="checkout to time")
    args = parser.parse_args()
    py, root, n = sys.executable, args.root, args.repeat
    rows = {
        "python -c pass": best_wall_s([py, "-c", "pass"], root, n),
        "import cosim": best_wall_s([py, "-c", "import cosim"], root, n),
        "python -m cosim --help": best_wall_s([py, "-m", "cosim", "--help"], root, n),
    }
    script = Path(py).with_name("cosim")
    if args.root == ROOT and script.exists():
        rows["cosim --help"] = best_wall_s([str(script), "--help"], args.root, args.repeat)
    for name, wall in rows.items():
        sys.stdout.write(f"{name:28s} {wall:7.3f} s\n")
    paper = paper_run(args.root, args.runs)
    sys.stdout.write(
        f"{'cosim run paper (process)':28s} {paper['process_s']:7.3f} s  "
        f"({paper['process_realtime_factor']:.1f}x real time; loop {paper['loop_s']:.3f} s, "
        f"{paper['loop_realtime_factor']:.1f}x; loading compiled code {paper['load_s']:.2f} s)\n"
    )


if __name__ == "__main__":
    main()
