"""Scenario files: built-ins, inheritance, overrides, and one-line validation errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim import scenarios
from cosim.core.params import Params
from cosim.scenarios import ScenarioError, load
from cosim.sim.kernel import Kernel

REQUIRED = {
    "paper",
    "paper-failure-10",
    "paper-failure-20",
    "paper-failure-30",
    "paper-failure-40",
    "static",
    "group-mobility",
    "paper-targeted-20",
    "paper-consensus",
    "paper-ground-outage",
    "paper-consensus-failure-20",
}


def test_required_builtins_are_shipped():
    assert set(scenarios.builtin_names()) >= REQUIRED


@pytest.mark.parametrize("name", scenarios.builtin_names())
def test_every_builtin_loads(name):
    sc = load(name)
    assert sc.name == name
    assert isinstance(sc.params, Params)
    assert sc.description  # each built-in says what it is


def test_paper_is_table_one():
    assert load("paper").params == Params(duration_s=25.0)


@pytest.mark.parametrize("pct", [10, 20, 30, 40])
def test_failure_scenarios(pct):
    p = load(f"paper-failure-{pct}").params
    (event,) = p.failures
    assert event.t_s == 10.0
    assert event.fraction == pytest.approx(pct / 100)
    assert event.kind == "random"
    assert p.model_copy(update={"failures": ()}) == load("paper").params


def test_targeted_static_and_group_scenarios():
    (event,) = load("paper-targeted-20").params.failures
    assert (event.kind, event.fraction, event.t_s) == ("targeted", 0.2, 10.0)
    assert load("static").params.mobility == "static"
    g = load("group-mobility").params
    assert g.mobility == "group-drift" and g.group_speed_mps > 0


@pytest.mark.parametrize("name", scenarios.builtin_names())
def test_every_builtin_runs_briefly(name):
    sc = load(name, ["duration_s=0.3"])
    result = Kernel(sc.params, 7).run()
    times = [s.t_s for s in result.samples]
    assert times == pytest.approx([0.0, 0.1, 0.2, 0.3])
    for s in result.samples:
        assert 0.0 <= s.coverage <= 1.0 and 0.0 <= s.info_penetration < 1.0
        assert s.fiedler >= 0.0 and math.isfinite(s.fiedler)
        assert s.alive_maps == sc.params.L
        assert s.served_msds == round(s.coverage * sc.params.M)
    assert np.isfinite(result.world.q).all() and np.isfinite(result.world.p).all()
    assert result.steps == 30


# --- overrides and inheritance ----------------------------------------------------------------


def test_overrides_are_toml_values():
    p = load("paper", ["L=12", 'pair_force="lattice"', "gamma=0.5", "h = 3"]).params
    assert (p.L, p.pair_force, p.gamma, p.h) == (12, "lattice", 0.5, 3.0)
    p = load("paper", ['failures=[{t_s = 2.0, fraction = 0.5, kind = "targeted"}]']).params
    assert p.failures[0].kind == "targeted" and p.failures[0].t_s == 2.0
    assert load("paper", ["L=3", "L=4"]).params.L == 4  # the last one wins


def test_user_file_extends_builtin(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text('description = "mine"\nextends = "paper-failure-20"\nL = 40\nseed = 9\n')
    sc = load(str(f))
    assert sc.name == "mine" and sc.description == "mine" and sc.seed == 9
    assert sc.params.L == 40 and sc.params.failures[0].fraction == 0.2
    assert load(str(f), ["L=41"]).params.L == 41


def test_extends_relative_file_and_cycle(tmp_path):
    (tmp_path / "base.toml").write_text("r = 30.0\nd = 25.0\n")
    (tmp_path / "child.toml").write_text('extends = "base.toml"\nd = 22.0\n')
    p = load(str(tmp_path / "child.toml")).params
    assert (p.r, p.d) == (30.0, 22.0)
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    with pytest.raises(ScenarioError, match="extends"):
        load(str(tmp_path / "a.toml"))


# --- rejected input: one line naming the key ---------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        (["L=0"], "L"),
        (["d=30"], "d"),
        (["gamma=1.5"], "gamma"),
        (["ts=0"], "ts"),
        (["ts=-1"], "ts"),
        (["failures=[{t_s = 10.0, fraction = 1.0}]"], "fraction"),
        (["failures=[{t_s = 10.0, fraction = -0.1}]"], "fraction"),
        (["no_such_key=1"], "no_such_key"),
        (['L="abc"'], "L"),
        (["L=abc"], "L"),
        (["pair_force=x"], "pair_force"),
        (["matching=x"], "matching"),
        (["failures=[{t_s = 1.0, fraction = 0.2, colour = 1}]"], "colour"),
        (["description=x"], "description"),
        (["justakey"], "justakey"),
    ],
)
def test_bad_overrides_name_the_key(overrides, key):
    with pytest.raises(ScenarioError) as info:
        load("paper", overrides)
    msg = str(info.value)
    assert key in msg
    assert "\n" not in msg


def test_malformed_and_missing_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("L = = 3\n")
    with pytest.raises(ScenarioError, match=r"bad\.toml") as info:
        load(str(bad))
    assert "\n" not in str(info.value)
    with pytest.raises(ScenarioError, match="no-such-scenario"):
        load("no-such-scenario")
    with pytest.raises(ScenarioError, match="nothere"):
        load(str(tmp_path / "nothere.toml"))


def test_bad_values_in_a_file(tmp_path):
    f = tmp_path / "bad_value.toml"
    f.write_text('extends = "paper"\n[[failures]]\nt_s = 10.0\nfraction = 1.0\n')
    with pytest.raises(ScenarioError, match="fraction"):
        load(str(f))
    f.write_text("seed = -3\n")
    with pytest.raises(ScenarioError, match="seed"):
        load(str(f))
