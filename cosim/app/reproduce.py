"""`cosim reproduce`: the paper's results section — figures, and its claims beside our numbers.

    cosim reproduce [--out DIR] [--seeds N] [--quick] [--workers N]
                    [--scheduler ADDRESS | --local-cluster]

Everything is done for three variants of the proposed method (`VARIANTS`): the kernel
under each `pair_force` reading (repulsive, the default, and lattice) and the method
co-simulated with the bump radio and autopilot vehicles. Writes into DIR (default
out/reproduce):

* resilience: `resilience-{coverage,info_penetration,fiedler}.png` — each metric against
  time for 0/10/20/30/40 % random MAP failure (and 20 % targeted, dashed) at t = 10 s,
  seeds 0..N−1, a panel per variant; mean line and 95 % confidence band (Student t over
  seeds). Run as sweep files (`DIR/sweeps/resilience[-VARIANT].toml` →
  `DIR/resilience[-VARIANT]/`, through `cosim.app.sweep.run_sweep`);
* comparison: `comparison-{coverage,fiedler,info_penetration}.png` — each metric
  against L for the proposed method (sweeps over L with static MSDs,
  `DIR/comparison[-VARIANT]/`, a line per variant), p-median (seeds 0..N−1) and circle
  packing (deterministic, seed 0's MSDs), via `cosim.app.place.place` + `evaluate`
  (`DIR/baselines.json`); and `configurations-L80.png`, the three methods' final
  placements side by side at L = 80;
* `claims.json` and `REPRODUCTION.md`: the figures and the claims table, each verdict
  computed by the rule functions below (the Markdown states each rule), for every
  variant; and our additions (targeted against random failure).

Sweeps and baselines run on a local process pool, or on dask.distributed with
`--scheduler`/`--local-cluster` (one LocalCluster for the whole reproduction). Finished
sweep runs are kept (DIR/*/runs/), so a rerun only redoes the baselines.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.app.sweepfile import load_sweep, toml_literal

METRICS = ("coverage", "info_penetration", "fiedler")
LABELS = {"coverage": "coverage", "info_penetration": "information penetration",
          "fiedler": "Fiedler value λ₂"}  # fmt: skip
METHOD_COLORS = {"proposed": "#1a9850", "p-median": "#d73027", "circle-packing": "#4575b4"}
RANDOM_FRACTIONS = (0.0, 0.1, 0.2, 0.3, 0.4)

# Thresholds of the rules (stated in REPRODUCTION.md).
FULL_COVERAGE = 0.95
HIGH_PENETRATION = 0.8
RESTORED = 0.98  # coverage recovery ratio counted as "restored"
PENETRATION_OK = 0.94  # "~97 %": within 3 points of it, or above
CONNECTED_OK, CONNECTED_NOT = 0.8, 0.5  # fraction of seeds connected at the end
SPIKE_T, SPIKE_OK, SPIKE_PARTLY = 4.8, 1.0, 2.5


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
)  # fmt: skip
CONFIG_L = 80  # the side-by-side configurations figure


@dataclass(frozen=True)
class Config:
    """What to run: seeds, the L grid, the failure time, the recovery window, the variants."""

    seeds: int = 10
    Ls: tuple[int, ...] = tuple(range(10, 141, 10))
    duration_s: float | None = None  # None: the scenario's (25 s)
    t_fail_s: float = 10.0
    window_s: float = 5.0
    targeted: float = 0.2
    fractions: tuple[float, ...] = field(default=RANDOM_FRACTIONS)
    variants: tuple[str, ...] = tuple(v.name for v in VARIANTS)

    @classmethod
    def quick(cls, seeds: int | None = None) -> Config:
        return cls(seeds=seeds or 2, Ls=(10, 40, 80), duration_s=12.0, t_fail_s=6.0,
                   window_s=3.0)  # fmt: skip

    def chosen(self) -> list[Variant]:
        return [v for v in VARIANTS if v.name in self.variants]


# ---------------------------------------------------------------- statistics


def mean_ci(values: Any, axis: int = 0, level: float = 0.95):
    """(mean, low, high) along `axis`: Student-t interval over the (non-NaN) samples;
    the band is the mean itself where fewer than two samples exist."""
    from scipy import stats

    v = np.asarray(values, dtype=float)
    n = np.sum(~np.isnan(v), axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(v, axis=axis)
            sd = np.nanstd(v, axis=axis, ddof=1)
        half = stats.t.ppf(0.5 + level / 2, np.maximum(n - 1, 1)) * sd / np.sqrt(np.maximum(n, 1))
    half = np.where(n >= 2, half, 0.0)
    half = np.where(np.isnan(half), 0.0, half)
    return mean, mean - half, mean + half


# ---------------------------------------------------------------- rules (pure, testable)


def smallest_l_reaching(Ls: Sequence[int], means: Sequence[float], threshold: float):
    """The smallest L whose mean is ≥ threshold (None if none in the grid)."""
    for L, m in zip(Ls, means, strict=True):
        if m >= threshold:
            return L
    return None


def smallest_l_connected_from(Ls: Sequence[int], connected: Sequence[float]):
    """The smallest L from which every L' ≥ L has all its runs connected (None if the
    largest L has not)."""
    best = None
    for L, c in reversed(list(zip(Ls, connected, strict=True))):
        if c < 1.0:
            break
        best = L
    return best


def verdict_near(value: float | None, target: float, ok: float, partly: float) -> str:
    """reproduced if |value − target| ≤ ok, partly if ≤ partly, else not (None: not)."""
    if value is None or math.isnan(value):
        return "not"
    d = abs(value - target)
    return "reproduced" if d <= ok else "partly" if d <= partly else "not"


def verdict_above(value: float | None, bound: float, partly: float) -> str:
    """Claim "more than `bound`": None (never within the grid) counts as above it."""
    v = math.inf if value is None else value
    return "reproduced" if v > bound else "partly" if v >= partly else "not"


def verdict_never(fraction: float) -> str:
    """Claim "never": reproduced at 0, partly up to 25 % of the runs, else not."""
    return "reproduced" if fraction == 0 else "partly" if fraction <= 0.25 else "not"


def verdict_share(share: float | None) -> str:
    """Claim "A above B": reproduced if it holds at ≥ 80 % of the compared L, partly ≥ 50 %."""
    if share is None or math.isnan(share):
        return "not"
    return "reproduced" if share >= 0.8 else "partly" if share >= 0.5 else "not"


def verdict_fewer(own: int | None, others: Sequence[int | None], near: int = 30) -> str:
    """Claim "ours reaches it with ~20 MAPs, the others need more": both parts → reproduced,
    one → partly. None = never within the grid (counts as more than any L)."""
    o = math.inf if own is None else own
    small = o <= near
    fewer = all(o < (math.inf if x is None else x) for x in others)
    return "reproduced" if small and fewer else "partly" if small or fewer else "not"


def verdict_except_last(values: dict[float, float], ok: float, bad: float) -> str:
    """Claim "holds at 10–30 % but not at 40 %": values by failure fraction; ≥ ok counts as
    holding, < bad as not. Both parts → reproduced; one of them → partly."""
    low = [values[f] for f in sorted(values) if 0 < f < 0.4 - 1e-9]
    last = values.get(0.4, math.nan)
    holds = bool(low) and all(v >= ok for v in low)
    fails = not math.isnan(last) and last < bad
    return "reproduced" if holds and fails else "partly" if holds or fails else "not"


def verdict_except_last_ci(bands: dict[float, tuple[float, float]], threshold: float) -> str:
    """The same claim judged on 95 % intervals (low, high) by failure fraction: it holds
    at f if low ≥ threshold, fails at 40 % if high < threshold; an interval across the
    threshold decides neither. Both parts → reproduced; one of them → partly."""
    low = [bands[f] for f in sorted(bands) if 0 < f < 0.4 - 1e-9]
    last = bands.get(0.4, (math.nan, math.nan))
    holds = bool(low) and all(lo >= threshold for lo, _ in low)
    fails = not math.isnan(last[1]) and last[1] < threshold
    return "reproduced" if holds and fails else "partly" if holds or fails else "not"


def verdict_all_at_least(values: Sequence[float], ok: float) -> str:
    """All ≥ ok → reproduced, some → partly, none → not."""
    hit = [v >= ok for v in values if not math.isnan(v)]
    return "reproduced" if hit and all(hit) else "partly" if any(hit) else "not"


# ---------------------------------------------------------------- running


def _failure_values(cfg: Config) -> list[tuple[str, list[dict[str, Any]]]]:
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


def _sweep_toml(grid: dict[str, list], fixed: dict[str, Any], seeds: int, mode: str) -> str:
    lines = ['scenario = "paper"', f'mode = "{mode}"', f'seeds = "0-{seeds - 1}"', "[set]"]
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


def _baseline_task(method: str, L: int, seed: int) -> dict[str, Any]:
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
                            opts["local_cluster"]):  # fmt: skip
        if isinstance(res, BaseException):
            m, L, s = calls[k]
            raise ReproduceError(f"baseline {m} L={L} seed {s} failed: "
                                 f"{type(res).__name__}: {res}")  # fmt: skip
        out[k] = res
    return out


def run_variant(cfg: Config, v: Variant, out: Path, opts: dict[str, Any]):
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


def comparison_data(cfg: Config, proposed: list[dict], baselines: list[dict]):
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


# ---------------------------------------------------------------- claims


def recovery_ratios(t: np.ndarray, v: np.ndarray, t_fail: float, window: float) -> np.ndarray:
    """Per seed (rows of v): mean over the last window / mean over the window before t_fail."""
    before = (t >= t_fail - window) & (t < t_fail)
    last = t >= t[-1] - window + 1e-9
    with np.errstate(invalid="ignore", divide="ignore"):
        return v[:, last].mean(axis=1) / v[:, before].mean(axis=1)


def _fmt(x: float, nd: int = 3) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}g}"


def _ci_text(values) -> str:
    m, lo, hi = (float(a) for a in mean_ci(values))
    return f"{_fmt(m)} [{_fmt(lo)}, {_fmt(hi)}]"


def claims(cfg: Config, res: dict, comp: dict) -> list[dict[str, str]]:
    """The claims table: claim, what we measure, value, CI, verdict, rule."""
    rows: list[dict[str, str]] = []
    Ls = list(comp["proposed"])

    def means(method: str, metric: str) -> list[float]:
        return [float(np.mean(comp[method][L][metric])) for L in Ls]

    def connected(method: str) -> list[float]:
        return [float(np.mean(np.array(comp[method][L]["components"]) == 1)) for L in Ls]

    def at(method: str, L: int | None, metric: str) -> str:
        return "—" if L is None else f"{metric} at L={L}: " + _ci_text(comp[method][L][metric])

    for method, claim, kind in (
        ("proposed", "full coverage with ~20 MAPs (proposed)", "near"),
        ("p-median", "full coverage with ~20 MAPs (p-median)", "near"),
        ("circle-packing", "circle packing needs > 100 MAPs for full coverage", "above"),
    ):
        L = smallest_l_reaching(Ls, means(method, "coverage"), FULL_COVERAGE)
        v = verdict_near(L, 20, 10, 20) if kind == "near" else verdict_above(L, 100, 80)
        rule = (f"smallest L with mean coverage ≥ {FULL_COVERAGE}; reproduced if within ±10 "
                "of 20, partly ±20" if kind == "near" else
                f"smallest L with mean coverage ≥ {FULL_COVERAGE} (none in grid = above); "
                "reproduced if > 100, partly if ≥ 80")  # fmt: skip
        rows.append(
            {
                "claim": claim,
                "measured": f"L = {L}" if L is not None else f"L > {Ls[-1]}",
                "ci": at(method, L, "coverage"),
                "verdict": v,
                "rule": rule,
            }
        )
    pm = [c for L in Ls for c in comp["p-median"][L]["components"]]
    frac = float(np.mean(np.array(pm) == 1))
    rows.append(
        {
            "claim": "p-median never connected, even with many MAPs",
            "measured": f"{frac:.3f} of p-median runs connected over all L",
            "ci": f"{sum(c == 1 for c in pm)}/{len(pm)} runs",
            "verdict": verdict_never(frac),
            "rule": "fraction of runs with components == 1; reproduced at 0, partly ≤ 0.25",
        }
    )
    for method in ("proposed", "circle-packing"):
        L = smallest_l_connected_from(Ls, connected(method))
        rows.append({"claim": f"{method} connected above ~40 MAPs",
                     "measured": f"all runs connected from L = {L if L is not None else '—'}",
                     "ci": at(method, L, "fiedler"), "verdict": verdict_near(L, 40, 10, 20),
                     "rule": "smallest L from which every run at every larger L is connected; "
                             "reproduced within ±10 of 40, partly ±20"})  # fmt: skip
    both = [i for i, L in enumerate(Ls) if connected("proposed")[i] == 1
            and connected("circle-packing")[i] == 1]  # fmt: skip
    mp, mc = means("proposed", "fiedler"), means("circle-packing", "fiedler")
    share = float(np.mean([mc[i] > mp[i] for i in both])) if both else None
    rows.append({"claim": "circle packing has the higher Fiedler value",
                 "measured": f"CP > proposed at {sum(mc[i] > mp[i] for i in both)} of "
                 f"{len(both)} L (both connected)",
                 "ci": "; ".join(f"L={Ls[i]}: {mc[i]:.3g} vs {mp[i]:.3g}" for i in both[-3:]),
                 "verdict": verdict_share(share),
                 "rule": "share of L (both all connected) with mean λ₂ of CP > proposed; "
                         "reproduced ≥ 0.8, partly ≥ 0.5"})  # fmt: skip
    Lh = {m: smallest_l_reaching(Ls, means(m, "info_penetration"), HIGH_PENETRATION)
          for m in ("proposed", "p-median", "circle-packing")}  # fmt: skip
    rows.append({"claim": "proposed reaches high information penetration with ~20 MAPs, "
                          "baselines need many more",
                 "measured": ", ".join(f"{m}: L = {v if v is not None else f'> {Ls[-1]}'}"
                                       for m, v in Lh.items()),
                 "ci": at("proposed", Lh["proposed"], "info_penetration"),
                 "verdict": verdict_fewer(Lh["proposed"], [Lh["p-median"], Lh["circle-packing"]]),
                 "rule": f"smallest L with mean information penetration ≥ {HIGH_PENETRATION}; "
                         "reproduced if proposed's ≤ 30 and below both baselines', "
                         "partly if one of the two"})  # fmt: skip
    fr = [f for f in cfg.fractions if f > 0]
    lab = {f: f"{round(100 * f)} %" for f in fr}
    ratio = {m: {f: recovery_ratios(res[lab[f]]["t"], res[lab[f]][m], cfg.t_fail_s,
                                    cfg.window_s) for f in fr if lab[f] in res}
             for m in ("coverage", "info_penetration")}  # fmt: skip
    cov = {f: float(np.nanmean(v)) for f, v in ratio["coverage"].items()}
    bands = {f: (float(mean_ci(v)[1]), float(mean_ci(v)[2])) for f, v in ratio["coverage"].items()}
    rows.append({"claim": "after failure coverage is restored, except at 40 %",
                 "measured": "coverage recovery ratio: " + ", ".join(
                     f"{lab[f]}: {cov[f]:.3f}" for f in cov),
                 "ci": "; ".join(f"{lab[f]}: {_ci_text(v)}" for f, v in ratio["coverage"].items()),
                 "verdict": verdict_except_last_ci(bands, RESTORED),
                 "rule": f"ratio = mean of last {cfg.window_s:g} s / mean of the "
                         f"{cfg.window_s:g} s before the failure; restored if its 95 % CI is "
                         f"all ≥ {RESTORED}, not restored if all < {RESTORED} (a CI across "
                         "it decides neither); reproduced if restored at 10–30 % and not at "
                         "40 %, partly if one of the two"})  # fmt: skip
    ip = {f: float(np.nanmean(v)) for f, v in ratio["info_penetration"].items()}
    rows.append({"claim": "information penetration recovers to ~97 % of its pre-failure value",
                 "measured": "recovery ratio: " + ", ".join(f"{lab[f]}: {ip[f]:.3f}" for f in ip),
                 "ci": "; ".join(f"{lab[f]}: {_ci_text(v)}"
                                 for f, v in ratio["info_penetration"].items()),
                 "verdict": verdict_all_at_least(list(ip.values()), PENETRATION_OK),
                 "rule": f"same ratio; reproduced if ≥ {PENETRATION_OK} (97 % − 3 points, or "
                         "above) at every fraction, partly at some"})  # fmt: skip
    conn = {f: float(np.mean(res[lab[f]]["components"][:, -1] == 1)) for f in fr if lab[f] in res}
    rows.append(
        {
            "claim": "connectivity (λ₂ > 0) restored at 10–30 % failure, not at 40 %",
            "measured": "seeds connected at the end: "
            + ", ".join(f"{lab[f]}: {conn[f]:.2f}" for f in conn),
            "ci": f"of {cfg.seeds} seeds each",
            "verdict": verdict_except_last(conn, CONNECTED_OK, CONNECTED_NOT),
            "rule": f"fraction of seeds with components == 1 at the end; restored if ≥ "
            f"{CONNECTED_OK}, not if < {CONNECTED_NOT}; reproduced if both parts",
        }
    )
    base = res["0 %"]
    t, fied = base["t"], base["fiedler"]
    t_peak = float(t[int(np.nanargmax(np.nanmean(fied, axis=0)))])
    per_seed = t[np.nanargmax(fied, axis=1)]
    rows.append(
        {
            "claim": "Fiedler value spike near t = 4.8 s",
            "measured": f"mean λ₂ peaks at t = {t_peak:.1f} s (no failure)",
            "ci": "per-seed peak time " + _ci_text(per_seed),
            "verdict": verdict_near(t_peak, SPIKE_T, SPIKE_OK, SPIKE_PARTLY),
            "rule": f"time of the maximum of the mean λ₂ curve; reproduced within "
            f"±{SPIKE_OK:g} s of 4.8 s, partly ±{SPIKE_PARTLY:g} s",
        }
    )
    return rows


def additions(cfg: Config, res: dict) -> list[dict[str, str]]:
    """Our additions (no claim of the paper): targeted against random failure of the same
    fraction — recovery ratios with their CIs and the seeds connected at the end."""
    pct = round(100 * cfg.targeted)
    rows = []
    for lab in (f"{pct} %", f"{pct} % targeted"):
        if lab not in res:
            continue
        d = res[lab]
        ratios = {m: recovery_ratios(d["t"], d[m], cfg.t_fail_s, cfg.window_s)
                  for m in ("coverage", "info_penetration")}  # fmt: skip
        rows.append({"failure": lab,
                     "coverage_ratio": _ci_text(ratios["coverage"]),
                     "info_penetration_ratio": _ci_text(ratios["info_penetration"]),
                     "connected_at_end": f"{int(np.sum(d['components'][:, -1] == 1))}"
                                         f"/{len(d['seeds'])}",
                     "fiedler_at_end": _ci_text(d["fiedler"][:, -1])})  # fmt: skip
    return rows


# ---------------------------------------------------------------- figures


def _figure(width: float = 7.0, height: float = 4.2, cols: int = 1, sharey: bool = True):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, cols, sharey=sharey, squeeze=False)[0]
    return fig, axes if cols > 1 else axes[0]


def _save(fig, path: Path, dpi: float | None = None) -> Path:
    """Lay the figure out and write it to `path` (PNG)."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    return path


