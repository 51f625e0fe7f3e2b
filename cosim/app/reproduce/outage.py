"""The ground-outage experiment: does the swarm keep good cluster centres when the ground
station dies, and do the MAPs' own centres (consensus) replace it?

Co-simulated (Ψ repulsive, bump radio, autopilot vehicles) over the group-mobility
scenario — the three MSD groups drift toward goal points at 1 m/s, so centres heard
once go stale — seeds 0..N−1 (`Config.outage_seeds`). Three centre settings, each run
without failure and with 20 % random MAP failure at the outage time (`Config.t_fail_s`),
six arms in all:

* **ground** — the ground station broadcasts the k centres all run long;
* **ground-outage** — the station and its link die at `t_fail_s` (the
  paper-ground-outage scenario); the MAPs keep the last centres they heard;
* **consensus** — no ground station: the MAPs agree on the centres by push-sum over the
  D2D beacons (`cosim.swarm.consensus`).

Each setting is one sweep file (`DIR/sweeps/outage-SETTING.toml`, its grid the two
failure lists) run through `experiments._run_sweep_file`, so finished runs are kept and
the pool or dask workers are used as for the other sweeps. Per arm the table gives the
mean and 95 % bootstrap percentile interval over seeds (`stats.mean_ci`: within the
seeds' range, so within each metric's) of each metric's mean over the last `window_s`
of the run, the seeds in one component at the end, the time
to agree (`stats.settle_times_s` with `AGREE_M`) and the consensus traffic.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cosim.app.reproduce.experiments import Config, _run_sweep_file, _sweep_toml
from cosim.app.reproduce.stats import ci_text, last_window_means, mean_ci, settle_times_s

SCENARIO = "group-mobility"
FIXED: dict[str, Any] = {"pair_force": "repulsive", "radio_model": "bump",
                         "vehicle_model": "autopilot"}  # fmt: skip
FAILURE_FRACTION = 0.2  # the arms "with failures": random MAP failure at the outage time
AGREE_M = 1.0  # the MAPs agree when the spread of their centres stays within this [m]
SERIES = ("coverage", "info_penetration", "fiedler", "components", "center_error_m",
          "center_disagreement_m", "consensus_bytes_per_s")  # fmt: skip
WINDOWED = ("coverage", "info_penetration", "fiedler", "center_error_m",
            "center_disagreement_m")  # the table's last-window means  # fmt: skip

Records = dict[str, list[dict]]  # arm name → sweep records
Outage = dict[str, dict[str, Any]]  # arm name → t and per-seed arrays of SERIES


@dataclass(frozen=True)
class Setting:
    """Where the MAPs' centres come from, and whether the ground station dies."""

    name: str
    label: str
    centers: str
    outage: bool = False

    def fixed(self, cfg: Config) -> dict[str, Any]:
        """The scenario keys of this setting (the outage at the configuration's t_fail_s)."""
        keys: dict[str, Any] = {"centers": self.centers}
        if self.outage:
            keys["ground_outage"] = cfg.t_fail_s
        return keys


SETTINGS = (
    Setting("ground", "ground centres", "ground"),
    Setting("ground-outage", "ground centres, station dies", "ground", outage=True),
    Setting("consensus", "consensus centres, no station", "consensus"),
)


@dataclass(frozen=True)
class Arm:
    """One row of the table: a centre setting, without or with MAP failures."""

    name: str
    label: str
    setting: str
    failed: bool


def _failures(cfg: Config, failed: bool) -> list[dict[str, Any]]:
    """An arm's failures: none, or FAILURE_FRACTION of the MAPs at random at t_fail_s."""
    return [{"t_s": cfg.t_fail_s, "fraction": FAILURE_FRACTION, "kind": "random"}] if failed else []


def arms(cfg: Config) -> list[Arm]:
    """Every arm, in the table's order: each setting, then each with failures."""
    pct = round(100 * FAILURE_FRACTION)
    return [Arm(s.name + (f"-failure-{pct}" if failed else ""),
                s.label + (f", {pct} % MAP failure" if failed else ""), s.name, failed)
            for failed in (False, True) for s in SETTINGS]  # fmt: skip


