"""`cosim reproduce`: the paper's results section — figures, and its claims beside our numbers.

    cosim reproduce [--out DIR] [--seeds N] [--quick] [--workers N]
                    [--scheduler ADDRESS | --local-cluster]

Everything is done for four variants of the proposed method (`VARIANTS`): the kernel
under each `pair_force` reading (repulsive, the default, and lattice), the method
co-simulated with the bump radio and autopilot vehicles, and the same co-simulation with
the cluster centres agreed by the MAPs themselves (`centers = "consensus"`, no ground
station). Writes into DIR (default out/reproduce):

* resilience: `resilience-{coverage,info_penetration,fiedler}.png` — each metric against
  time for 0/10/20/30/40 % random MAP failure (and 20 % targeted, dashed) at t = 10 s,
  seeds 0..N−1, a panel per variant; mean line and 95 % bootstrap percentile band of the
  mean over seeds (`stats.mean_ci`). Run as sweep files (`DIR/sweeps/resilience[-VARIANT].toml` →
  `DIR/resilience[-VARIANT]/`, through `cosim.app.sweep.run_sweep`);
* comparison: `comparison-{coverage,fiedler,info_penetration}.png` — each metric
  against L for the proposed method (sweeps over L with static MSDs,
  `DIR/comparison[-VARIANT]/`, a line per variant), p-median (seeds 0..N−1) and circle
  packing (deterministic, seed 0's MSDs), via `cosim.app.place.place` + `evaluate`
  (`DIR/baselines.json`); and `configurations-L80.png`, the three methods' final
  placements side by side at L = 80;
* the ground outage (`outage`): co-simulated, MSD groups drifting, the ground station
  dying at t = 10 s against centres by consensus, each with and without 20 % MAP
  failure, 20 seeds (`DIR/outage-SETTING/`); `outage-{center-error,coverage}.png` and a
  table of coverage, penetration, λ₂, connected seeds, centre error, centre spread, time
  to agree and consensus traffic;
* `claims.json` and `REPRODUCTION.md`: the figures and the claims table, each verdict
  computed by a rule function of `verdicts` (the Markdown states each rule), for every
  variant; our additions (targeted against random failure); the ground-outage table.

Sweeps and baselines run on a local process pool, or on dask.distributed with
`--scheduler`/`--local-cluster` (one LocalCluster for the whole reproduction). Finished
sweep runs are kept (DIR/*/runs/), so a rerun only redoes the baselines.

The modules, one subject each: `verdicts` (the rules and their thresholds), `stats`
(bands over seeds, recovery ratios, last-window means, settling times), `experiments`
(the variants, the configuration, the sweeps and baselines run), `claimtable` (the
claims table and our additions), `outage` (the ground-outage experiment: its arms, its
sweeps, its table), `plots` (the figures), `report` (claims.json, REPRODUCTION.md) and
`pipeline` (`reproduce`, all of it in order). Every name is importable from the package
itself.
"""

from __future__ import annotations

from cosim.app.reproduce.claimtable import additions, claims
from cosim.app.reproduce.experiments import (
    CONFIG_L,
    METRICS,
    RANDOM_FRACTIONS,
    VARIANTS,
    Config,
    ReproduceError,
    Variant,
    _run_sweep_file,
    _sweep_toml,
    comparison_data,
    configurations,
    resilience_data,
    run_baselines,
    run_variant,
)
from cosim.app.reproduce.outage import (
    AGREE_M,
    FAILURE_FRACTION,
    SETTINGS,
    Arm,
    Setting,
    arms,
    outage_data,
    outage_rows,
    run_outage,
)
from cosim.app.reproduce.pipeline import reproduce
from cosim.app.reproduce.plots import (
    LABELS,
    METHOD_COLORS,
    SETTING_COLORS,
    VARIANT_STYLES,
    plot_comparison,
    plot_configurations,
    plot_outage,
    plot_resilience,
)
from cosim.app.reproduce.report import write_claims_json, write_markdown
from cosim.app.reproduce.stats import (
    ci_text,
    last_window_means,
    mean_ci,
    recovery_ratios,
    settle_times_s,
)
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

__all__ = [
    "AGREE_M",
    "CONFIG_L",
    "CONNECTED_NOT",
    "CONNECTED_OK",
    "FAILURE_FRACTION",
    "FULL_COVERAGE",
    "HIGH_PENETRATION",
    "LABELS",
    "METHOD_COLORS",
    "METRICS",
    "PENETRATION_OK",
    "RANDOM_FRACTIONS",
    "RESTORED",
    "SETTINGS",
    "SETTING_COLORS",
    "SPIKE_OK",
    "SPIKE_PARTLY",
    "SPIKE_T",
    "VARIANTS",
    "VARIANT_STYLES",
    "Arm",
    "Config",
    "ReproduceError",
    "Setting",
    "Variant",
    "_run_sweep_file",
    "_sweep_toml",
    "additions",
    "arms",
    "ci_text",
    "claims",
    "comparison_data",
    "configurations",
    "last_window_means",
    "mean_ci",
    "outage_data",
    "outage_rows",
    "plot_comparison",
    "plot_configurations",
    "plot_outage",
    "plot_resilience",
    "recovery_ratios",
    "reproduce",
    "resilience_data",
    "run_baselines",
    "run_outage",
    "run_variant",
    "settle_times_s",
    "smallest_l_connected_from",
    "smallest_l_reaching",
    "verdict_above",
    "verdict_all_at_least",
    "verdict_except_last",
    "verdict_except_last_ci",
    "verdict_fewer",
    "verdict_near",
    "verdict_never",
    "verdict_share",
    "write_claims_json",
    "write_markdown",
]