def plot_resilience(res: dict[str, dict], cfg: Config, out: Path) -> list[Path]:
    """A figure per metric, a panel per variant: the metric's mean and 95 % band against
    time for each failure fraction."""
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    variants = [v for v in cfg.chosen() if v.name in res]
    paths = []
    for metric in METRICS:
        fig, axes = _figure(5.2 * len(variants), 4.4, cols=max(2, len(variants)))
        for ax, v in zip(axes, variants, strict=False):
            for k, (lab, d) in enumerate(res[v.name].items()):
                m, lo, hi = mean_ci(d[metric])
                targeted = "targeted" in lab
                color = "#d73027" if targeted else cmap(k / max(1, len(cfg.fractions) - 1) * 0.9)
                ax.plot(d["t"], m, color=color, lw=1.3, ls="--" if targeted else "-",
                        label=f"{lab} failure")  # fmt: skip
                ax.fill_between(d["t"], lo, hi, color=color, alpha=0.2, lw=0)
            ax.axvline(cfg.t_fail_s, color="#7f7f7f", lw=0.8, ls=":")
            ax.set_xlabel("t [s]")
            ax.grid(alpha=0.3)
            ax.set_title(v.label, fontsize=9)
        axes[0].set_ylabel(LABELS[metric])
        axes[0].legend(fontsize=7)
        fig.suptitle(f"{LABELS[metric]} after MAP failure at t = {cfg.t_fail_s:g} s "
                     f"(mean, 95 % CI, {cfg.seeds} seeds)", fontsize=10)  # fmt: skip
        paths.append(_save(fig, out / f"resilience-{metric}.png"))
    return paths


