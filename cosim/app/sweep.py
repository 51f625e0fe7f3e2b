"""Seed sweeps: run one scenario over many seeds in parallel and summarise the finals.

    python -m cosim.sweep paper --seeds 0-9 [--set key=value …] [--mode cosim] [--workers 2]

Each seed is an independent process (the machine's cores in parallel); the table
reports per-seed final metrics, their medians and how many seeds end connected.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from typing import Any

from cosim.app.runner import MODES
from cosim.core.errors import ScenarioError
from scenarios import load

log = logging.getLogger(__name__)

FINAL_KEYS = ("coverage", "info_penetration", "fiedler", "components", "alive_maps")


def parse_seeds(text: str) -> list[int]:
    """'0-9' or '1,4,7' or '3' → a list of seeds."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.partition("-")
        seeds += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    return seeds


def run_one(spec: str, overrides: tuple[str, ...], mode: str, seed: int) -> dict[str, Any]:
    """Final metrics and wall time of one seed (runs in a worker process)."""
    scenario = load(spec, overrides)
    result = MODES[mode](scenario.params, seed, []).run(None, None)
    final = asdict(result.samples[-1])
    out = {"seed": seed, "wall_s": result.wall_s, **{k: final[k] for k in FINAL_KEYS}}
    if "radio_pdr" in result.stats:
        out["radio_pdr"] = result.stats["radio_pdr"]
    return out


def sweep(
    spec: str,
    seeds: list[int],
    overrides: tuple[str, ...] = (),
    mode: str = "kernel",
    workers: int = 2,
) -> dict[str, Any]:
    """Run every seed; return the rows and their summary (medians, connected count)."""
    load(spec, overrides)  # fail fast, in this process, on a bad scenario
    with ProcessPoolExecutor(max_workers=workers) as pool:
        rows = list(
            pool.map(run_one, *zip(*[(spec, overrides, mode, s) for s in seeds], strict=True))
        )
    return {
        "scenario": spec,
        "mode": mode,
        "overrides": list(overrides),
        "rows": rows,
        "median": summarise(rows),
    }


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians of the final metrics over the rows, how many end connected, how many rows."""
    summary = {k: statistics.median(r[k] for r in rows) for k in FINAL_KEYS if k != "components"}
    summary["connected_seeds"] = sum(r["components"] == 1 for r in rows)
    summary["seeds"] = len(rows)
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cosim.sweep", description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--mode", choices=sorted(MODES), default="kernel")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    args = ap.parse_args(argv)
    try:
        res = sweep(
            args.scenario, parse_seeds(args.seeds), tuple(args.overrides), args.mode, args.workers
        )
    except (ScenarioError, ValueError) as exc:
        sys.stderr.write(f"cosim sweep: error: {exc}\n")
        return 2
    if args.json:
        sys.stdout.write(json.dumps(res, indent=1) + "\n")
        return 0
    for r in res["rows"]:
        sys.stdout.write(
            "  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items())
            + "\n"
        )
    m = res["median"]
    sys.stdout.write(
        f"median over {m['seeds']} seeds: coverage {m['coverage']:.4f}, info penetration "
        f"{m['info_penetration']:.4f}, Fiedler {m['fiedler']:.4f}; connected at the end: "
        f"{m['connected_seeds']}/{m['seeds']}\n"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
