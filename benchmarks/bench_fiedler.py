"""Time per sample of the Fiedler computation, dense LAPACK vs the sparse solver.

    python benchmarks/bench_fiedler.py [--sizes 80,320,1000,3000,10000] [--repeat 7]
                                       [--dense-max 3000] [--crossover 120,...,400]
                                       [--out benchmarks/fiedler.md]

Graphs like a formed swarm: a hexagonal lattice of spacing d = 20 m (r = 24 m: six
links of a ≈ 0.13) jittered by ±2 m, and a random geometric graph (uniform MAPs, about
16 neighbours within r; the first seed that is connected). Per size and graph:

- dense: `dense_graph_metrics` (weighted and unweighted λ2 by LAPACK dsyevr, what runs
  up to DENSE_EIG_MAX); best of --repeat (one run from 1 000 MAPs on, none above
  --dense-max: at 10 000 one matrix is 800 MB and dsyevr O(L³));
- previous: the sparse solve this replaced (above 400 MAPs; dense below): shift-invert
  ARPACK, σ = −1e-3, random start, one factorisation of L − σI per λ2;
- sparse: `sparse_graph_metrics` (components, then per λ2 a grounded-Laplacian
  factorisation and Lanczos on L⁺), best and median of --repeat;
- sample: the whole `sample` with the kernel's candidate pairs (adjacency, information
  penetration, components, both λ2), best of --repeat;
- rel. err: the larger of |sparse − dense|/dense over the two λ2.

--crossover times both paths on lattices around DENSE_EIG_MAX (how it was chosen).
Single-threaded BLAS, as the CLI. Run on an idle machine: a busy one doubles the medians.
"""

from __future__ import annotations

import cosim.app  # noqa: F401  (single-threaded BLAS, as the CLI: before numpy loads)

# isort: split
import argparse
import math
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import eigsh
from scipy.spatial import cKDTree

from cosim.core.params import Params
from cosim.swarm.metrics import (
    DENSE_EIG_MAX,
    adjacency_from_pairs,
    dense_graph_metrics,
    laplacian,
    sample,
    sparse_graph_metrics,
)

PRM = Params()
SPACING_M = 20.0  # the law's d
JITTER_M = 2.0
RGG_DEGREE = 16.0


def lattice(n: int, seed: int = 0) -> np.ndarray:
    """n MAPs on a hexagonal lattice of spacing d, jittered uniformly by ±JITTER_M."""
    cols = math.ceil(math.sqrt(n * 2.0 / math.sqrt(3.0)))
    k = np.arange(n)
    row, col = k // cols, k % cols
    x = col * SPACING_M + (row % 2) * SPACING_M / 2
    y = row * SPACING_M * math.sqrt(3.0) / 2
    return np.column_stack([x, y]) + np.random.default_rng(seed).uniform(
        -JITTER_M, JITTER_M, size=(n, 2)
    )


def random_geometric(n: int) -> np.ndarray:
    """n uniform MAPs with about RGG_DEGREE neighbours within r: the first connected seed."""
    side_m = math.sqrt(n * math.pi * PRM.r**2 / RGG_DEGREE)
    for seed in range(100):
        q = np.random.default_rng(seed).uniform(0.0, side_m, size=(n, 2))
        if connected_components(adjacency(q, *pairs_of(q)), directed=False)[0] == 1:
            return q
    raise SystemExit(f"bench_fiedler: no connected random geometric graph of {n} MAPs")


