"""The reproduction's written results: `claims.json` (every number, for machines) and
`REPRODUCTION.md` (the claims table, every variant's verdicts, our additions, the ground
outage experiment, the figures).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

from cosim.app.reproduce.experiments import METRICS, Config, Variant
from cosim.app.reproduce.outage import AGREE_M, FAILURE_FRACTION, SCENARIO, SETTINGS
from cosim.app.reproduce.stats import BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, CI_METHOD

CLAIM_KEYS = ("claim", "measured", "ci", "verdict", "rule")
ADDITION_KEYS = ("failure", "coverage_ratio", "info_penetration_ratio", "connected_at_end",
                 "fiedler_at_end")  # fmt: skip
OUTAGE_COLUMNS = (("coverage", "coverage"), ("info_penetration", "information penetration"),
                  ("fiedler", "λ₂"), ("connected_seeds", "connected seeds (end)"),
                  ("center_error_m", "centre error [m]"),
                  ("center_disagreement_m", "centre spread [m]"),
                  ("time_to_agree_s", "time to agree [s]"),
                  ("consensus_bytes_per_s", "consensus traffic [B/s]"))  # fmt: skip


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table's lines; a `|` inside a cell is escaped."""
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return lines + ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]


def _ci_words() -> str:
    """How every band and CI is computed, in words (the same for figures and tables)."""
    return (f"{CI_METHOD} — the 2.5 and 97.5 percentiles of the means of "
            f"{BOOTSTRAP_RESAMPLES} resamples of the seeds with replacement, drawn with "
            f"the fixed seed {BOOTSTRAP_SEED} (so a rerun gives the same numbers); it "
            "lies within the seeds' smallest and largest value, so coverage and "
            "penetration stay in [0, 1] and λ₂, centre error, times and traffic ≥ 0 "
            "(with 2 seeds it is their range)")  # fmt: skip


def _intro(cfg: Config, variants: list[Variant], wall_s: float) -> list[str]:
    """The title and the paragraph saying what was run."""
    duration = cfg.duration_s if cfg.duration_s is not None else "scenario default"
    return ["# Reproduction of the paper's results", "",
            f"Seeds 0..{cfg.seeds - 1}, L = {', '.join(map(str, cfg.Ls))}, failure at "
            f"t = {cfg.t_fail_s:g} s, recovery window {cfg.window_s:g} s, duration "
            f"{duration}; wall time {wall_s:.1f} s. Bands and every CI: {_ci_words()}; "
            "circle packing: one deterministic placement, no band. Variants: "
            + "; ".join(f"**{v.name}** = {v.label}" for v in variants) + ".", ""]  # fmt: skip


def _claims_section(claims: dict[str, list[dict]], variants: list[Variant]) -> list[str]:
    """The default variant's full claims table, then each claim's verdict per variant."""
    main = claims[variants[0].name]
    lines = [f"## Claims ({variants[0].label})", ""]
    lines += _table(["claim", "measured", "CI (95 %)", "verdict", "rule"],
                    [[r[k] for k in CLAIM_KEYS] for r in main])  # fmt: skip
    lines += ["", "## The same claims for every variant", ""]
    lines += _table(["claim", *(v.name for v in variants)],
                    [[row["claim"], *(f"**{claims[v.name][k]['verdict']}**: "
                                      f"{claims[v.name][k]['measured']}" for v in variants)]
                     for k, row in enumerate(main)])  # fmt: skip
    return lines


def _additions_section(additions: dict[str, list[dict]], variants: list[Variant],
                       cfg: Config) -> list[str]:  # fmt: skip
    """Our additions: targeted against random failure of the same fraction, per variant."""
    lines = ["", "## Our additions: targeted against random failure", "",
             f"Targeted: the {round(100 * cfg.targeted)} % best-connected MAPs fail at "
             f"t = {cfg.t_fail_s:g} s (method §9). Ratios as in the claims table.",
             ""]  # fmt: skip
    return lines + _table(["variant", "failure", "coverage ratio",
                           "information penetration ratio", "connected at the end",
                           "λ₂ at the end"],
                          [[v.name, *(r[k] for k in ADDITION_KEYS)]
                           for v in variants for r in additions[v.name]])  # fmt: skip


