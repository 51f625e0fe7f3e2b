"""The claims table: each of the paper's claims, what we measure for it, its CI, its
verdict (by a rule of `verdicts`) and the rule in words; and our additions.

`claims` returns the rows in the order of the paper's results section; every builder
below makes the row(s) of one claim from the comparison over L or the resilience runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cosim.app.reproduce.experiments import Config
from cosim.app.reproduce.stats import ci_text, mean_ci, recovery_ratios
from cosim.app.reproduce.verdicts import (
    CONNECTED_NOT,
    CONNECTED_OK,
    FULL_COVERAGE,
    HIGH_PENETRATION,
    PENETRATION_OK,
    RESTORED,
    SPIKE_OK,
    SPIKE_PARTLY,
    SPIKE_T,
    smallest_l_connected_from,
    smallest_l_reaching,
    verdict_above,
    verdict_all_at_least,
    verdict_except_last,
    verdict_except_last_ci,
    verdict_fewer,
    verdict_near,
    verdict_never,
    verdict_share,
)

Row = dict[str, str]
Comparison = dict[str, dict[int, dict[str, list[float]]]]  # method → L → metric → per seed
Resilience = dict[str, dict[str, Any]]  # failure label → t and per-seed arrays


def _row(claim: str, measured: str, ci: str, verdict: str, rule: str) -> Row:
    """One row of the table, its keys in the order claims.json writes them."""
    return {"claim": claim, "measured": measured, "ci": ci, "verdict": verdict, "rule": rule}


def _means(comp: Comparison, Ls: list[int], method: str, metric: str) -> list[float]:
    """The method's mean of `metric` over seeds, at each L."""
    return [float(np.mean(comp[method][L][metric])) for L in Ls]


def _connected(comp: Comparison, Ls: list[int], method: str) -> list[float]:
    """The fraction of the method's runs in one component, at each L."""
    return [float(np.mean(np.array(comp[method][L]["components"]) == 1)) for L in Ls]


def _at(comp: Comparison, method: str, L: int | None, metric: str) -> str:
    """The CI of the method's `metric` at L, as the table's CI cell ("—" for no L)."""
    return "—" if L is None else f"{metric} at L={L}: " + ci_text(comp[method][L][metric])


# ---------------------------------------------------------------- against L (static MSDs)


def _coverage_rows(comp: Comparison, Ls: list[int]) -> list[Row]:
    """Full coverage: ~20 MAPs for ours and p-median, more than 100 for circle packing."""
    rows = []
    for method, claim, kind in (
        ("proposed", "full coverage with ~20 MAPs (proposed)", "near"),
        ("p-median", "full coverage with ~20 MAPs (p-median)", "near"),
        ("circle-packing", "circle packing needs > 100 MAPs for full coverage", "above"),
    ):
        L = smallest_l_reaching(Ls, _means(comp, Ls, method, "coverage"), FULL_COVERAGE)
        v = verdict_near(L, 20, 10, 20) if kind == "near" else verdict_above(L, 100, 80)
        rule = (f"smallest L with mean coverage ≥ {FULL_COVERAGE}; reproduced if within ±10 "
                "of 20, partly ±20" if kind == "near" else
                f"smallest L with mean coverage ≥ {FULL_COVERAGE} (none in grid = above); "
                "reproduced if > 100, partly if ≥ 80")  # fmt: skip
        measured = f"L = {L}" if L is not None else f"L > {Ls[-1]}"
        rows.append(_row(claim, measured, _at(comp, method, L, "coverage"), v, rule))
    return rows


def _pmedian_never_row(comp: Comparison, Ls: list[int]) -> Row:
    """p-median is never connected, at any L."""
    pm = [c for L in Ls for c in comp["p-median"][L]["components"]]
    frac = float(np.mean(np.array(pm) == 1))
    return _row(
        "p-median never connected, even with many MAPs",
        f"{frac:.3f} of p-median runs connected over all L",
        f"{sum(c == 1 for c in pm)}/{len(pm)} runs",
        verdict_never(frac),
        "fraction of runs with components == 1; reproduced at 0, partly ≤ 0.25",
    )


