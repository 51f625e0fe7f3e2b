"""Values are checked strictly (issue 22, item 1): no string → number, float → int or
number → bool coercion on any key; an unquoted `--set` string is refused with the quoted
form to type; every error names where the bad value came from (the `--set`, the file
and key, the Python call); a mistyped scenario name gets the nearest built-in names."""

from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest

import cosim
from cosim.core.params import Params
from cosim.scenarios import ScenarioError, builtin_names, load
from tests.cli_process import cosim as cosim_cli

# --- the types: strict, with the two harmless widenings TOML needs ---------------------


@pytest.mark.parametrize(
    ("key", "value", "says"),
    [
        ("duration_s", "5", "a number is needed, not a string"),  # a string for a float
        ("L", "40", "an integer is needed, not a string"),  # a string for an int
        ("L", 40.0, "an integer is needed, not a float"),  # no float → int, even integral
        ("M", 2.5, "an integer is needed, not a float"),
        ("r", True, "a number is needed, not a bool"),  # a bool for a float
        ("k", True, "an integer is needed, not a bool"),  # a bool for an int
        ("wire_float32", 1, "true or false is needed, not an integer"),  # a number for a bool
        ("companions", "yes", "true or false is needed, not a string"),
        ("control_period_s", "0.1", "a number is needed, not a string"),  # an optional float
        ("ground_outage", "3", "a number is needed, not a string"),
        ("init_pos_box_m", ["-5", 5], "a number is needed, not a string"),  # inside a tuple
        ("msd_means_m", [[0, "1"]], "a number is needed, not a string"),
    ],
)
def test_a_wrong_type_is_refused_not_coerced(key, value, says):
    with pytest.raises(ScenarioError, match=f"key '{key}[.0-9]*': .*{says}"):
        cosim.scenario("paper", **{key: value})
    with pytest.raises(ValueError, match=says):
        Params(**{key: value})


@pytest.mark.parametrize(
    ("event", "says"),
    [
        ({"t_s": "10"}, "failures.0.t_s': value '10' .*a number is needed, not a string"),
        ({"fraction": True}, "failures.0.fraction': value True .*not a bool"),
    ],
)
def test_event_keys_are_strict_too(event, says):
    with pytest.raises(ScenarioError, match=says):
        cosim.scenario("paper", failures=[event])
    with pytest.raises(ScenarioError, match=r"jamming.0.radius_m': .*not a string"):
        cosim.scenario("paper", jamming=[{"radius_m": "30"}])


def test_what_toml_gives_still_loads():
    """An int for a float (nothing lost), lists for tuples, inf for the bitrate, tables
    for events; numpy scalars from a Python grid too."""
    sc = load(
        "paper",
        ["duration_s=5", "init_pos_box_m=[-50, 50]", "msd_means_m=[[1, 2], [3, 4], [5, 6]]",
         "bitrate_bps=inf", "failures=[{t_s = 2, fraction = 0.5}]", "control_period_s=1",
         "wire_float32=true", 'radio_model="ideal"', "L=40"],
    )  # fmt: skip
    p = sc.params
    assert p.duration_s == 5.0 and isinstance(p.duration_s, float)
    assert p.init_pos_box_m == (-50.0, 50.0) and p.msd_means_m[2] == (5.0, 6.0)
    assert math.isinf(p.bitrate_bps) and p.failures[0].t_s == 2.0 and p.control_period_s == 1.0
    assert (p.wire_float32, p.radio_model, p.L) == (True, "ideal", 40)
    q = cosim.scenario("paper", L=np.int64(30), duration_s=np.float32(4), companions=np.True_)
    assert (q.params.L, q.params.duration_s, q.params.companions) == (30, 4.0, True)
    assert type(q.params.L) is int


def test_every_builtin_scenario_loads():
    for name in builtin_names():
        assert load(name).name == name


# --- where the bad value came from ------------------------------------------------------