VARIANT_STYLES = {"repulsive": ("-", "#1a9850"), "lattice": ("--", "#66bd63"),
                  "cosim": (":", "#00441b")}  # fmt: skip


def _band(ax, cells: dict, metric: str, color: str, ls: str, label: str) -> None:
    Ls = np.array(list(cells))
    stats = [mean_ci(cells[L][metric]) for L in Ls]
    m, lo, hi = (np.array(a, dtype=float) for a in zip(*stats, strict=True))
    ax.plot(Ls, m, marker="o", ms=3, color=color, lw=1.3, ls=ls, label=label)
    ax.fill_between(Ls, lo, hi, color=color, alpha=0.15, lw=0)


def plot_comparison(comp: dict[str, dict], cfg: Config, out: Path) -> list[Path]:
    """A figure per metric against L: the baselines and a line per variant of ours."""
    first = next(iter(comp.values()))
    paths = []
    for metric in ("coverage", "fiedler", "info_penetration"):
        fig, ax = _figure(7.5, 4.6)
        for v in cfg.chosen():
            if v.name in comp:
                ls, color = VARIANT_STYLES[v.name]
                _band(ax, comp[v.name]["proposed"], metric, color, ls, f"proposed: {v.label}")
        for method in ("p-median", "circle-packing"):
            _band(ax, first[method], metric, METHOD_COLORS[method], "-", method)
        ax.set_xlabel("number of MAPs L")
        ax.set_ylabel(LABELS[metric])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_title(f"{LABELS[metric]} against L, static MSDs (mean, 95 % CI, "
                     f"{cfg.seeds} seeds)", fontsize=9)  # fmt: skip
        paths.append(_save(fig, out / f"comparison-{metric}.png"))
    return paths