def _connected_rows(comp: Comparison, Ls: list[int]) -> list[Row]:
    """Ours and circle packing are connected from ~40 MAPs on."""
    rows = []
    for method in ("proposed", "circle-packing"):
        L = smallest_l_connected_from(Ls, _connected(comp, Ls, method))
        rows.append(_row(f"{method} connected above ~40 MAPs",
                         f"all runs connected from L = {L if L is not None else '—'}",
                         _at(comp, method, L, "fiedler"), verdict_near(L, 40, 10, 20),
                         "smallest L from which every run at every larger L is connected; "
                         "reproduced within ±10 of 40, partly ±20"))  # fmt: skip
    return rows


def _fiedler_share_row(comp: Comparison, Ls: list[int]) -> Row:
    """Circle packing's λ₂ is above ours wherever both are connected."""
    cp, ours = _connected(comp, Ls, "circle-packing"), _connected(comp, Ls, "proposed")
    both = [i for i in range(len(Ls)) if ours[i] == 1 and cp[i] == 1]
    mp, mc = _means(comp, Ls, "proposed", "fiedler"), _means(comp, Ls, "circle-packing", "fiedler")
    share = float(np.mean([mc[i] > mp[i] for i in both])) if both else None
    return _row("circle packing has the higher Fiedler value",
                f"CP > proposed at {sum(mc[i] > mp[i] for i in both)} of {len(both)} L "
                "(both connected)",
                "; ".join(f"L={Ls[i]}: {mc[i]:.3g} vs {mp[i]:.3g}" for i in both[-3:]),
                verdict_share(share),
                "share of L (both all connected) with mean λ₂ of CP > proposed; "
                "reproduced ≥ 0.8, partly ≥ 0.5")  # fmt: skip


def _penetration_row(comp: Comparison, Ls: list[int]) -> Row:
    """Ours reaches high information penetration with ~20 MAPs, the baselines need more."""
    Lh = {m: smallest_l_reaching(Ls, _means(comp, Ls, m, "info_penetration"), HIGH_PENETRATION)
          for m in ("proposed", "p-median", "circle-packing")}  # fmt: skip
    return _row("proposed reaches high information penetration with ~20 MAPs, "
                "baselines need many more",
                ", ".join(f"{m}: L = {v if v is not None else f'> {Ls[-1]}'}"
                          for m, v in Lh.items()),
                _at(comp, "proposed", Lh["proposed"], "info_penetration"),
                verdict_fewer(Lh["proposed"], [Lh["p-median"], Lh["circle-packing"]]),
                f"smallest L with mean information penetration ≥ {HIGH_PENETRATION}; "
                "reproduced if proposed's ≤ 30 and below both baselines', "
                "partly if one of the two")  # fmt: skip


# ---------------------------------------------------------------- after failure (resilience)


def _labels(cfg: Config, res: Resilience) -> dict[float, str]:
    """The random failure fractions above 0 that were run, with their labels."""
    lab = {f: f"{round(100 * f)} %" for f in cfg.fractions if f > 0}
    return {f: s for f, s in lab.items() if s in res}


def _ratios(cfg: Config, res: Resilience, metric: str) -> dict[float, np.ndarray]:
    """Per random failure fraction: the per-seed recovery ratios of `metric`."""
    return {f: recovery_ratios(res[s]["t"], res[s][metric], cfg.t_fail_s, cfg.window_s)
            for f, s in _labels(cfg, res).items()}  # fmt: skip


def _coverage_restored_row(cfg: Config, res: Resilience) -> Row:
    """Coverage is restored after 10–30 % failure, not after 40 % (judged on the CIs)."""
    lab, ratio = _labels(cfg, res), _ratios(cfg, res, "coverage")
    cov = {f: float(np.nanmean(v)) for f, v in ratio.items()}
    cis = {f: mean_ci(v) for f, v in ratio.items()}
    bands = {f: (float(lo), float(hi)) for f, (_, lo, hi) in cis.items()}
    return _row("after failure coverage is restored, except at 40 %",
                "coverage recovery ratio: " + ", ".join(f"{lab[f]}: {cov[f]:.3f}" for f in cov),
                "; ".join(f"{lab[f]}: {ci_text(v)}" for f, v in ratio.items()),
                verdict_except_last_ci(bands, RESTORED),
                f"ratio = mean of last {cfg.window_s:g} s / mean of the "
                f"{cfg.window_s:g} s before the failure; restored if its 95 % bootstrap CI is "
                f"all ≥ {RESTORED}, not restored if all < {RESTORED} (a CI across "
                "it decides neither); reproduced if restored at 10–30 % and not at "
                "40 %, partly if one of the two")  # fmt: skip


