"""Params: the paper's Table I as defaults, and validation of every run parameter."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from cosim.core.params import FailureEvent, JammingEvent, Params


def test_defaults_are_table_one():
    p = Params()
    table_one = {
        "M": 2000,
        "L": 80,
        "r": 24.0,
        "d": 20.0,
        "eps": 0.1,
        "n_max": 80,
        "h": 20.0,
        "k": 3,
        "a": 5.0,
        "b": 5.0,
        "c1": 0.2,
        "c2": 0.1,
        "s": 0.2,
        "tau": 1.0,
        "ts": 0.01,
        "gamma": 0.2,
        "duration_s": 25.0,
    }
    for key, value in table_one.items():
        assert getattr(p, key) == value, key


def test_defaults_are_section_five_and_spec_decisions():
    p = Params()
    assert p.msd_means_m == ((50.0, 20.0), (0.0, -50.0), (-40.0, 40.0))
    assert p.msd_vars_m2 == ((200.0, 100.0), (500.0, 200.0), (150.0, 300.0))
    assert p.init_pos_box_m == (-100.0, 100.0)
    assert p.init_vel_box_mps == (-2.0, -1.0)
    assert p.pair_force == "repulsive"
    assert p.matching == "nearest"
    assert p.coverage_distance == "planar"
    assert p.mobility == "random-walk"
    assert p.failures == ()


def test_sigma_constants_by_hand():
    # ‖24‖_σ = (√58.6 − 1)/0.1, ‖20‖_σ = (√41 − 1)/0.1, ‖80‖_σ = (√641 − 1)/0.1
    r_s, d_s, n_s = Params().sigma_consts
    assert r_s == pytest.approx(66.5506, abs=1e-3)
    assert d_s == pytest.approx(54.0312, abs=1e-3)
    assert n_s == pytest.approx(243.1798, abs=1e-3)
    r_s, d_s, n_s = Params(r=10.0, d=5.0, eps=1.0, n_max=3).sigma_consts
    assert r_s == pytest.approx(math.sqrt(101.0) - 1.0)
    assert d_s == pytest.approx(math.sqrt(26.0) - 1.0)
    assert n_s == pytest.approx(math.sqrt(10.0) - 1.0)


def test_step_counts():
    p = Params()
    assert p.n_steps == 2500  # 25 s / 0.01 s
    assert p.sample_every == 10  # 0.1 s / 0.01 s
    assert Params(duration_s=11.0).n_steps == 1100
    assert Params(sample_period_s=0.001).sample_every == 1  # never 0


def test_frozen_and_no_unknown_keys():
    p = Params()
    with pytest.raises(ValidationError):
        p.L = 3  # type: ignore[misc]
    with pytest.raises(ValidationError, match="nonsense"):
        Params(nonsense=1)


def test_round_trip_through_dump():
    p = Params(L=17, pair_force="lattice", failures=(FailureEvent(t_s=3.0, fraction=0.25),))
    assert Params(**p.model_dump()) == p
    assert Params.model_validate_json(p.model_dump_json()) == p


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("L", 0),
        ("M", 0),
        ("ts", 0.0),
        ("ts", -1.0),
        ("gamma", 1.5),
        ("gamma", -0.1),
        ("eps", 0.0),
        ("r", -1.0),
        ("pair_force", "x"),
        ("matching", "best"),
        ("coverage_distance", "3d"),
        ("L", "abc"),
        ("d", 24.0),  # d = r is not < r
        ("d", 30.0),
        ("duration_s", 1e9),  # 1e11 steps of 0.01 s
        ("init_pos_box_m", (5.0, -5.0)),
        ("msd_vars_m2", ((1.0, 1.0),)),  # one covariance for three means
        ("msd_vars_m2", ((1.0, 1.0), (0.0, 1.0), (1.0, 1.0))),
    ],
)
def test_rejected_values_name_their_key(key, value):
    with pytest.raises(ValidationError) as info:
        Params(**{key: value})
    assert key in str(info.value)


@pytest.mark.parametrize("value", [0.0, 1.0])
def test_gamma_bounds_inclusive(value):
    assert Params(gamma=value).gamma == value


@given(r=st.floats(1.0, 1e3), frac=st.floats(0.0, 0.999))
def test_any_d_below_r_is_accepted(r, frac):
    d = r * frac
    if d <= 0.0:
        return
    p = Params(r=r, d=d)
    assert p.d < p.r


@pytest.mark.parametrize("fraction", [1.0, -0.1, 1.5])
def test_failure_fraction_bounds(fraction):
    with pytest.raises(ValidationError, match="fraction"):
        FailureEvent(fraction=fraction)
    with pytest.raises(ValidationError, match="fraction"):
        Params(failures=({"t_s": 1.0, "fraction": fraction},))


def test_failure_kind_and_jamming_order():
    assert FailureEvent(kind="targeted").kind == "targeted"
    with pytest.raises(ValidationError, match="kind"):
        FailureEvent(kind="smart")
    with pytest.raises(ValidationError, match="t_end_s"):
        JammingEvent(t_start_s=5.0, t_end_s=4.0)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("telemetry_hz", 2e6),
        ("beacon_period_s", 1e-8),
        ("centroid_period_s", 4e-7),
        ("control_period_s", 1e-9),
        ("sample_period_s", 1e-7),
    ],
)
def test_periods_below_the_microsecond_clock_are_rejected(key, value):
    """The co-simulation counts whole µs: a shorter period would never advance time."""
    with pytest.raises(ValidationError, match=key):
        Params(**{key: value})
