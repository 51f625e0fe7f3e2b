"""What the reproduction runs: the variants of the proposed method, the configuration,
the sweep files and baselines it runs, and the records reshaped for the tables.

The resilience and comparison sweeps are written as sweep files (`DIR/sweeps/*.toml`)
and run through `cosim.app.sweep.run_sweep`, so finished runs are kept and reused.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.app.sweepfile import load_sweep, toml_literal

METRICS = ("coverage", "info_penetration", "fiedler")
RANDOM_FRACTIONS = (0.0, 0.1, 0.2, 0.3, 0.4)
CONFIG_L = 80  # the side-by-side configurations figure


class ReproduceError(Exception):
    """A reproduction that cannot finish (a run failed); the message is one line."""


@dataclass(frozen=True)
class Variant:
    """One way of running the proposed method: its mode and its fixed scenario keys."""

    name: str
    label: str
    mode: str
    fixed: tuple[tuple[str, Any], ...] = ()

    def dir(self, kind: str) -> str:
        """The sweep's directory name (the default variant's keeps the bare name)."""
        return kind if self.name == VARIANTS[0].name else f"{kind}-{self.name}"


VARIANTS = (
    Variant("repulsive", "kernel · Ψ repulsive (default)", "kernel",
            (("pair_force", "repulsive"),)),
    Variant("lattice", "kernel · Ψ lattice", "kernel", (("pair_force", "lattice"),)),
    Variant("cosim", "co-simulated · bump radio · autopilot vehicles", "cosim",
            (("pair_force", "repulsive"), ("radio_model", "bump"),
             ("vehicle_model", "autopilot"))),
    Variant("consensus", "co-simulated · consensus centres (no ground station)", "cosim",
            (("pair_force", "repulsive"), ("radio_model", "bump"),
             ("vehicle_model", "autopilot"), ("centers", "consensus"))),
)  # fmt: skip


@dataclass(frozen=True)
class Config:
    """What to run: seeds, the L grid, the failure time, the recovery window, the variants,
    and the ground-outage experiment (`outage`: its own seed count, 20 by default; it has
    its outage and failures at `t_fail_s`)."""

    seeds: int = 10
    Ls: tuple[int, ...] = tuple(range(10, 141, 10))
    duration_s: float | None = None  # None: the scenario's (25 s)
    t_fail_s: float = 10.0
    window_s: float = 5.0
    targeted: float = 0.2
    fractions: tuple[float, ...] = field(default=RANDOM_FRACTIONS)
    variants: tuple[str, ...] = tuple(v.name for v in VARIANTS)
    outage: bool = True
    outage_seeds: int = 20

    @classmethod
    def quick(cls, seeds: int | None = None) -> Config:
        """The test-sized configuration (`--quick`): 2 seeds (the outage experiment too),
        L = 10, 40, 80, 12 s runs."""
        return cls(seeds=seeds or 2, Ls=(10, 40, 80), duration_s=12.0, t_fail_s=6.0,
                   window_s=3.0, outage_seeds=seeds or 2)  # fmt: skip

    def chosen(self) -> list[Variant]:
        """The variants to run, in the order of `VARIANTS`."""
        return [v for v in VARIANTS if v.name in self.variants]


# ---------------------------------------------------------------- sweeps


def _failure_values(cfg: Config) -> list[tuple[str, list[dict[str, Any]]]]:
    """(label, failures list) per resilience cell: each random fraction, then targeted."""
    out = []
    for f in cfg.fractions:
        ev = [] if f == 0 else [{"t_s": cfg.t_fail_s, "fraction": f, "kind": "random"}]
        out.append((f"{round(100 * f)} %", ev))
    if cfg.targeted:
        out.append(
            (
                f"{round(100 * cfg.targeted)} % targeted",
                [{"t_s": cfg.t_fail_s, "fraction": cfg.targeted, "kind": "targeted"}],
            )
        )
    return out


def _sweep_toml(
    grid: dict[str, list], fixed: dict[str, Any], seeds: int, mode: str, scenario: str = "paper"
) -> str:
    """The text of a sweep file over a built-in scenario (the paper's unless told): `fixed`
    keys set, `grid` swept."""
    lines = [f'scenario = "{scenario}"', f'mode = "{mode}"', f'seeds = "0-{seeds - 1}"', "[set]"]
    lines += [f"{k} = {toml_literal(v)}" for k, v in fixed.items()]
    lines.append("[grid]")
    lines += [f"{k} = {toml_literal(v)}" for k, v in grid.items()]
    return "\n".join(lines) + "\n"


def _run_sweep_file(out: Path, name: str, text: str, opts: dict[str, Any]) -> list[dict]:
    """Write DIR/sweeps/NAME.toml, run it into DIR/NAME/, return its per-run records."""
    from cosim.app.sweep import run_sweep

    (out / "sweeps").mkdir(parents=True, exist_ok=True)
    path = out / "sweeps" / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    plan = load_sweep(path)
    rep = run_sweep(plan, out / name, **opts)
    if rep["failed"]:
        first = rep["failed"][0]
        raise ReproduceError(
            f"sweep {name}: {len(rep['failed'])} of {rep['runs']} run(s) failed, first "
            f"seed {first['seed']} {json.dumps(first['grid'])}: {first['error']} "
            f"(all in {out / name / 'failures.json'}; finished runs are kept)"
        )
    runs = out / name / "runs"
    return [json.loads((runs / f"{r.hash}.json").read_text(encoding="utf-8")) for r in plan.runs]


def run_variant(
    cfg: Config, v: Variant, out: Path, opts: dict[str, Any]
) -> tuple[list[dict], list[dict], dict[str, float]]:
    """The resilience and comparison sweeps of one variant: (records, records, timings)."""
    fixed: dict[str, Any] = {"window_s": cfg.window_s, **dict(v.fixed)}
    if cfg.duration_s is not None:
        fixed["duration_s"] = cfg.duration_s
    t = time.perf_counter()
    res = _run_sweep_file(
        out, v.dir("resilience"),
        _sweep_toml({"failures": [f for _, f in _failure_values(cfg)]}, fixed, cfg.seeds,
                    v.mode), opts)  # fmt: skip
    t_res = time.perf_counter() - t
    comp = _run_sweep_file(
        out, v.dir("comparison"),
        _sweep_toml({"L": list(cfg.Ls)}, {**fixed, "mobility": "static", "failures": []},
                    cfg.seeds, v.mode), opts)  # fmt: skip
    return res, comp, {f"{v.dir('resilience')}_s": t_res,
                       f"{v.dir('comparison')}_s": time.perf_counter() - t - t_res}  # fmt: skip


# ---------------------------------------------------------------- baselines


def _baseline_task(method: str, L: int, seed: int) -> dict[str, Any]:
    """One baseline placement on the paper scenario at L, evaluated (runs in a worker)."""
    from cosim.app.place import evaluate, place
    from cosim.scenarios import load

    params = load("paper", [f"L={L}"]).params
    q, y = place(method, params, seed)
    return {"method": method, "L": L, "seed": seed, **evaluate(q, y, params)}


def run_baselines(cfg: Config, opts: dict[str, Any]) -> list[dict[str, Any]]:
    """p-median over seeds, circle packing once (seed 0), at every L; on the local pool or
    the dask cluster of `opts` (as the sweeps)."""
    from cosim.app.sweep import map_tasks

    calls = [("p-median", L, s) for L in cfg.Ls for s in range(cfg.seeds)]
    calls += [("circle-packing", L, 0) for L in cfg.Ls]
    keys = [f"cosim-baseline-{m}-{L}-{s}" for m, L, s in calls]
    out: list[Any] = [None] * len(calls)
    for k, res in map_tasks(_baseline_task, calls, keys, opts["workers"], opts["scheduler"],
                            opts["local_cluster"], opts.get("threads")):  # fmt: skip
        if isinstance(res, BaseException):
            m, L, s = calls[k]
            raise ReproduceError(f"baseline {m} L={L} seed {s} failed: "
                                 f"{type(res).__name__}: {res}")  # fmt: skip
        out[k] = res
    return out


def configurations(cfg: Config) -> dict[str, dict[str, Any]]:
    """The three methods' placements at L = CONFIG_L on seed 0's static MSDs, evaluated."""
    from cosim.app.place import METHODS, evaluate, place
    from cosim.scenarios import load

    sets = [f"L={CONFIG_L}"] + ([f"duration_s={cfg.duration_s}"] if cfg.duration_s else [])
    params = load("paper", sets).params
    out = {}
    for method in METHODS:
        q, y = place(method, params, 0)
        out[method] = {"q": q, "y": y, "params": params, **evaluate(q, y, params)}
    return out


# ---------------------------------------------------------------- records → tables


def resilience_data(cfg: Config, records: list[dict]) -> dict[str, dict[str, Any]]:
    """Per failure label: t, per-seed arrays of each metric and of components."""
    labels = {json.dumps(v, sort_keys=True): lab for lab, v in _failure_values(cfg)}
    data: dict[str, dict[str, Any]] = {}
    for rec in sorted(records, key=lambda r: r["seed"]):
        lab = labels[json.dumps(rec["grid"]["failures"], sort_keys=True)]
        d = data.setdefault(lab, {"t": np.array(rec["samples"]["t_s"]), "seeds": [],
                                  **{m: [] for m in (*METRICS, "components")}})  # fmt: skip
        d["seeds"].append(rec["seed"])
        for m in (*METRICS, "components"):
            d[m].append(rec["samples"][m])
    for d in data.values():
        for m in (*METRICS, "components"):
            d[m] = np.array(d[m], dtype=float)
    return {lab: data[lab] for lab, _ in _failure_values(cfg) if lab in data}


def comparison_data(
    cfg: Config, proposed: list[dict], baselines: list[dict]
) -> dict[str, dict[int, dict[str, list[float]]]]:
    """{method: {L: {metric: [values over seeds], "components": [...]}}}."""
    out: dict[str, dict[int, dict[str, list]]] = {}
    rows = [{"method": "proposed", "L": r["grid"]["L"], "seed": r["seed"], **r["final"]}
            for r in proposed] + baselines  # fmt: skip
    for row in rows:
        cell = out.setdefault(row["method"], {}).setdefault(
            int(row["L"]), {m: [] for m in (*METRICS, "components")}
        )
        for m in (*METRICS, "components"):
            cell[m].append(float(row[m]))
    return {m: dict(sorted(v.items())) for m, v in out.items()}