def plot_configurations(configs: dict[str, dict[str, Any]], out: Path) -> Path:
    """The final placements of the three methods side by side, at L = CONFIG_L."""
    from cosim.app.place import draw_on

    fig, axes = _figure(16.5, 5.8, cols=len(configs), sharey=False)
    for ax, (method, c) in zip(axes, configs.items(), strict=True):
        draw_on(ax, c["q"], c["y"], c["params"], {"method": method, "L": CONFIG_L, **c})
    fig.suptitle(f"final configurations at L = {CONFIG_L}, static MSDs, seed 0", fontsize=10)
    # 6 000 MSD dots: a smaller raster keeps the file small
    return _save(fig, out / f"configurations-L{CONFIG_L}.png", dpi=80)


# ---------------------------------------------------------------- report


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return lines + ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]


def write_markdown(out: Path, report: dict[str, Any], figures: list[Path], cfg: Config,
                   wall_s: float) -> Path:  # fmt: skip
    """REPRODUCTION.md: the claims table of the default variant, every variant's verdicts,
    our additions, the figures."""
    variants = [v for v in cfg.chosen() if v.name in report["claims"]]
    main = report["claims"][variants[0].name]
    lines = ["# Reproduction of the paper's results", "",
             f"Seeds 0..{cfg.seeds - 1}, L = {', '.join(map(str, cfg.Ls))}, failure at "
             f"t = {cfg.t_fail_s:g} s, recovery window {cfg.window_s:g} s, duration "
             f"{cfg.duration_s if cfg.duration_s is not None else 'scenario default'}; "
             f"wall time {wall_s:.1f} s. Bands: 95 % Student-t intervals over seeds (circle "
             "packing: one deterministic placement, no band). Variants: "
             + "; ".join(f"**{v.name}** = {v.label}" for v in variants) + ".", "",
             f"## Claims ({variants[0].label})", ""]  # fmt: skip
    lines += _table(["claim", "measured", "CI (95 %)", "verdict", "rule"],
                    [[r[k] for k in ("claim", "measured", "ci", "verdict", "rule")]
                     for r in main])  # fmt: skip
    lines += ["", "## The same claims for every variant", ""]
    lines += _table(["claim", *(v.name for v in variants)],
                    [[row["claim"], *(f"**{report['claims'][v.name][k]['verdict']}**: "
                                      f"{report['claims'][v.name][k]['measured']}"
                                      for v in variants)]
                     for k, row in enumerate(main)])  # fmt: skip
    lines += ["", "## Our additions: targeted against random failure", "",
              f"Targeted: the {round(100 * cfg.targeted)} % best-connected MAPs fail at "
              f"t = {cfg.t_fail_s:g} s (method §9). Ratios as in the claims table.",
              ""]  # fmt: skip
    lines += _table(["variant", "failure", "coverage ratio", "information penetration ratio",
                     "connected at the end", "λ₂ at the end"],
                    [[v.name, r["failure"], r["coverage_ratio"], r["info_penetration_ratio"],
                      r["connected_at_end"], r["fiedler_at_end"]]
                     for v in variants for r in report["additions"][v.name]])  # fmt: skip
    lines += ["", "## Figures", ""]
    for p in figures:
        lines += [f"### {p.stem}", "", f"![{p.stem}]({p.name})", ""]
    path = out / "REPRODUCTION.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def reproduce(out: Path, cfg: Config, workers: int = 2, scheduler: str | None = None,
              local_cluster: bool = False, quiet: bool = True) -> dict[str, Any]:  # fmt: skip
    """Run everything, write figures, claims.json and REPRODUCTION.md; return a report.
    With `local_cluster`, one LocalCluster serves every sweep and the baselines."""
    if local_cluster:
        from cosim.app.sweep import dask_client

        with dask_client(None, workers) as client:
            return reproduce(out, cfg, workers, client.scheduler.address, False, quiet)
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    opts = {"workers": workers, "scheduler": scheduler, "local_cluster": False, "quiet": quiet}
    timings: dict[str, float] = {}
    res, comp_records = {}, {}
    for v in cfg.chosen():
        r, c, tv = run_variant(cfg, v, out, opts)
        res[v.name], comp_records[v.name] = resilience_data(cfg, r), c
        timings.update(tv)
    t = time.perf_counter()
    baselines = run_baselines(cfg, opts)
    timings["baselines_s"] = time.perf_counter() - t
    (out / "baselines.json").write_text(json.dumps(baselines, indent=1) + "\n", encoding="utf-8")
    t = time.perf_counter()
    configs = configurations(cfg)
    timings["configurations_s"] = time.perf_counter() - t
    comp = {name: comparison_data(cfg, recs, baselines) for name, recs in comp_records.items()}
    figures = [*plot_resilience(res, cfg, out), *plot_comparison(comp, cfg, out),
               plot_configurations(configs, out)]  # fmt: skip
    report = {"claims": {n: claims(cfg, res[n], comp[n]) for n in res},
              "additions": {n: additions(cfg, res[n]) for n in res}}  # fmt: skip
    main = report["claims"][cfg.chosen()[0].name]
    wall = time.perf_counter() - t0
    placed = {m: {k: c[k] for k in (*METRICS, "components")} for m, c in configs.items()}
    (out / "claims.json").write_text(json.dumps(
        {"config": asdict(cfg), "claims": main, "variants": report["claims"],
         "additions": report["additions"], "configurations": placed, "timings": timings,
         "wall_s": wall}, indent=1) + "\n", encoding="utf-8")  # fmt: skip
    md = write_markdown(out, report, figures, cfg, wall)
    return {"figures": figures, "markdown": md, "claims": main, "variants": report["claims"],
            "wall_s": wall, "timings": timings}  # fmt: skip
