"""The paper's results, quantitatively: the kernel on Table I reaches what method.md §12 and
docs/results.md report (near-full coverage, a connected MAP graph) — on several seeds,
over the whole 25 s, and it recovers after the failure scenario's 20 % loss."""

from __future__ import annotations

import numpy as np
import pytest

from cosim import scenarios
from cosim.observe.output import recovery
from cosim.sim.kernel import Kernel


@pytest.fixture(scope="module")
def paper_runs():
    prm = scenarios.load("paper").params
    return prm, [Kernel(prm, seed).run() for seed in range(4)]


def test_paper_swarm_covers_the_msds_and_ends_connected(paper_runs):
    """Seeds 0–3 at t = 25 s: coverage ≥ 0.96 (results.md: min 0.972 over seeds 0–9),
    one component with λ2 > 0, information penetration ≥ 0.8 (median 0.834)."""
    _, results = paper_runs
    for seed, result in enumerate(results):
        first, last = result.samples[0], result.samples[-1]
        assert last.t_s == 25.0
        assert last.coverage >= 0.96, (seed, last)
        assert last.components == 1 and last.fiedler > 0.0, (seed, last)
        assert last.info_penetration >= 0.8, (seed, last)
        assert last.coverage > first.coverage + 0.1, (seed, first, last)


def test_paper_coverage_settles(paper_runs):
    """The last 5 s are steady: coverage varies by < 0.02 and no MAP is lost."""
    _, results = paper_runs
    for result in results:
        tail = np.array([s.coverage for s in result.samples if s.t_s >= 20.0])
        assert tail.max() - tail.min() < 0.02
        assert all(s.alive_maps == 80 for s in result.samples)


def test_paper_failure_recovers_most_coverage():
    """`paper-failure-20` (16 of 80 MAPs lost at 10 s): the last 5 s keep ≥ 95 % of the
    coverage of the 5 s before the failure, on seeds 0–2."""
    prm = scenarios.load("paper-failure-20").params
    for seed in range(3):
        result = Kernel(prm, seed).run()
        assert result.samples[-1].alive_maps == 64
        ratios = recovery(result.samples, 10.0, prm.window_s)
        assert ratios["coverage"] >= 0.95, (seed, ratios)
