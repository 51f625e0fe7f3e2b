"""Seed sweeps (`cosim.app.sweep`): the summary is medians (not means) of the per-seed
finals plus a count of seeds that end connected, and a parallel sweep's rows are the
per-seed runs themselves."""

from __future__ import annotations

import pytest

from cosim.app.sweep import run_one, summarise, sweep

MEDIAN_KEYS = ("coverage", "info_penetration", "fiedler", "alive_maps")


def _row(seed, coverage, info, fiedler, components, alive):
    return {
        "seed": seed,
        "wall_s": 0.5,
        "coverage": coverage,
        "info_penetration": info,
        "fiedler": fiedler,
        "components": components,
        "alive_maps": alive,
    }


def _median(values: list[float]) -> float:
    """Middle value of the sorted list; mean of the two middle ones for an even count."""
    v = sorted(values)
    n = len(v)
    return v[n // 2] if n % 2 else (v[n // 2 - 1] + v[n // 2]) / 2


def test_summarise_odd_count_takes_middle_value():
    """Three seeds, skewed so that mean ≠ median: the middle value is reported."""
    rows = [
        _row(0, 0.9, 0.30, 0.0, 1, 80),
        _row(1, 0.1, 0.90, 0.9, 2, 40),
        _row(2, 0.2, 0.33, 0.3, 1, 79),
    ]
    assert summarise(rows) == {
        "coverage": 0.2,  # mean would be 0.4
        "info_penetration": 0.33,
        "fiedler": 0.3,  # mean would be 0.4
        "alive_maps": 79,  # mean would be 66.33…
        "connected_seeds": 2,
        "seeds": 3,
    }


def test_summarise_even_count_averages_the_two_middle_values():
    """Four seeds: the median is the mean of the 2nd and 3rd sorted values, which
    differs from the mean of all four; seeds with components == 1 are counted."""
    rows = [
        _row(0, 1.0, 0.5, 0.25, 1, 80),
        _row(1, 2.0, 0.5, 0.75, 2, 64),
        _row(2, 10.0, 0.25, 0.0, 3, 70),
        _row(3, 4.0, 1.0, 0.5, 1, 72),
    ]
    assert summarise(rows) == {
        "coverage": 3.0,  # (2 + 4) / 2; mean would be 4.25
        "info_penetration": 0.5,  # (0.5 + 0.5) / 2; mean would be 0.5625
        "fiedler": 0.375,  # (0.25 + 0.5) / 2; same as the mean here
        "alive_maps": 71.0,  # (70 + 72) / 2; mean would be 71.5
        "connected_seeds": 2,
        "seeds": 4,
    }


def test_sweep_rows_are_the_seed_runs_and_medians_of_them():
    """A real 3-seed kernel sweep on 2 workers: each row equals run_one on that seed in
    this process (wall time aside), in seed order, and the summary holds the medians
    of those rows computed here by hand."""
    spec, overrides, seeds = "paper", ("duration_s=1.0", "M=300", "L=20"), [4, 0, 7]
    res = sweep(spec, seeds, overrides, mode="kernel", workers=2)
    assert (res["scenario"], res["mode"], res["overrides"]) == (spec, "kernel", list(overrides))
    direct = [run_one(spec, overrides, "kernel", s) for s in seeds]
    strip = [{k: v for k, v in r.items() if k != "wall_s"} for r in res["rows"]]
    assert strip == [{k: v for k, v in r.items() if k != "wall_s"} for r in direct]
    rows = res["rows"]
    expected = {k: _median([r[k] for r in rows]) for k in MEDIAN_KEYS}
    expected["connected_seeds"] = sum(1 for r in rows if r["components"] == 1)
    expected["seeds"] = 3
    assert res["median"] == expected
    cov = [r["coverage"] for r in rows]
    assert sum(cov) / 3 != pytest.approx(_median(cov), rel=1e-9)  # median ≠ mean: power
