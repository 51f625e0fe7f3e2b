"""What the consensus centres cost and buy: centre error over time, epochs, bytes.

    python benchmarks/bench_consensus.py [--seeds 5] [--workers 2]
                                         [--out benchmarks/consensus.md]
                                         [--figure docs/img/consensus-center-error.png]

Co-simulated (bump radio, autopilot vehicles), 25 s, seeds 0..N−1:

- arms: `paper` (ground centres), `paper-consensus`, `paper-ground-outage` (group-drift
  MSDs, the ground station lost at 10 s) and the same with `centers = "consensus"`;
- an epoch sweep of `paper-consensus` (consensus_epoch_s 1, 2, 3, 5, 8): how the number
  of push-sum rounds an epoch trades agreement against tracking.

Per arm: mean over seeds of the mean coverage, the final centre error and disagreement,
the consensus bytes on the air per second, and the wall time of one run. The figure is
seed 0's centre error (mean over MAPs) against time, one line per arm.
"""

from __future__ import annotations

import argparse
import logging
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

log = logging.getLogger("bench_consensus")

ARMS = {
    "ground (paper)": ("paper", []),
    "consensus (paper-consensus)": ("paper-consensus", []),
    "ground, outage at 10 s (paper-ground-outage)": ("paper-ground-outage", []),
    "consensus, group drift": ("paper-ground-outage", ['centers="consensus"']),
}
#: the outage arms over 60 s: a long outage (the MSD groups reach their goals)
LONG = {
    "ground, outage at 10 s, 60 s": ("paper-ground-outage", ["duration_s=60"]),
    "consensus, group drift, 60 s": (
        "paper-ground-outage",
        ['centers="consensus"', "duration_s=60"],
    ),
}
EPOCHS_S = (1.0, 2.0, 3.0, 5.0, 8.0)


def one_run(job: tuple[str, list[str], int]) -> dict:
    """One co-simulated run: its samples' columns and its wall time."""
    from cosim import scenarios
    from cosim.sim.engine import CoSimulation

    name, overrides, seed = job
    t0 = time.perf_counter()
    samples = CoSimulation(scenarios.load(name, overrides).params, seed).run().samples
    cols = ("t_s", "coverage", "center_error_m", "center_disagreement_m", "consensus_bytes_per_s")
    out = {c: np.array([getattr(s, c) for s in samples]) for c in cols}
    out["wall_s"] = time.perf_counter() - t0
    return out


def summarise(runs: list[dict]) -> dict[str, float]:
    """Means over seeds of what the tables show."""
    return {
        "coverage": float(np.mean([r["coverage"].mean() for r in runs])),
        "coverage_last_5s": float(
            np.mean([r["coverage"][r["t_s"] >= r["t_s"][-1] - 5].mean() for r in runs])
        ),
        "error_m": float(np.mean([r["center_error_m"][-1] for r in runs])),
        "spread_m": float(np.mean([r["center_disagreement_m"][-1] for r in runs])),
        "bytes_per_s": float(np.mean([r["consensus_bytes_per_s"][1:].mean() for r in runs])),
        "wall_s": float(np.mean([r["wall_s"] for r in runs])),
    }


def table(rows: dict[str, dict[str, float]], first: str) -> list[str]:
    """A Markdown table of `summarise` rows."""
    head = f"| {first} | mean coverage | coverage, last 5 s | final centre error [m] | "
    head += "final disagreement [m] | consensus bytes/s | wall per run [s] |"
    lines = [head, "|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(
            f"| {name} | {r['coverage']:.3f} | {r['coverage_last_5s']:.3f} | {r['error_m']:.1f} | "
            f"{r['spread_m']:.1f} | {r['bytes_per_s']:.0f} | {r['wall_s']:.1f} |"
        )
    return lines


def figure(arms: dict[str, list[dict]], path: Path) -> None:
    """Seed 0's centre error against time, a line per arm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.2), dpi=120)
    for name, runs in arms.items():
        r = runs[0]
        ax.plot(r["t_s"], r["center_error_m"], label=name, lw=1.4)
    ax.axvline(10.0, color="0.5", ls=":", lw=1)
    ax.text(10.2, ax.get_ylim()[1] * 0.6, "ground station lost\n(outage arm)", fontsize=8,
            va="top", color="0.35")  # fmt: skip
    ax.set_xlabel("simulated time [s]")
    ax.set_ylabel("centre error, mean over MAPs [m]")
    ax.set_title("Centres the MAPs fly to vs the centralised Lloyd centres (seed 0)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/consensus.md"))
    ap.add_argument("--figure", type=Path, default=Path("docs/img/consensus-center-error.png"))
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    jobs = {name: [(scn, o, s) for s in range(args.seeds)] for name, (scn, o) in ARMS.items()}
    for name, (scn, o) in LONG.items():
        jobs[name] = [(scn, o, s) for s in range(args.seeds)]
    for e in EPOCHS_S:
        jobs[f"epoch {e:g} s"] = [("paper-consensus", [f"consensus_epoch_s={e}"], s)
                                  for s in range(args.seeds)]  # fmt: skip
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        done = {name: list(pool.map(one_run, js)) for name, js in jobs.items()}
    wall = time.perf_counter() - t0
    arms = {name: done[name] for name in ARMS}
    figure(arms, args.figure)
    lines = [f"# Consensus centres: {args.seeds} seeds, co-simulated, 25 s", ""]
    lines += table({n: summarise(r) for n, r in arms.items()}, "arm")
    lines += ["", "A long outage (60 s runs, the ground station lost at 10 s):", ""]
    lines += table({n: summarise(done[n]) for n in LONG}, "arm")
    lines += ["", "Epoch sweep (`paper-consensus`):", ""]
    lines += table({n: summarise(done[n]) for n in done if n.startswith("epoch")}, "epoch")
    lines += ["", f"{sum(len(j) for j in jobs.values())} runs in {wall:.0f} s wall, "
              f"{args.workers} workers."]  # fmt: skip
    args.out.write_text("\n".join(lines) + "\n")
    log.info("\n".join(lines))


if __name__ == "__main__":
    main()
