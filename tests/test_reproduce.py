"""`cosim reproduce`: the quick run writes every figure and the claims table, runs the
consensus variant and the ground-outage experiment; the confidence bands, the verdict
rules and the outage table's statistics behave as stated."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cosim.app import reproduce as rp
from cosim.app.cli import main

FIGURES = [
    *(f"resilience-{m}.png" for m in ("coverage", "info_penetration", "fiedler")),
    *(f"comparison-{m}.png" for m in ("coverage", "fiedler", "info_penetration")),
    "configurations-L80.png",
    "outage-center-error.png",
    "outage-coverage.png",
]


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "--quick", "--out", str(out)]) == 0
    return out


def test_quick_run_writes_every_figure_and_the_claims_table(quick):
    for name in FIGURES:
        assert (quick / name).stat().st_size > 20_000, name
    md = (quick / "REPRODUCTION.md").read_text(encoding="utf-8")
    rows = json.loads((quick / "claims.json").read_text())["claims"]
    assert len(rows) == 12
    for row in rows:
        assert row["verdict"] in ("reproduced", "partly", "not")
        assert f"| {row['claim']} |" in md
    for name in FIGURES:
        assert f"]({name})" in md
    for claim in ("Fiedler value spike near t = 4.8 s", "p-median never connected"):
        assert claim in md
    # the sweeps went through the sweep-file machinery, one pair per variant
    for v in rp.VARIANTS:
        for kind in ("resilience", "comparison"):
            assert (quick / v.dir(kind) / "samples.parquet").is_file()
    modes = {
        json.loads(p.read_text())["mode"]
        for p in (quick / "comparison-cosim" / "runs").glob("*.json")
    }
    assert modes == {"cosim"}
    lattice = next((quick / "resilience-lattice" / "runs").glob("*.json"))
    assert json.loads(lattice.read_text())["params"]["pair_force"] == "lattice"


def test_every_variant_has_the_claims_and_our_additions(quick):
    data = json.loads((quick / "claims.json").read_text())
    assert list(data["variants"]) == [v.name for v in rp.VARIANTS]
    main_claims = [r["claim"] for r in data["claims"]]
    for rows in data["variants"].values():
        assert [r["claim"] for r in rows] == main_claims
    # the variants are different runs: their measured values are not all the same
    measured = {n: [r["measured"] for r in rows] for n, rows in data["variants"].items()}
    assert measured["repulsive"] != measured["lattice"] != measured["cosim"]
    assert measured["consensus"] != measured["cosim"]
    for name, rows in data["additions"].items():
        assert [r["failure"] for r in rows] == ["20 %", "20 % targeted"], name
    md = (quick / "REPRODUCTION.md").read_text(encoding="utf-8")
    assert "## The same claims for every variant" in md and "targeted against random" in md
    conf = data["configurations"]
    assert set(conf) == {"proposed", "p-median", "circle-packing"}
    assert all(0 < c["coverage"] <= 1 for c in conf.values())


def _runs(out, name):
    """The run records of the sweep directory DIR/NAME."""
    return [json.loads(p.read_text()) for p in (out / name / "runs").glob("*.json")]


def test_quick_run_has_the_consensus_variant(quick):
    """The fourth variant: co-simulated runs with consensus centres (no ground station),
    through both sweeps, with consensus traffic on the air; its claims in claims.json."""
    for kind in ("resilience", "comparison"):
        runs = _runs(quick, f"{kind}-consensus")
        assert runs and {r["mode"] for r in runs} == {"cosim"}
        assert {r["params"]["centers"] for r in runs} == {"consensus"}
        assert {r["params"]["radio_model"] for r in runs} == {"bump"}
        assert all(r["final"]["consensus_bytes_per_s"] > 0 for r in runs)
    data = json.loads((quick / "claims.json").read_text())
    rows = data["variants"]["consensus"]
    assert len(rows) == 12 and all(r["verdict"] in ("reproduced", "partly", "not") for r in rows)
    assert [r["failure"] for r in data["additions"]["consensus"]] == ["20 %", "20 % targeted"]
    md = (quick / "REPRODUCTION.md").read_text(encoding="utf-8")
    assert "| claim | repulsive | lattice | cosim | consensus |" in md
    assert "**consensus** = co-simulated · consensus centres" in md


def test_quick_run_has_the_ground_outage_experiment(quick):
    """Six arms (ground, ground-outage, consensus; each with 20 % failure too) in
    claims.json and REPRODUCTION.md, from runs with the right keys."""
    cfg = rp.Config.quick()
    data = json.loads((quick / "claims.json").read_text())
    rows = {r["arm"]: r for r in data["ground_outage"]}
    assert list(rows) == [a.name for a in rp.arms(cfg)] == [
        "ground", "ground-outage", "consensus",
        "ground-failure-20", "ground-outage-failure-20", "consensus-failure-20",
    ]  # fmt: skip
    for r in rows.values():
        assert r["seeds"] == 2 and r["connected_seeds"].endswith("/2")
        assert 0.5 < r["numbers"]["coverage"][0] <= 1
    # the ground's MAPs all hold the broadcast centres: they agree from the start
    assert rows["ground"]["time_to_agree_s"] == "0 [0, 0]"
    assert rows["ground"]["numbers"]["center_error_m"][0] < 1e-3
    assert rows["ground"]["numbers"]["consensus_bytes_per_s"] == [0.0, 0.0, 0.0]
    # stale centres after the outage, while the MSD groups drift
    assert rows["ground-outage"]["numbers"]["center_error_m"][0] > 1.0
    assert rows["consensus"]["numbers"]["consensus_bytes_per_s"][0] > 0
    outage = _runs(quick, "outage-ground-outage")
    assert len(outage) == 4 and {r["params"]["ground_outage"] for r in outage} == {6.0}
    assert {r["params"]["mobility"] for r in outage} == {"group-drift"}
    consensus = _runs(quick, "outage-consensus")
    assert {(r["params"]["centers"], r["params"]["ground_outage"]) for r in consensus} == {
        ("consensus", None)
    }
    assert sorted(len(r["params"]["failures"]) for r in consensus) == [0, 0, 1, 1]
    md = (quick / "REPRODUCTION.md").read_text(encoding="utf-8")
    assert "## Ground outage at t = 6 s: ground against consensus centres" in md
    for name in rows:
        assert f"| {name} | {rows[name]['coverage']} |" in md


def test_outage_table_on_hand_made_numbers():
    """The outage table's cells: last-window means, connected seeds at the end, time to
    agree over the seeds that agree ("never" when none), traffic over the whole run."""
    cfg = rp.Config(seeds=2, duration_s=4.0, t_fail_s=2.0, window_s=1.0, outage_seeds=2)
    t = np.round(np.arange(0, 4.01, 0.5), 9)  # 9 samples; the last window: 3.5, 4.0

    def arm(cov, spread, comps_end, traffic):
        comps = np.ones((2, len(t)))
        comps[:, -1] = comps_end
        return {"t": t, "seeds": [0, 1], "coverage": np.array(cov, dtype=float),
                "info_penetration": np.full((2, len(t)), 0.8),
                "fiedler": np.full((2, len(t)), 0.01), "components": comps,
                "center_error_m": np.array(spread, dtype=float) * 2,
                "center_disagreement_m": np.array(spread, dtype=float),
                "consensus_bytes_per_s": np.full((2, len(t)), traffic)}  # fmt: skip

    flat = [[0.9] * 9, [0.9] * 7 + [1.0, 0.8]]
    data = {
        "ground": arm(flat, np.zeros((2, 9)), [1, 3], 0.0),
        "consensus": arm(flat, [[0, 0, 5, 5, 5, 0.5, 0.5, 0.5, 0.5],
                                [0, 0, 5, 5, 5, 5, 5, 0.5, 0.5]], [1, 1], 100.0),
        "consensus-failure-20": arm(flat, np.full((2, 9), 9.0), [2, 2], 80.0),
    }  # fmt: skip
    rows = {r["arm"]: r for r in rp.outage_rows(cfg, data)}
    assert list(rows) == ["ground", "consensus", "consensus-failure-20"]  # the arms' order
    assert rows["ground"]["coverage"] == rp.ci_text([0.9, 0.9])
    assert rows["ground"]["numbers"]["coverage"][0] == pytest.approx(0.9)
    assert rows["ground"]["connected_seeds"] == "1/2"
    assert rows["ground"]["time_to_agree_s"] == "0 [0, 0]"
    assert rows["consensus"]["time_to_agree_s"] == rp.ci_text([2.5, 3.5])
    assert rows["consensus"]["numbers"]["center_error_m"][0] == pytest.approx(1.0)
    assert rows["consensus"]["numbers"]["consensus_bytes_per_s"][0] == pytest.approx(100.0)
    assert rows["consensus-failure-20"]["time_to_agree_s"] == "never (0/2 seeds)"
    assert rows["consensus-failure-20"]["numbers"]["time_to_agree_s"] == [None, None, None]
    assert rows["consensus-failure-20"]["numbers"]["agreed_seeds"] == 0
    json.dumps(rows, allow_nan=False)  # claims.json stays standard JSON


def test_settle_time_is_where_the_series_stays_within_tolerance():
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    v = np.array([
        [0.0, 0.0, 0.0, 0.0, 0.0],  # within from the start
        [0.0, 3.0, 0.5, 0.2, 0.1],  # agreed at first by construction, then left: settles at 2
        [5.0, 4.0, 3.0, 2.0, 1.5],  # never
        [0.0, 0.0, 0.0, np.nan, 0.0],  # a NaN sample counts as not settled
        [5.0, 5.0, 5.0, 5.0, 1.0],  # settles at the last sample
    ])  # fmt: skip
    got = rp.settle_times_s(t, v, 1.0)
    assert got[[0, 1, 3, 4]].tolist() == [0.0, 2.0, 4.0, 4.0] and np.isnan(got[2])
    # the last 1.5 s: t = 3 and 4 (the window excludes its start, as the recovery ratios)
    assert rp.last_window_means(t, v[:3], 1.5) == pytest.approx([0.0, 0.15, 1.75])


def failing_task(scenario, overrides, mode, seed):
    """A sweep task that fails on seed 1 (runs in a worker process)."""
    from cosim.app.sweep import run_task

    if seed == 1:
        raise ValueError("injected\nfailure")
    return run_task(scenario, overrides, mode, seed)


def test_a_failed_run_stops_the_reproduction_with_one_line(tmp_path, capsys, monkeypatch):
    text = rp._sweep_toml({"L": [10]}, {"M": 100, "duration_s": 0.5}, 2, "kernel")
    opts = {"workers": 1, "scheduler": None, "local_cluster": False, "quiet": True,
            "task": failing_task}  # fmt: skip
    with pytest.raises(rp.ReproduceError) as err:
        rp._run_sweep_file(tmp_path, "x", text, opts)
    msg = str(err.value)
    assert "\n" not in msg and "1 of 2 run(s) failed" in msg and "seed 1" in msg
    assert "ValueError: injected failure" in msg and "failures.json" in msg
    assert len(list((tmp_path / "x" / "runs").glob("*.json"))) == 1  # seed 0 kept

    def broken(*a, **k):
        raise rp.ReproduceError("sweep x: 1 of 2 run(s) failed")

    monkeypatch.setattr(rp, "reproduce", broken)
    assert main(["reproduce", "--quick", "--out", str(tmp_path)]) == 1
    err_text = capsys.readouterr().err
    assert err_text == "cosim reproduce: error: sweep x: 1 of 2 run(s) failed\n"


def test_baselines_on_a_local_cluster_equal_the_pool():
    cfg = rp.Config(seeds=2, Ls=(10, 20))
    pool = rp.run_baselines(cfg, {"workers": 2, "scheduler": None, "local_cluster": False})
    dask = rp.run_baselines(cfg, {"workers": 2, "scheduler": None, "local_cluster": True})
    assert len(pool) == 2 * 2 + 2 and pool == dask
    assert {r["method"] for r in pool} == {"p-median", "circle-packing"}


def test_rerun_reuses_finished_sweep_runs(quick, capsys):
    before = {p: p.stat().st_mtime_ns for p in (quick / "resilience" / "runs").glob("*.json")}
    assert main(["reproduce", "--quick", "--out", str(quick)]) == 0
    after = {p: p.stat().st_mtime_ns for p in (quick / "resilience" / "runs").glob("*.json")}
    assert before == after and before


def test_bad_seeds_exit_2(tmp_path, capsys):
    assert main(["reproduce", "--quick", "--seeds", "1", "--out", str(tmp_path)]) == 2
    assert "--seeds" in capsys.readouterr().err


def _student_t(v):
    """The Student-t interval the bands were before issue 22 (for contrast)."""
    from scipy import stats

    v = np.asarray(v, dtype=float)
    half = stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v))
    return v.mean() - half, v.mean() + half


# hand-made samples on which a Student-t interval leaves the metric's range
IN_UNIT = [[1.0, 0.7], [1.0, 1.0, 1.0, 0.6], [0.02, 0.0, 0.0, 0.3, 0.0], [0.99, 1.0, 0.55]]
NON_NEGATIVE = [[0.0, 0.0, 0.0, 0.0, 0.004], [0.0, 0.3], [1.5, 0.0, 120.0], [0.0, 0.0, 2e-5]]


@pytest.mark.parametrize("v", IN_UNIT)
def test_ci_of_a_unit_metric_stays_in_0_1(v):
    """Coverage and penetration: the band stays inside [0, 1] (and within the samples),
    where the Student-t interval did not."""
    t_lo, t_hi = _student_t(v)
    assert t_lo < 0 or t_hi > 1  # the case the issue saw: a t interval leaves [0, 1]
    m, lo, hi = (float(x) for x in rp.mean_ci(v))
    assert 0 <= min(v) <= lo <= m <= hi <= max(v) <= 1
    assert m == pytest.approx(np.mean(v)) and hi > lo


@pytest.mark.parametrize("v", NON_NEGATIVE)
def test_ci_of_a_non_negative_metric_stays_non_negative(v):
    """λ₂ (often exactly 0), the centre error, times: the band stays ≥ 0."""
    assert _student_t(v)[0] < 0
    m, lo, hi = (float(x) for x in rp.mean_ci(v))
    assert 0 <= min(v) <= lo <= m <= hi <= max(v)


def test_ci_band_is_a_seeded_bootstrap_of_the_mean():
    """Deterministic (a fixed seed), column by column along `axis`, the two samples'
    range for 2 seeds, the mean for one, close to the normal interval for many seeds."""
    from cosim.app.reproduce import stats

    rng = np.random.default_rng(1)
    v = rng.normal(size=(7, 30))
    m, lo, hi = rp.mean_ci(v)
    assert np.all(lo <= m) and np.all(m <= hi) and np.all(hi > lo)
    assert m == pytest.approx(v.mean(axis=0))
    again = rp.mean_ci(v.copy())
    assert all(np.array_equal(a, b) for a, b in zip((m, lo, hi), again, strict=True))
    _, lo_t, hi_t = rp.mean_ci(v.T, axis=1)
    assert np.array_equal(lo_t, lo) and np.array_equal(hi_t, hi)
    shuffled = rp.mean_ci(v[::-1])  # the seeds' order does not matter (sorted first)
    assert np.array_equal(shuffled[1], lo) and np.array_equal(shuffled[2], hi)
    # the percentiles of the resampled means (of the sorted samples), written out by hand
    col = np.sort(v[:, 3])
    draw = np.random.default_rng([stats.BOOTSTRAP_SEED, 7]).integers(
        0, 7, size=(stats.BOOTSTRAP_RESAMPLES, 7)
    )
    ref = np.percentile(col[draw].mean(axis=1), [2.5, 97.5])
    assert (lo[3], hi[3]) == pytest.approx(tuple(ref), abs=1e-12)
    assert [float(x) for x in rp.mean_ci([0.3, 0.9])] == pytest.approx([0.6, 0.3, 0.9])
    m1, lo1, hi1 = rp.mean_ci([0.5])  # one sample: the band is the mean
    assert lo1 == m1 == hi1 == 0.5
    assert [float(x) for x in rp.mean_ci([1.0, 1.0, 1.0])] == [1.0, 1.0, 1.0]
    # NaN samples are left out column by column: 3 values, 1 value, none
    m, lo, hi = rp.mean_ci(np.array([[0.2, np.nan, np.nan], [0.4, 0.5, np.nan],
                                     [0.6, np.nan, np.nan]]))  # fmt: skip
    assert 0.2 <= lo[0] < m[0] < hi[0] <= 0.6 and m[0] == pytest.approx(0.4)
    assert lo[1] == m[1] == hi[1] == 0.5 and np.isnan([m[2], lo[2], hi[2]]).all()
    big = rng.normal(size=400)
    half = 1.96 * big.std(ddof=1) / math.sqrt(400)
    m, lo, hi = (float(x) for x in rp.mean_ci(big))
    assert m - lo == pytest.approx(half, rel=0.1) and hi - m == pytest.approx(half, rel=0.1)


def test_figures_state_the_interval_and_the_seed_count(quick):
    """Each banded figure's title (the PNG's Title, as drawn) gives the seed count and
    the interval; its caption (Description) how the interval is computed; REPRODUCTION.md
    says the same."""
    from PIL import Image

    from cosim.app.reproduce import stats

    for name in FIGURES:
        with Image.open(quick / name) as im:
            text = dict(im.text)
        if name.startswith("configurations"):
            assert text["Title"].endswith("seed 0"), name
            continue
        assert "bootstrap CI, 2 seeds)" in text["Title"], name
        assert stats.CI_METHOD in text["Description"], name
        assert f"seed {stats.BOOTSTRAP_SEED}" in text["Description"], name
    md = (quick / "REPRODUCTION.md").read_text(encoding="utf-8")
    assert stats.CI_METHOD in md and str(stats.BOOTSTRAP_SEED) in md and "Student" not in md
    # the claims and the outage table use the same intervals: inside the metrics' range
    data = json.loads((quick / "claims.json").read_text())
    for row in data["ground_outage"]:
        for metric in ("coverage", "info_penetration"):
            _, lo, hi = row["numbers"][metric]
            assert 0 <= lo <= hi <= 1, (row["arm"], metric)
        for metric in ("fiedler", "center_error_m", "center_disagreement_m"):
            assert row["numbers"][metric][1] >= 0, (row["arm"], metric)


def test_smallest_l_rules():
    Ls = [10, 20, 30, 40]
    assert rp.smallest_l_reaching(Ls, [0.5, 0.96, 0.94, 0.99], 0.95) == 20
    assert rp.smallest_l_reaching(Ls, [0.5, 0.6, 0.7, 0.8], 0.95) is None
    assert rp.smallest_l_connected_from(Ls, [1.0, 0.5, 1.0, 1.0]) == 30
    assert rp.smallest_l_connected_from(Ls, [1.0, 1.0, 1.0, 0.9]) is None


def test_verdict_rules_on_hand_made_numbers():
    assert rp.verdict_near(20, 20, 10, 20) == "reproduced"
    assert rp.verdict_near(40, 20, 10, 20) == "partly"
    assert rp.verdict_near(80, 20, 10, 20) == "not"
    assert rp.verdict_near(None, 20, 10, 20) == "not"
    assert rp.verdict_above(None, 100, 80) == "reproduced"  # never reached within the grid
    assert rp.verdict_above(90, 100, 80) == "partly"
    assert rp.verdict_above(40, 100, 80) == "not"
    assert rp.verdict_never(0.0) == "reproduced"
    assert rp.verdict_never(0.2) == "partly"
    assert rp.verdict_never(0.6) == "not"
    assert rp.verdict_share(0.9) == "reproduced" and rp.verdict_share(None) == "not"
    assert rp.verdict_fewer(20, [60, None]) == "reproduced"
    assert rp.verdict_fewer(20, [10, None]) == "partly"
    assert rp.verdict_fewer(80, [60, 70]) == "not"
    restored = {0.1: 1.0, 0.2: 0.99, 0.3: 0.985, 0.4: 0.9}
    assert rp.verdict_except_last(restored, 0.98, 0.98) == "reproduced"
    assert rp.verdict_except_last({**restored, 0.4: 0.99}, 0.98, 0.98) == "partly"
    assert rp.verdict_except_last({**restored, 0.2: 0.5, 0.4: 0.99}, 0.98, 0.98) == "not"
    bands = {0.1: (0.99, 1.01), 0.2: (0.985, 1.0), 0.3: (0.981, 0.99), 0.4: (0.95, 0.97)}
    assert rp.verdict_except_last_ci(bands, 0.98) == "reproduced"
    assert rp.verdict_except_last_ci({**bands, 0.4: (0.974, 0.986)}, 0.98) == "partly"
    assert rp.verdict_except_last_ci({**bands, 0.3: (0.97, 0.99)}, 0.98) == "partly"
    assert rp.verdict_except_last_ci({**bands, 0.3: (0.97, 0.99), 0.4: (0.97, 0.99)},
                                     0.98) == "not"  # fmt: skip
    conn = {0.1: 1.0, 0.2: 0.9, 0.3: 0.8, 0.4: 0.1}
    assert rp.verdict_except_last(conn, 0.8, 0.5) == "reproduced"
    assert rp.verdict_all_at_least([0.97, 0.95], 0.94) == "reproduced"
    assert rp.verdict_all_at_least([0.97, 0.90], 0.94) == "partly"
    assert rp.verdict_all_at_least([0.80, 0.90], 0.94) == "not"


def test_recovery_ratio_is_last_window_over_window_before_failure():
    t = np.round(np.arange(0, 20.01, 0.1), 9)
    v = np.where(t < 10, 1.0, 0.5)[None, :].repeat(2, axis=0)
    v[1] *= 2
    r = rp.recovery_ratios(t, v, 10.0, 5.0)
    assert r == pytest.approx([0.5, 0.5])


def test_the_package_keeps_every_name_and_no_submodule_shadows_one():
    """`cosim.app.reproduce` is a package of one subject per module; the names the CLI and
    the tests import stay on it, and `claims`/`reproduce` are the functions."""
    from cosim.app.reproduce import Config, ReproduceError, reproduce  # the CLI's names

    assert callable(reproduce) and callable(rp.claims) and callable(rp.additions)
    assert Config is rp.Config and issubclass(ReproduceError, Exception)
    for name in rp.__all__:
        assert getattr(rp, name) is not None, name


def _cells(t_s, before, after, t_fail_s, comps_end=1, peak_s=None):
    """A resilience cell for 2 seeds: `before` up to t_fail_s, `after` from it on."""
    level = np.where(t_s < t_fail_s, before, after)
    fied = np.exp(-((t_s - peak_s) ** 2)) if peak_s is not None else np.full_like(t_s, 0.1)
    comps = np.ones_like(t_s)
    comps[-1] = comps_end
    return {"t": t_s, "seeds": [0, 1], "coverage": np.stack([level, level]),
            "info_penetration": np.stack([level, level]), "fiedler": np.stack([fied, fied]),
            "components": np.stack([comps, comps])}  # fmt: skip


def test_claims_table_on_hand_made_numbers():
    """Every claim's row, in order, from a hand-made comparison over L and resilience runs."""
    cfg = rp.Config(seeds=2, Ls=(10, 20, 40, 60), t_fail_s=6.0, window_s=3.0)
    Ls = list(cfg.Ls)

    def method(cov, ip, comps, fied):
        return {L: {"coverage": [cov[k]] * 2, "info_penetration": [ip[k]] * 2,
                    "components": [comps[k]] * 2, "fiedler": [fied[k]] * 2}
                for k, L in enumerate(Ls)}  # fmt: skip

    comp = {
        "proposed": method([0.5, 0.96, 0.99, 1.0], [0.5, 0.85, 0.9, 0.9], [3, 2, 1, 1],
                           [0, 0, 0.1, 0.2]),
        "p-median": method([0.4, 0.8, 0.96, 0.99], [0.1, 0.2, 0.3, 0.4], [5, 4, 3, 2],
                           [0, 0, 0, 0]),
        "circle-packing": method([0.3, 0.5, 0.7, 0.9], [0.2, 0.3, 0.5, 0.7], [2, 1, 1, 1],
                                 [0, 0.1, 0.3, 0.4]),
    }  # fmt: skip
    t_s = np.round(np.arange(0, 12.01, 0.1), 9)
    res = {"0 %": _cells(t_s, 1.0, 1.0, 6.0, peak_s=4.8)}
    for f, after, comps_end in ((0.1, 1.0, 1), (0.2, 1.0, 1), (0.3, 1.0, 1), (0.4, 0.9, 2)):
        res[f"{round(100 * f)} %"] = _cells(t_s, 1.0, after, 6.0, comps_end)
    res["20 % targeted"] = _cells(t_s, 1.0, 0.8, 6.0, 3)
    rows = rp.claims(cfg, res, comp)
    assert [r["verdict"] for r in rows] == [
        "reproduced", "partly", "reproduced",  # full coverage: 20, 40, never (> 60)
        "reproduced",  # p-median never connected
        "reproduced", "partly",  # connected from 40 (proposed), from 20 (circle packing)
        "reproduced", "reproduced",  # CP's λ₂ higher; penetration ≥ 0.8 with 20 MAPs
        "reproduced", "partly", "reproduced", "reproduced",  # recovery; spike at 4.8 s
    ]  # fmt: skip
    assert [list(r) for r in rows] == [["claim", "measured", "ci", "verdict", "rule"]] * 12
    assert rows[0]["measured"] == "L = 20" and rows[2]["measured"] == "L > 60"
    assert rows[7]["measured"] == "proposed: L = 20, p-median: L = > 60, circle-packing: L = > 60"
    assert rows[8]["measured"] == (
        "coverage recovery ratio: 10 %: 1.000, 20 %: 1.000, 30 %: 1.000, 40 %: 0.900"
    )
    assert rows[10]["measured"] == (
        "seeds connected at the end: 10 %: 1.00, 20 %: 1.00, 30 %: 1.00, 40 %: 0.00"
    )
    assert rows[11]["measured"] == "mean λ₂ peaks at t = 4.8 s (no failure)"
    extra = rp.additions(cfg, res)
    assert [r["failure"] for r in extra] == ["20 %", "20 % targeted"]
    assert [r["connected_at_end"] for r in extra] == ["2/2", "0/2"]
