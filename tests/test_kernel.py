"""The synchronous kernel (method.md §4–§10): loop against an independent re-implementation,
determinism, failures and the paper's qualitative result on a short run."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from cosim import scenarios
from cosim.core.params import FailureEvent, Params
from cosim.sim.kernel import Kernel, RunResult
from cosim.sim.world import initial_world, world_mobility


def _nx_lambda2(W: np.ndarray) -> float:
    G = nx.from_numpy_array(W)
    return nx.algebraic_connectivity(G, weight="weight", method="tracemin_lu", tol=1e-12)


def _weights(ref, q, prm) -> np.ndarray:
    d = np.sqrt(((q[:, None] - q[None]) ** 2).sum(-1))
    W = np.zeros_like(d)
    for i in range(len(q)):
        for j in range(len(q)):
            if i != j:
                W[i, j] = ref.link(d[i, j], prm)
    return W


class Recorder:
    """Keeps copies of what the kernel shows at each sample."""

    def __init__(self) -> None:
        self.snaps: list[dict] = []

    def __call__(self, snap) -> None:
        self.snaps.append(
            {
                "t": snap.t_s,
                "q": snap.world.q.copy(),
                "p": snap.world.p.copy(),
                "y": snap.world.y.copy(),
                "alive": snap.world.alive.copy(),
                "n_users": snap.n_users.copy(),
                "sample": snap.sample,
            }
        )


# --- the initial world ------------------------------------------------------------------


def test_adding_a_map_leaves_msds_unchanged():
    w80 = initial_world(Params(L=80), 0)
    w81 = initial_world(Params(L=81), 0)
    np.testing.assert_array_equal(w80.y, w81.y)
    np.testing.assert_array_equal(w80.group, w81.group)
    assert w80.q.shape == (80, 2) and w81.q.shape == (81, 2)
    assert not np.array_equal(initial_world(Params(), 1).y, w80.y)
    np.testing.assert_array_equal(initial_world(Params(), 0).y, w80.y)  # same seed, same MSDs


def test_initial_world_follows_the_scenario(ref):
    prm = Params()
    w = initial_world(prm, 4)
    assert w.y.shape == (2000, 2) and w.alive.all() and np.isnan(w.fail_time_s).all()
    assert np.all((w.q >= -100) & (w.q <= 100))
    assert np.all((w.p >= -2) & (w.p <= -1))
    # the mixture: each component's sample mean and variance near its parameters
    for g, (mean, var) in enumerate(zip(prm.msd_means_m, prm.msd_vars_m2, strict=True)):
        pts = w.y[w.group == g]
        assert 500 < len(pts) < 840  # equal weights: 2000/3 ± 6σ
        se = np.sqrt(np.asarray(var) / len(pts))
        assert np.all(np.abs(pts.mean(axis=0) - mean) < 5 * se)
        assert np.all(np.abs(pts.var(axis=0) / np.asarray(var) - 1) < 0.25)
    # centres from k-means run to convergence: a fixed point of Lloyd's step
    assert w.centers.shape == (3, 2)
    np.testing.assert_allclose(ref.lloyd_step(w.y, w.centers), w.centers, atol=1e-9)


def test_random_walk_statistics():
    prm = Params(s=0.2)
    w = initial_world(prm, 0)
    mob = world_mobility(prm, w, 0)
    y0 = w.y.copy()
    y = y0
    for _ in range(30):
        y1 = mob.step(y)
        assert np.abs(y1 - y).max() <= 0.2  # each step inside s·[−1, 1]²
        y = y1
    np.testing.assert_array_equal(w.y, y0)  # never in place
    # 30 steps of U(−s, s): per-coordinate variance 30 s²/3 = 0.4
    disp = (y - y0).ravel()
    assert abs(disp.var() / 0.4 - 1) < 0.1
    assert abs(disp.mean()) < 5 * np.sqrt(0.4 / disp.size)


def test_static_and_group_drift_mobility():
    prm = Params(mobility="static")
    w = initial_world(prm, 0)
    mob = world_mobility(prm, w, 0)
    np.testing.assert_array_equal(mob.step(w.y), w.y)

    prm = Params(mobility="group-drift", group_speed_mps=1.0)
    w = initial_world(prm, 0)
    mob = world_mobility(prm, w, 0)
    y = w.y
    for _ in range(50):  # 0.5 s at 1 m/s: each group's mean moves 0.5 m toward its goal
        y = mob.step(y)
    for g, goal in enumerate(prm.group_goals_m):
        m0, m1 = w.y[w.group == g].mean(axis=0), y[w.group == g].mean(axis=0)
        unit = (np.asarray(goal) - m0) / np.linalg.norm(np.asarray(goal) - m0)
        np.testing.assert_allclose(m1 - m0, 0.5 * unit, atol=0.05)


# --- the loop against an independent re-implementation ------------------------------------


@pytest.mark.parametrize("pf", ["repulsive", "lattice"])
def test_kernel_equals_bruteforce_loop(ref, pf):
    # static MSDs make the run deterministic given the initial world; L small keeps the
    # O(L²) oracle cheap. Order of a step (kernel docstring): matching → centres → control
    # → ZOH, with control using the updated centres.
    prm = Params(
        mobility="static", L=40, M=800, duration_s=0.25, pair_force=pf, init_pos_box_m=(-60.0, 60.0)
    )
    w0 = initial_world(prm, 11)
    q, p, c = w0.q.copy(), w0.p.copy(), w0.centers.copy()
    counts = []
    for _ in range(prm.n_steps):
        _, n_users, served = ref.match_nearest(w0.y, q, prm)
        counts.append(served)
        c = ref.lloyd_step(w0.y, c)
        u = ref.control(q, p, n_users, c, prm)
        q, p = q + prm.ts * p + 0.5 * prm.ts**2 * u, p + prm.ts * u
    result = Kernel(prm, 11).run()
    assert isinstance(result, RunResult)
    assert result.steps == 25
    np.testing.assert_allclose(result.world.q, q, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(result.world.p, p, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(result.world.centers, c, atol=1e-9)
    assert [s.t_s for s in result.samples] == [0.0, 0.1, 0.2, 0.25]
    assert [s.served_msds for s in result.samples[:3]] == [counts[0], counts[10], counts[20]]


def test_sampling_times_and_result():
    prm = Params(duration_s=0.55, sample_period_s=0.1, L=10, M=200)
    seen = []
    result = Kernel(prm, 0).run(on_sample=lambda s: seen.append(s.t_s), progress=None)
    times = [s.t_s for s in result.samples]
    assert times == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.55])
    assert seen == times
    assert result.steps == 55
    assert result.events == []
    assert result.world.alive.all()


def test_progress_hook_is_monotone():
    fractions = []
    Kernel(Params(duration_s=0.3, L=5, M=100), 0).run(progress=fractions.append)
    assert fractions and fractions == sorted(fractions)
    assert fractions[0] > 0.0 and fractions[-1] == 1.0  # the last step done: 100 %


def test_same_seed_same_run_other_seed_differs():
    prm = Params(duration_s=0.5)
    a, b = Kernel(prm, 3).run(), Kernel(prm, 3).run()
    assert a.samples == b.samples
    np.testing.assert_array_equal(a.world.q, b.world.q)
    c = Kernel(prm, 4).run()
    assert c.samples != a.samples


# --- the paper's result on a short run ----------------------------------------------------


@pytest.fixture(scope="module")
def paper_run():
    """The paper scenario, seed 0, 8 s: samples and recorded snapshots."""
    prm = scenarios.load("paper", ["duration_s=8"]).params
    rec = Recorder()
    result = Kernel(prm, 0).run(on_sample=rec)
    return prm, result, rec.snaps


def test_short_paper_run_improves(paper_run):
    _, result, _ = paper_run
    first, last = result.samples[0], result.samples[-1]
    assert last.t_s == 8.0 and len(result.samples) == 81
    # seed 0 over the full 25 s: coverage ≈ 0.77 → 0.98, penetration ≈ 0.71 → 0.84;
    # by 8 s both have risen; the margins leave room for legitimate changes of detail
    assert last.coverage >= first.coverage + 0.15
    assert last.coverage >= 0.9
    assert last.info_penetration >= first.info_penetration + 0.08
    assert last.components < first.components
    assert all(s.alive_maps == 80 for s in result.samples)


def test_paper_run_samples_equal_bruteforce(ref, paper_run):
    prm, _, snaps = paper_run
    for snap in snaps[::10]:
        q, s = snap["q"], snap["sample"]
        _, n_users, served = ref.match_nearest(snap["y"], q, prm)
        np.testing.assert_array_equal(snap["n_users"], n_users)
        assert s.served_msds == served
        assert s.coverage == pytest.approx(served / 2000)
        assert s.overloaded_maps == int(np.sum(n_users > 80))
        deg = ref.degrees_from_positions(q, prm.r)
        assert s.info_penetration == pytest.approx(float(np.mean(1 - 1 / (1 + deg))))
        W = _weights(ref, q, prm)
        comps = nx.number_connected_components(nx.from_numpy_array(W))
        assert s.components == comps
        if comps == 1:
            assert s.fiedler == pytest.approx(_nx_lambda2(W), rel=1e-6, abs=1e-10)
        else:
            assert s.fiedler == 0.0


def test_capacitated_kernel_assignment_equals_greedy(ref):
    prm = Params(duration_s=0.3, matching="capacitated", n_max=20, M=1000)
    checked = []

    def hook(snap):
        a = snap.assignment(prm)
        expect = ref.greedy_capacitated(snap.world.y, snap.world.q[snap.alive_idx], prm)
        np.testing.assert_array_equal(a, expect)
        assert snap.sample.served_msds == int(np.sum(expect >= 0))
        checked.append(snap.t_s)

    Kernel(prm, 2).run(on_sample=hook)
    assert len(checked) == 4


# --- failures ------------------------------------------------------------------------------


def test_random_failures_paper_failure_20():
    prm = scenarios.load("paper-failure-20", ["duration_s=10.5"]).params
    rec = Recorder()
    result = Kernel(prm, 0).run(on_sample=rec)
    alive = {round(s.t_s, 6): s.alive_maps for s in result.samples}
    assert all(n == 80 for t, n in alive.items() if t < 10.0)
    assert all(n == 64 for t, n in alive.items() if t >= 10.0)
    assert alive[9.9] == 80 and alive[10.0] == 64
    (event,) = result.events
    assert event["t_s"] == pytest.approx(10.0) and len(event["maps"]) == 16
    dead = np.flatnonzero(~result.world.alive)
    assert dead.tolist() == sorted(event["maps"])
    np.testing.assert_allclose(result.world.fail_time_s[dead], 10.0)
    # failed MAPs stop flying: frozen where they failed, velocity zero
    at_fail = next(s for s in rec.snaps if s["t"] == pytest.approx(10.0))
    np.testing.assert_array_equal(result.world.q[dead], at_fail["q"][dead])
    np.testing.assert_array_equal(result.world.p[dead], 0.0)
    moving = result.world.alive
    assert np.all(np.any(result.world.q[moving] != at_fail["q"][moving], axis=1))


def test_metrics_after_failure_use_alive_maps_only(ref):
    prm = Params(duration_s=0.3, failures=(FailureEvent(t_s=0.1, fraction=0.4),))
    rec = Recorder()
    Kernel(prm, 1).run(on_sample=rec)
    last = rec.snaps[-1]
    q = last["q"][last["alive"]]
    assert len(q) == 48 == last["sample"].alive_maps
    served = ref.match_nearest(last["y"], q, prm)[2]
    assert last["sample"].served_msds == served
    deg = ref.degrees_from_positions(q, prm.r)
    assert last["sample"].info_penetration == pytest.approx(float(np.mean(1 - 1 / (1 + deg))))


def test_failure_victims_depend_on_seed():
    prm = Params(duration_s=0.05, failures=(FailureEvent(t_s=0.0, fraction=0.2),))
    v0 = Kernel(prm, 0).run().events[0]["maps"]
    assert Kernel(prm, 0).run().events[0]["maps"] == v0
    assert Kernel(prm, 1).run().events[0]["maps"] != v0


def test_targeted_failure_removes_highest_degree():
    prm = scenarios.load("paper-targeted-20", ["duration_s=10.1"]).params
    rec = Recorder()
    result = Kernel(prm, 0).run(on_sample=rec)
    at_fail = next(s for s in rec.snaps if s["t"] == pytest.approx(10.0))
    # positions at the failure step (failures happen before any motion of that step)
    q = at_fail["q"]
    G = nx.Graph()
    G.add_nodes_from(range(80))
    d = np.sqrt(((q[:, None] - q[None]) ** 2).sum(-1))
    G.add_edges_from((i, j) for i in range(80) for j in range(i + 1, 80) if d[i, j] <= prm.r)
    deg = np.array([G.degree(i) for i in range(80)])
    victims = np.array(result.events[0]["maps"])
    survivors = np.setdiff1d(np.arange(80), victims)
    assert len(victims) == 16
    assert deg[victims].min() >= deg[survivors].max()
    assert deg[victims].mean() > deg.mean()


def test_targeted_failure_small_hand_case():
    # 5 MAPs: a star centre (degree 4) must go first with fraction 0.2 of 5 = 1 MAP
    prm = Params(
        L=5,
        M=50,
        duration_s=0.02,
        init_pos_box_m=(0.0, 0.0),
        failures=(FailureEvent(t_s=0.0, fraction=0.2, kind="targeted"),),
    )
    k = Kernel(prm, 0)
    k.world.q[:] = [[0, 0], [20, 0], [-20, 0], [0, 20], [0, -20]]
    result = k.run()
    assert result.events[0]["maps"] == [0]


def test_run_survives_losing_every_map():
    prm = Params(L=80, duration_s=0.3, failures=(FailureEvent(t_s=0.1, fraction=0.995),))
    result = Kernel(prm, 0).run()
    assert result.samples[-1].alive_maps == 0
    assert result.samples[-1].coverage == 0.0
