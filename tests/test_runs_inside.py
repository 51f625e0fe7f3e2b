"""Scenario features checked inside whole runs, not only in their own module: a
jamming disk silences the D2D radio of a co-simulation for exactly its interval, and
`kmeans_iters` Lloyd iterations happen at every kernel step."""

from __future__ import annotations

import json
import math
from itertools import pairwise

import numpy as np

from cosim import scenarios
from cosim.app.runner import run_scenario
from cosim.observe.output import read_metrics
from cosim.sim.kernel import Kernel
from tests.reference.law import lloyd

JAM = "jamming=[{center_m=[0.0, 0.0], radius_m=1000.0, t_start_s=1.0, t_end_s=2.0}]"


def test_jamming_override_parses_as_inline_tables():
    """The --set text of a jamming list (TOML inline tables) loads as one event."""
    (e,) = scenarios.load("paper", [JAM]).params.jamming
    assert (e.center_m, e.radius_m, e.t_start_s, e.t_end_s) == ((0.0, 0.0), 1000.0, 1.0, 2.0)


def test_jamming_silences_every_map_during_its_interval(tmp_path):
    """A 1 km disk (every MAP inside) jammed over [1, 2) s of a 3 s co-simulation: the
    per-window delivery ratio is 0 (or NaN: nothing sent) for every sample window
    (t − 0.1, t] inside the interval, clearly above 0 before and after, and the
    summary's events record the start and the end."""
    scenario = scenarios.load("paper", ["duration_s=3.0", "M=200", "L=20", JAM])
    summary = run_scenario(scenario, 0, tmp_path, mode="cosim", figures=False)
    m = read_metrics(tmp_path / "metrics.csv")
    k = np.round(m["t_s"] * 10).astype(int)  # sample index on the 0.1 s grid
    pdr = m["pdr"]
    inside = pdr[(k >= 11) & (k <= 19)]  # windows (1.0, 1.1] … (1.8, 1.9]
    assert len(inside) == 9
    assert all(p == 0.0 or math.isnan(p) for p in inside), inside
    before, after = pdr[(k >= 1) & (k <= 9)], pdr[k >= 21]
    for name, part in (("before", before), ("after", after)):
        assert not np.isnan(part).any(), (name, part)
        assert part.min() > 0.0 and part.mean() > 0.2, (name, part)
    kinds = [(e["kind"], e["t_s"]) for e in summary["events"]]
    assert kinds == [("jamming_start", 1.0), ("jamming_end", 2.0)]
    on_disk = json.loads((tmp_path / "summary.json").read_text(encoding="utf-8"))
    assert [(e["kind"], e["t_s"]) for e in on_disk["events"]] == kinds


def test_kernel_runs_kmeans_iters_lloyd_iterations_per_step():
    """kmeans_iters = 3, a sample every step: the centres seen at sample k+1 are
    exactly three Lloyd iterations (numpy reference) from the centres seen at sample k
    on the MSDs seen at sample k+1 (step order: centres → sample → … → MSDs move, as
    the co-simulation's). Eight centres and 5 m MSD steps keep the labels changing, so
    one iteration would give other centres."""
    overrides = ["duration_s=0.3", "M=400", "L=20", "k=8", "s=5.0", "kmeans_iters=3"]
    params = scenarios.load("paper", [*overrides, "sample_period_s=0.01"]).params
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    Kernel(params, 0).run(
        on_sample=lambda snap: seen.append((snap.world.y.copy(), snap.world.centers.copy()))
    )
    assert len(seen) == 31
    differs_from_one = 0
    for (_, c), (y_next, c_next) in pairwise(seen):
        np.testing.assert_array_equal(c_next, lloyd(y_next, c, 3))
        differs_from_one += not np.array_equal(c_next, lloyd(y_next, c, 1))
    assert differs_from_one >= 10  # the test has power against a single iteration
