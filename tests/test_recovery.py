"""Resilience ratios (`cosim.observe.output.recovery`, summary.json's "recovery"): each
metric's mean over the last window divided by its mean over the window before the
first failure, checked on scripted samples with hand-computed means and against a real
run's metrics.csv."""

from __future__ import annotations

import json
import math

import pytest

from cosim import scenarios
from cosim.app.runner import run_scenario
from cosim.core.types import Sample
from cosim.observe.output import read_metrics, recovery

NAMES = ("coverage", "info_penetration", "fiedler")


def _samples(values: dict[float, tuple[float, float, float]]) -> list[Sample]:
    """One Sample per time: (coverage, info_penetration, fiedler); other fields filler."""
    return [Sample(t, c, i, f, 10, f, 1, 0, 0) for t, (c, i, f) in sorted(values.items())]


# t = 0 … 10 s. With t_fail = 6 and window 3 the before window is t ∈ {3, 4, 5} and the
# last window t ∈ {8, 9, 10}; every sample outside them holds 100, which would move any
# mean it leaked into.
SCRIPT = {float(t): (100.0, 100.0, 100.0) for t in range(11)} | {
    3.0: (0.2, 0.5, 1.0),
    4.0: (0.4, 0.5, 2.0),
    5.0: (0.6, 0.5, 3.0),  # before means: 0.4, 0.5, 2.0
    8.0: (0.1, 0.9, 0.5),
    9.0: (0.2, 0.9, 0.5),
    10.0: (0.3, 0.9, 0.5),  # last means: 0.2, 0.9, 0.5
}


def test_recovery_is_last_mean_over_before_mean():
    """Ratios are after / before, per metric (0.2/0.4, 0.9/0.5, 0.5/2.0), with a 3 s
    window: before is [t_fail − 3, t_fail) (t = 3 in, t = 6 out) and last is
    (t_end − 3, t_end] (t = 7 out), so both hold three samples."""
    out = recovery(_samples(SCRIPT), t_fail_s=6.0, window_s=3.0)
    assert out == pytest.approx({"coverage": 0.5, "info_penetration": 1.8, "fiedler": 0.25})


def test_recovery_window_length_is_a_parameter():
    """window_s = 1.5 on the same script: before = {5} (4.5 ≤ t < 6), last = {9, 10}."""
    out = recovery(_samples(SCRIPT), t_fail_s=6.0, window_s=1.5)
    expected = {"coverage": 0.25 / 0.6, "info_penetration": 1.8, "fiedler": 0.5 / 3}
    assert out == pytest.approx(expected)


def test_recovery_before_boundary_sample_counts():
    """With window 2 the before window is [4, 6): the sample at t = 4 (exactly
    t_fail − window) is in, the one at t = 6 (the failure instant) is out; the last
    window (8, 10] leaves t = 8 out."""
    out = recovery(_samples(SCRIPT), t_fail_s=6.0, window_s=2.0)
    # before: t ∈ {4, 5} → means 0.5, 0.5, 2.5; last: t ∈ {9, 10} → 0.25, 0.9, 0.5
    assert out == pytest.approx({"coverage": 0.5, "info_penetration": 1.8, "fiedler": 0.2})


def test_recovery_empty_before_window_is_nan():
    """No sample before the failure (it happens at the first sample) → NaN everywhere."""
    out = recovery(_samples(SCRIPT), t_fail_s=0.0, window_s=3.0)
    assert set(out) == set(NAMES)
    assert all(math.isnan(v) for v in out.values())


def test_recovery_no_samples_is_nan():
    """An empty run (no samples at all) gives NaN ratios, not an error."""
    out = recovery([], t_fail_s=6.0, window_s=3.0)
    assert set(out) == set(NAMES)
    assert all(math.isnan(v) for v in out.values())


def test_recovery_zero_before_mean_is_nan():
    """A metric whose before-window mean is 0 gives NaN; the others are unaffected."""
    script = SCRIPT | {t: (SCRIPT[t][0], SCRIPT[t][1], 0.0) for t in (3.0, 4.0, 5.0)}
    out = recovery(_samples(script), t_fail_s=6.0, window_s=3.0)
    assert out["coverage"] == pytest.approx(0.5)
    assert out["info_penetration"] == pytest.approx(1.8)
    assert math.isnan(out["fiedler"])


def _hand_recovery(m: dict, t_fail_s: float, window_s: float, period_s: float) -> dict:
    """Ratios from metrics.csv columns, by sample index on the period grid, in plain
    Python: before = [t_fail − w, t_fail), last = (t_end − w, t_end]."""
    k = [round(t / period_s) for t in m["t_s"]]
    k_fail, k_w, k_end = round(t_fail_s / period_s), round(window_s / period_s), k[-1]
    before = [n for n, kk in enumerate(k) if k_fail - k_w <= kk < k_fail]
    last = [n for n, kk in enumerate(k) if kk > k_end - k_w]
    assert len(before) == len(last) == k_w
    out = {}
    for name in NAMES:
        b = math.fsum(float(m[name][n]) for n in before) / len(before)
        a = math.fsum(float(m[name][n]) for n in last) / len(last)
        out[name] = a / b
    return out


def test_summary_recovery_matches_metrics_csv(tmp_path):
    """A kernel run with a 20 % failure at t = 10 s: summary.json's "recovery" equals
    the ratios recomputed from its own metrics.csv, for the default 5 s window and a
    2 s one (which leaves the run unchanged but moves both windows). The full Table I
    swarm (~0.3 s in the kernel) keeps λ₂ > 0 before the failure: every ratio finite."""
    base = ["duration_s=14.0"]
    got = {}
    for w in (5.0, 2.0):
        out = tmp_path / f"w{w}"
        scenario = scenarios.load("paper-failure-20", [*base, f"window_s={w}"])
        run_scenario(scenario, 0, out, mode="kernel", figures=False)
        m = read_metrics(out / "metrics.csv")
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
        expected = _hand_recovery(m, 10.0, w, 0.1)
        assert summary["recovery"] == pytest.approx(expected, rel=1e-12, abs=0)
        assert all(v != pytest.approx(1.0, abs=1e-6) for v in expected.values())  # power
        got[w] = (summary["recovery"], (out / "metrics.csv").read_bytes())
    assert got[5.0][1] == got[2.0][1]  # same run …
    assert all(got[5.0][0][n] != pytest.approx(got[2.0][0][n], rel=1e-9) for n in NAMES)
