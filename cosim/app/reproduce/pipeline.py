"""`reproduce`: run every experiment, then judge the claims, draw the figures and write
claims.json and REPRODUCTION.md — the one entry point the CLI calls.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from cosim.app.reproduce.claimtable import additions, claims
from cosim.app.reproduce.experiments import (
    Config,
    comparison_data,
    configurations,
    resilience_data,
    run_baselines,
    run_variant,
)
from cosim.app.reproduce.outage import FIXED as OUTAGE_FIXED
from cosim.app.reproduce.outage import SCENARIO as OUTAGE_SCENARIO
from cosim.app.reproduce.outage import SETTINGS as OUTAGE_SETTINGS
from cosim.app.reproduce.outage import outage_data, outage_rows, run_outage
from cosim.app.reproduce.plots import (
    plot_comparison,
    plot_configurations,
    plot_outage,
    plot_resilience,
)
from cosim.app.reproduce.report import write_claims_json, write_markdown


def planned_runs(cfg: Config) -> list[tuple[Any, str, int]]:
    """(parameters, mode, how many runs) of every distinct run of the sweeps `reproduce`
    starts (resilience and comparison per variant, the ground outage): what
    `check_sweep_resources` estimates before anything runs."""
    from cosim.core.toml_text import toml_literal
    from cosim.scenarios import load

    def params(scenario: str, keys: dict[str, Any]) -> Any:
        return load(scenario, [f"{k}={toml_literal(v)}" for k, v in keys.items()]).params

    cells = len(cfg.fractions) + (1 if cfg.targeted else 0)
    runs = []
    for v in cfg.chosen():
        fixed: dict[str, Any] = {"window_s": cfg.window_s, **dict(v.fixed)}
        if cfg.duration_s is not None:
            fixed["duration_s"] = cfg.duration_s
        runs.append((params("paper", fixed), v.mode, cells * cfg.seeds))
        static = {**fixed, "mobility": "static", "failures": []}
        runs += [(params("paper", {**static, "L": L}), v.mode, cfg.seeds) for L in cfg.Ls]
    if cfg.outage:
        fixed = {"window_s": cfg.window_s, **OUTAGE_FIXED}
        if cfg.duration_s is not None:
            fixed["duration_s"] = cfg.duration_s
        runs += [(params(OUTAGE_SCENARIO, {**fixed, **s.fixed(cfg)}), "cosim", 2 * cfg.outage_seeds)
                 for s in OUTAGE_SETTINGS]  # fmt: skip
    return runs


def _run_all(cfg: Config, out: Path, opts: dict[str, Any]) -> dict[str, Any]:
    """Every variant's sweeps, the baselines (also written to baselines.json), the
    configurations and the ground-outage experiment (if `cfg.outage`): the data of the
    tables and figures, and each phase's time in s."""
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
    outage = None
    if cfg.outage:
        records, timings["outage_s"] = run_outage(cfg, out, opts)
        outage = outage_data(records)
    return {"res": res, "comp": comp, "configs": configs, "outage": outage, "timings": timings}


def reproduce(out: Path, cfg: Config, workers: int = 2, scheduler: str | None = None,
              local_cluster: bool = False, quiet: bool = True, force: bool = False,
              checked: bool = False, threads: int | None = None) -> dict[str, Any]:  # fmt: skip
    """Run everything, write figures, claims.json and REPRODUCTION.md; return a report.
    With `local_cluster`, one LocalCluster serves every sweep and the baselines.
    First (unless `checked`, or on a remote `scheduler`) every run's resources, as
    `cosim run` checks one: per run × workers, refused in one line unless `force`.
    `threads` per run: `cosim.app.run_threads` (the cluster started here is local)."""
    if not checked and scheduler is None:
        from cosim.app.resources import check_sweep_resources

        check_sweep_resources(planned_runs(cfg), workers, force=force, what="reproduction",
                              threads=threads)  # fmt: skip
    if local_cluster:
        from cosim.app.run_threads import threads_per_run
        from cosim.app.sweep import dask_client

        per_run = threads_per_run(workers, threads, force=True)
        with dask_client(None, workers) as client:
            return reproduce(out, cfg, workers, client.scheduler.address, False, quiet,
                             checked=True, threads=per_run)  # fmt: skip
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    opts = {"workers": workers, "scheduler": scheduler, "local_cluster": False, "quiet": quiet,
            "check": False, "threads": threads}  # fmt: skip
    data = _run_all(cfg, out, opts)
    res, comp, timings = data["res"], data["comp"], data["timings"]
    figures = [*plot_resilience(res, cfg, out), *plot_comparison(comp, cfg, out),
               plot_configurations(data["configs"], out)]  # fmt: skip
    report: dict[str, Any] = {"claims": {n: claims(cfg, res[n], comp[n]) for n in res},
                              "additions": {n: additions(cfg, res[n]) for n in res}}  # fmt: skip
    if data["outage"] is not None:
        figures += plot_outage(data["outage"], cfg, out)
        report["ground_outage"] = outage_rows(cfg, data["outage"])
    wall_s = time.perf_counter() - t0
    write_claims_json(out, cfg, report, data["configs"], timings, wall_s)
    md = write_markdown(out, report, figures, cfg, wall_s)
    main = report["claims"][cfg.chosen()[0].name]
    return {"figures": figures, "markdown": md, "claims": main, "variants": report["claims"],
            "wall_s": wall_s, "timings": timings}  # fmt: skip