def run_outage(cfg: Config, out: Path, opts: dict[str, Any]) -> tuple[Records, float]:
    """Each setting's sweep (its grid: without and with failures): the records by arm
    name, and the wall time in s."""
    t0 = time.perf_counter()
    fixed: dict[str, Any] = {"window_s": cfg.window_s, **FIXED}
    if cfg.duration_s is not None:
        fixed["duration_s"] = cfg.duration_s
    records: Records = {a.name: [] for a in arms(cfg)}
    for s in SETTINGS:
        own = {json.dumps(_failures(cfg, a.failed), sort_keys=True): a.name
               for a in arms(cfg) if a.setting == s.name}  # fmt: skip
        grid = {"failures": [_failures(cfg, False), _failures(cfg, True)]}
        text = _sweep_toml(grid, {**fixed, **s.fixed(cfg)}, cfg.outage_seeds, "cosim", SCENARIO)
        for rec in _run_sweep_file(out, f"outage-{s.name}", text, opts):
            records[own[json.dumps(rec["grid"]["failures"], sort_keys=True)]].append(rec)
    return records, time.perf_counter() - t0


def outage_data(records: Records) -> Outage:
    """Per arm: the sample times and a (seeds, samples) array of each of SERIES."""
    data: Outage = {}
    for name, recs in records.items():
        recs = sorted(recs, key=lambda r: r["seed"])
        if not recs:
            continue
        d: dict[str, Any] = {"t": np.array(recs[0]["samples"]["t_s"]),
                             "seeds": [r["seed"] for r in recs]}  # fmt: skip
        for m in SERIES:
            d[m] = np.array([r["samples"][m] for r in recs], dtype=float)
        data[name] = d
    return data


# ---------------------------------------------------------------- the table


def _band(values: np.ndarray) -> list[float | None]:
    """[mean, low, high] of the 95 % interval over seeds, for claims.json (None for NaN:
    no seed had a value, so the file stays standard JSON)."""
    return [None if np.isnan(x) else float(x) for x in mean_ci(values)]


def _agree_text(times_s: np.ndarray) -> str:
    """The time-to-agree cell: the interval over the seeds that agreed, with their count
    when some did not; "never" when none did."""
    agreed = int(np.sum(~np.isnan(times_s)))
    n = len(times_s)
    if agreed == 0:
        return f"never (0/{n} seeds)"
    text = ci_text(times_s[~np.isnan(times_s)])
    return text if agreed == n else f"{text} ({agreed}/{n} seeds)"


def _arm_row(arm: Arm, d: dict[str, Any], cfg: Config) -> dict[str, Any]:
    """One arm's row: text cells (as REPRODUCTION.md prints them) and their numbers."""
    t = d["t"]
    windowed = {m: last_window_means(t, d[m], cfg.window_s) for m in WINDOWED}
    traffic = np.nanmean(d["consensus_bytes_per_s"], axis=1)  # over the whole run
    agree = settle_times_s(t, d["center_disagreement_m"], AGREE_M)
    connected = int(np.sum(d["components"][:, -1] == 1))
    n = len(d["seeds"])
    return {
        "arm": arm.name, "label": arm.label, "seeds": n,
        **{m: ci_text(v) for m, v in windowed.items()},
        "connected_seeds": f"{connected}/{n}",
        "time_to_agree_s": _agree_text(agree),
        "consensus_bytes_per_s": ci_text(traffic),
        "numbers": {**{m: _band(v) for m, v in windowed.items()},
                    "connected_seeds": connected,
                    "agreed_seeds": int(np.sum(~np.isnan(agree))),
                    "time_to_agree_s": _band(agree),
                    "consensus_bytes_per_s": _band(traffic)},
    }  # fmt: skip


def outage_rows(cfg: Config, data: Outage) -> list[dict[str, Any]]:
    """The ground-outage table: a row per arm that was run, in the order of `arms`."""
    return [_arm_row(a, data[a.name], cfg) for a in arms(cfg) if a.name in data]