def pairs_of(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Directed pairs within r + 2 m: a superset of the links, as the kernel passes."""
    und = cKDTree(q).query_pairs(PRM.r + 2.0, output_type="ndarray")
    return np.r_[und[:, 0], und[:, 1]], np.r_[und[:, 1], und[:, 0]]


def adjacency(q: np.ndarray, i: np.ndarray, j: np.ndarray) -> sp.csr_matrix:
    """Sparse link strengths a_ij (the metrics' own construction, at any size)."""
    A = adjacency_from_pairs(q, i, j, PRM)
    return sp.csr_matrix(A)


def previous_fiedler(S: sp.csr_matrix) -> float:
    """λ2 as computed before the sparse rewrite (above 400 MAPs): shift-invert ARPACK."""
    vals = eigsh(laplacian(S), k=2, sigma=-1e-3, which="LM", return_eigenvectors=False)
    return float(np.sort(vals)[1])


def previous_graph_metrics(S: sp.csr_matrix) -> tuple[float, float]:
    binary = (S > 0).astype(float)
    return previous_fiedler(S), previous_fiedler(binary)


def timed(fn: Callable[[], object], repeat: int) -> tuple[float, float, object]:
    """(best, median) wall time [ms] of `repeat` calls, and the last result."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(1e3 * (time.perf_counter() - t0))
    return min(times), statistics.median(times), out


def measure(n: int, graph: str, repeat: int, dense_max: int) -> dict[str, object]:
    """One row of the table: both paths (and `sample`) on one graph of n MAPs."""
    q = lattice(n) if graph == "lattice" else random_geometric(n)
    i, j = pairs_of(q)
    S = adjacency(q, i, j)
    row: dict[str, object] = {"L": n, "graph": graph, "links": S.nnz // 2}
    sp_best, sp_med, (comps, lam2, lam2_u) = timed(lambda: sparse_graph_metrics(S), repeat)
    row.update(components=comps, lam2=lam2, sparse=sp_best, sparse_med=sp_med)
    row["previous"] = timed(lambda: previous_graph_metrics(S), max(1, repeat // 2))[0]
    n_users = np.zeros(n, dtype=int)
    row["sample"] = timed(lambda: sample(0.0, q, 0, n_users, PRM, pairs=(i, j)), repeat)[0]
    row["dense"], row["rel_err"] = math.nan, math.nan
    if n <= dense_max:
        W = S.toarray()
        reps = repeat if n < 1000 else 1
        best, _, (_, d2, d2_u) = timed(lambda: dense_graph_metrics(W), reps)
        row["dense"] = best
        row["rel_err"] = max(abs(lam2 - d2) / d2, abs(lam2_u - d2_u) / d2_u)
    return row


def crossover(sizes: list[int], repeat: int) -> str:
    """Dense vs sparse `graph_metrics` [ms] on lattices near the threshold."""
    lines = ["| L | dense [ms] | sparse [ms] | faster |", "|---|---|---|---|"]
    for n in sizes:
        q = lattice(n, seed=n)
        S = adjacency(q, *pairs_of(q))
        W = S.toarray()
        d = timed(lambda W=W: dense_graph_metrics(W), repeat)[0]
        s = timed(lambda S=S: sparse_graph_metrics(S), repeat)[0]
        lines.append(f"| {n} | {d:.2f} | {s:.2f} | {'dense' if d < s else 'sparse'} |")
        print(lines[-1], file=sys.stderr, flush=True)
    return "\n".join(lines)


def fmt(x: object, spec: str) -> str:
    return "—" if isinstance(x, float) and math.isnan(x) else format(x, spec)


def table(rows: list[dict[str, object]]) -> str:
    """Markdown: one row per (L, graph), times in ms per sample (both λ2)."""
    cols = ("L", "graph", "links", "components", "λ2", "dense [ms]", "previous [ms]",
            "sparse [ms]", "sparse median [ms]", "sample() [ms]", "rel. err")  # fmt: skip
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append(
            f"| {r['L']} | {r['graph']} | {r['links']} | {r['components']} | "
            f"{r['lam2']:.6g} | {fmt(r['dense'], '.2f')} | {r['previous']:.2f} | "
            f"{r['sparse']:.2f} | {r['sparse_med']:.2f} | {r['sample']:.2f} | "
            f"{fmt(r['rel_err'], '.1e')} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="80,320,1000,3000,10000")
    ap.add_argument("--graphs", default="lattice,rgg")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--dense-max", type=int, default=3000, help="largest L solved densely")
    ap.add_argument("--crossover", default="120,160,200,240,280,320,400", help="'' to skip")
    ap.add_argument("--out", type=Path, default=None, help="also write the tables here")
    args = ap.parse_args()
    rows = []
    for n in (int(x) for x in args.sizes.split(",")):
        for graph in args.graphs.split(","):
            rows.append(measure(n, graph, args.repeat, args.dense_max))
            print(rows[-1], file=sys.stderr, flush=True)
    text = f"{platform.processor() or platform.machine()}, Python {platform.python_version()}"
    text += f", DENSE_EIG_MAX = {DENSE_EIG_MAX}\n\n" + table(rows) + "\n"
    if args.crossover:
        sizes = [int(x) for x in args.crossover.split(",")]
        text += "\nThreshold (lattices):\n\n" + crossover(sizes, args.repeat) + "\n"
    sys.stdout.write(text)
    if args.out:
        args.out.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
