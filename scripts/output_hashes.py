"""Hash the outputs a refactor must leave byte-identical, so before and after can be compared.

Runs `cosim run` for the reference cases and prints one md5 per output: metrics.csv, the tlog,
and summary.json without its wall-clock and machine fields. Usage:
    python scripts/output_hashes.py [--out DIR] [--json FILE]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
from pathlib import Path

CASES = (
    ("paper", "cosim", 0),
    ("paper", "cosim", 5),
    ("paper-failure-20", "cosim", 3),
    ("paper", "kernel", 3),
)
# Fields that depend on the wall clock, the process or the machine, not on the simulation.
MACHINE_FIELDS = (
    "wall_time_s",
    "total_wall_time_s",
    "load_s",
    "steps_per_s",
    "realtime_factor",
    "started_at",
    "ended_at",
    "pid",
    "host",
    "peak_rss_bytes",
    "estimate",
    "tlog",
)


def md5(data: bytes) -> str:
    """The hex md5 of some bytes."""
    return hashlib.md5(data).hexdigest()


def summary_digest(path: Path) -> str:
    """md5 of summary.json without the fields that vary between identical runs."""
    summary = json.loads(path.read_text())
    for field in MACHINE_FIELDS:
        summary.pop(field, None)
    return md5(json.dumps(summary, sort_keys=True).encode())


def run_case(out: Path, scenario: str, mode: str, seed: int) -> dict[str, str]:
    """Run one case through the CLI and hash what it wrote."""
    case_dir = out / f"{scenario}-{mode}-{seed}"
    tlog = case_dir / "run.tlog"
    cmd = [
        sys.executable,
        "-m",
        "cosim",
        "run",
        scenario,
        "--mode",
        mode,
        "--seed",
        str(seed),
        "--out",
        str(case_dir),
        "--no-figures",
    ]
    if mode == "cosim":  # the kernel has no MAVLink, hence no tlog
        cmd += ["--tlog", str(tlog)]
    subprocess.run(cmd, check=True, capture_output=True)
    digests = {
        "metrics.csv": md5((case_dir / "metrics.csv").read_bytes()),
        "summary.json": summary_digest(case_dir / "summary.json"),
    }
    if tlog.exists():
        digests["tlog"] = md5(tlog.read_bytes())
    return digests


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/hashes"), help="run directory")
    parser.add_argument("--json", type=Path, help="also write the hashes to this file")
    args = parser.parse_args()
    table = {f"{s} {m} seed {seed}": run_case(args.out, s, m, seed) for s, m, seed in CASES}
    for case, digests in table.items():
        for name, digest in digests.items():
            sys.stdout.write(f"{case:28s} {name:13s} {digest}\n")
    if args.json:
        args.json.write_text(json.dumps(table, indent=1) + "\n")


if __name__ == "__main__":
    main()