def _outage_section(rows: list[dict[str, Any]], cfg: Config) -> list[str]:
    """The ground-outage experiment: what its arms are, how each cell is computed, the
    table (a row per arm)."""
    pct = round(100 * FAILURE_FRACTION)
    lines = ["", f"## Ground outage at t = {cfg.t_fail_s:g} s: ground against consensus "
             "centres", "",
             f"Co-simulated (bump radio, autopilot vehicles), MSD groups drifting (scenario "
             f"{SCENARIO}), seeds 0..{cfg.outage_seeds - 1}. Settings: "
             + "; ".join(f"**{s.name}** = {s.label}" for s in SETTINGS)
             + f" (the station and its link die at t = {cfg.t_fail_s:g} s; the MAPs keep "
             "the last centres they heard; consensus: the MAPs agree by push-sum over the "
             f"beacons). Each also with {pct} % of the MAPs failing at random at "
             f"t = {cfg.t_fail_s:g} s. Cells: mean [95 % bootstrap CI, as above] over "
             f"seeds of the metric's mean over the last {cfg.window_s:g} s of each run; connected "
             "seeds: components == 1 at the end; centre error: distance of the centres a "
             "MAP holds to the centralised Lloyd centres of all MSDs (mean over alive "
             "MAPs); centre spread: center_disagreement_m; time to agree: the first sample "
             f"time from which the spread stays ≤ {AGREE_M:g} m to the end of the run, over "
             "the seeds where it does (a count when not all; \"never\" when none); "
             "consensus traffic: consensus_bytes_per_s, mean over the run.", ""]  # fmt: skip
    return lines + _table(["arm", *(h for _, h in OUTAGE_COLUMNS)],
                          [[r["arm"], *(r[k] for k, _ in OUTAGE_COLUMNS)]
                           for r in rows])  # fmt: skip


def _figures_section(figures: list[Path]) -> list[str]:
    """Each figure under its own heading, linked by its file name."""
    lines = ["", "## Figures", ""]
    for p in figures:
        lines += [f"### {p.stem}", "", f"![{p.stem}]({p.name})", ""]
    return lines


def write_markdown(out: Path, report: dict[str, Any], figures: list[Path], cfg: Config,
                   wall_s: float) -> Path:  # fmt: skip
    """REPRODUCTION.md: the claims table of the default variant, every variant's verdicts,
    our additions, the ground outage (when run), the figures."""
    variants = [v for v in cfg.chosen() if v.name in report["claims"]]
    outage = report.get("ground_outage")
    lines = [*_intro(cfg, variants, wall_s), *_claims_section(report["claims"], variants),
             *_additions_section(report["additions"], variants, cfg),
             *(_outage_section(outage, cfg) if outage else []),
             *_figures_section(figures)]  # fmt: skip
    path = out / "REPRODUCTION.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def write_claims_json(out: Path, cfg: Config, report: dict[str, Any],
                      configs: dict[str, dict[str, Any]], timings: dict[str, float],
                      wall_s: float) -> Path:  # fmt: skip
    """claims.json: the configuration, the default variant's claims, every variant's claims
    and additions, the ground outage's rows (text cells and their [mean, low, high]), the
    placements' metrics at L = CONFIG_L, the timings in s."""
    main = report["claims"][cfg.chosen()[0].name]
    placed = {m: {k: c[k] for k in (*METRICS, "components")} for m, c in configs.items()}
    path = out / "claims.json"
    path.write_text(json.dumps(
        {"config": asdict(cfg), "claims": main, "variants": report["claims"],
         "additions": report["additions"], "ground_outage": report.get("ground_outage"),
         "configurations": placed, "timings": timings, "wall_s": wall_s},
        indent=1) + "\n", encoding="utf-8")  # fmt: skip
    return path