def test_a_set_is_named():
    with pytest.raises(ScenarioError, match=r"^--set duration_s=\"5\": key 'duration_s'"):
        load("paper", ['duration_s="5"'])
    with pytest.raises(ScenarioError, match=r"^--set L=40\.0: key 'L': value 40\.0"):
        load("paper", ["L=40.0"])


def test_a_check_across_keys_blames_the_set_that_broke_it():
    """d < r with r from a `--set`: the `--set r=…` is named, not the scenario file."""
    with pytest.raises(ScenarioError, match=r"^--set r=10: key 'd': .*must be < r = 10"):
        load("paper", ["r=10"])
    with pytest.raises(
        ScenarioError, match=r"^cosim.scenario\('paper', msd_means_m=.*'msd_vars_m2'"
    ):
        cosim.scenario("paper", msd_means_m=[[0, 1]])  # one mean, three variances


def test_the_python_call_is_named():
    with pytest.raises(ScenarioError, match=r"^cosim.scenario\('paper', L='forty'\): key 'L'"):
        cosim.scenario("paper", L="forty")


def test_the_file_and_key_are_named(tmp_path):
    (tmp_path / "my.toml").write_text('extends = "paper"\nL = 40.0\n')
    with pytest.raises(ScenarioError, match=r"^scenario my.toml: key 'L': value 40.0 .*float"):
        load(str(tmp_path / "my.toml"))
    (tmp_path / "child.toml").write_text('extends = "my.toml"\nduration_s = 5\n')
    with pytest.raises(ScenarioError, match=r"^scenario my.toml: key 'L'"):  # where L is set
        load(str(tmp_path / "child.toml"))
    (tmp_path / "seed.toml").write_text('extends = "paper"\nseed = "3"\n')
    with pytest.raises(ScenarioError, match=r"^scenario seed.toml: key 'seed'"):
        load(str(tmp_path / "seed.toml"))


# --- unquoted strings and mistyped names -------------------------------------------------


def test_an_unquoted_string_is_refused_with_the_quoted_form():
    with pytest.raises(
        ScenarioError,
        match=r"^--set radio_model=ideal: a string needs quotes: --set 'radio_model=\"ideal\"'$",
    ):
        load("paper", ["radio_model=ideal"])
    with pytest.raises(
        ScenarioError, match=r"^--set L=forty: key 'L': value 'forty' is not a TOML value; "
        r"allowed: integer, ≥ 1$"
    ):  # fmt: skip
        load("paper", ["L=forty"])
    with pytest.raises(ScenarioError, match=r"^--set bogus=abc: unknown key 'bogus'"):
        load("paper", ["bogus=abc"])


def test_a_mistyped_scenario_name_suggests_the_nearest(tmp_path):
    with pytest.raises(ScenarioError, match=r"did you mean 'paper-failure-20'"):
        load("paper-failure20")
    with pytest.raises(ScenarioError, match=r"did you mean 'paper'\?"):
        load("papr")
    with pytest.raises(ScenarioError, match=r"\(built-in: group-mobility, paper"):
        load("xyzzy")  # nothing near: the list
    (tmp_path / "mine.toml").write_text('extends = "papr"\n')
    with pytest.raises(ScenarioError, match=r"^scenario mine.toml: key 'extends': .*'paper'\?"):
        load(str(tmp_path / "mine.toml"))


# --- the command line: exit 2, one line, no traceback, the source named ----------------


def _one_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["paper", "--set", 'duration_s="5"'], "--set duration_s=\"5\": key 'duration_s': "),
        (["paper", "--set", "L=forty"], "--set L=forty: key 'L': "),
        (["paper", "--set", "L=40.0"], "--set L=40.0: key 'L': value 40.0"),
        (["paper", "--set", "radio_model=ideal"], "--set 'radio_model=\"ideal\"'"),
        (["paper-failure20"], "did you mean 'paper-failure-20'"),
    ],
)
def test_cli_names_the_source_in_one_line(args, says, tmp_path):
    line = _one_line(cosim_cli("run", *args, "--mode", "kernel", "--out", str(tmp_path)))
    assert says in line, line