def _penetration_recovers_row(cfg: Config, res: Resilience) -> Row:
    """Information penetration recovers to ~97 % of its value before the failure."""
    lab, ratio = _labels(cfg, res), _ratios(cfg, res, "info_penetration")
    ip = {f: float(np.nanmean(v)) for f, v in ratio.items()}
    return _row("information penetration recovers to ~97 % of its pre-failure value",
                "recovery ratio: " + ", ".join(f"{lab[f]}: {ip[f]:.3f}" for f in ip),
                "; ".join(f"{lab[f]}: {ci_text(v)}" for f, v in ratio.items()),
                verdict_all_at_least(list(ip.values()), PENETRATION_OK),
                f"same ratio; reproduced if ≥ {PENETRATION_OK} (97 % − 3 points, or "
                "above) at every fraction, partly at some")  # fmt: skip


def _connectivity_restored_row(cfg: Config, res: Resilience) -> Row:
    """The swarm is connected again at the end after 10–30 % failure, not after 40 %."""
    lab = _labels(cfg, res)
    conn = {f: float(np.mean(res[s]["components"][:, -1] == 1)) for f, s in lab.items()}
    return _row(
        "connectivity (λ₂ > 0) restored at 10–30 % failure, not at 40 %",
        "seeds connected at the end: " + ", ".join(f"{lab[f]}: {conn[f]:.2f}" for f in conn),
        f"of {cfg.seeds} seeds each",
        verdict_except_last(conn, CONNECTED_OK, CONNECTED_NOT),
        f"fraction of seeds with components == 1 at the end; restored if ≥ "
        f"{CONNECTED_OK}, not if < {CONNECTED_NOT}; reproduced if both parts",
    )


def _spike_row(res: Resilience) -> Row:
    """The Fiedler value peaks near t = 4.8 s (no failure)."""
    base = res["0 %"]
    t, fied = base["t"], base["fiedler"]
    t_peak_s = float(t[int(np.nanargmax(np.nanmean(fied, axis=0)))])
    per_seed_s = t[np.nanargmax(fied, axis=1)]
    return _row(
        "Fiedler value spike near t = 4.8 s",
        f"mean λ₂ peaks at t = {t_peak_s:.1f} s (no failure)",
        "per-seed peak time " + ci_text(per_seed_s),
        verdict_near(t_peak_s, SPIKE_T, SPIKE_OK, SPIKE_PARTLY),
        f"time of the maximum of the mean λ₂ curve; reproduced within "
        f"±{SPIKE_OK:g} s of 4.8 s, partly ±{SPIKE_PARTLY:g} s",
    )


# ---------------------------------------------------------------- the tables


def claims(cfg: Config, res: Resilience, comp: Comparison) -> list[Row]:
    """The claims table: claim, what we measure, value, CI, verdict, rule."""
    Ls = list(comp["proposed"])
    return [
        *_coverage_rows(comp, Ls),
        _pmedian_never_row(comp, Ls),
        *_connected_rows(comp, Ls),
        _fiedler_share_row(comp, Ls),
        _penetration_row(comp, Ls),
        _coverage_restored_row(cfg, res),
        _penetration_recovers_row(cfg, res),
        _connectivity_restored_row(cfg, res),
        _spike_row(res),
    ]


def additions(cfg: Config, res: Resilience) -> list[Row]:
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
                     "coverage_ratio": ci_text(ratios["coverage"]),
                     "info_penetration_ratio": ci_text(ratios["info_penetration"]),
                     "connected_at_end": f"{int(np.sum(d['components'][:, -1] == 1))}"
                                         f"/{len(d['seeds'])}",
                     "fiedler_at_end": ci_text(d["fiedler"][:, -1])})  # fmt: skip
    return rows
