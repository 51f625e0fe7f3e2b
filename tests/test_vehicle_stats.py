"""The autopilot's gust noise, statistically: white, zero-mean, std `gust_std_mps2` per axis.

With τ = 0 (the command is applied at once), zero gains and no limits that bind, the
velocity change over one step is dt times the gust sample alone, so the gusts can be
read off the state and held to exact normal and chi-square intervals (scipy)."""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import chi2, norm

from cosim.core.params import Params
from cosim.vehicles.dynamics import AutopilotDynamics, Setpoints, make_dynamics

GUST_STD, DT = 0.8, 0.01
N_VEHICLES, N_STEPS = 500, 20  # 10 000 gust samples per axis
ALPHA = 1e-3  # for the family of checks below


def gust_samples() -> np.ndarray:
    """(steps × vehicles, 2) gust accelerations read back as Δp/dt of each step."""
    prm = Params(
        L=N_VEHICLES,
        vehicle_model="autopilot",
        autopilot_kp=0.0,
        autopilot_kv=0.0,
        autopilot_tau_s=0.0,
        max_accel_mps2=1e9,
        max_speed_mps=1e9,
        gust_std_mps2=GUST_STD,
    )
    rngs = [np.random.default_rng([2024, i]) for i in range(N_VEHICLES)]
    dyn = make_dynamics(prm, N_VEHICLES, rngs)
    assert isinstance(dyn, AutopilotDynamics)
    sp = Setpoints(N_VEHICLES)
    sp.use[:] = True  # the controller's setpoints (0xC00), all zero: no command at all
    q, p = np.zeros((N_VEHICLES, 2)), np.zeros((N_VEHICLES, 2))
    idx = np.arange(N_VEHICLES)
    out = []
    for k in range(1, N_STEPS + 1):
        p_before = p.copy()
        dyn.step(q, p, sp, idx, k * DT, DT)
        out.append((p - p_before) / DT)
    assert not dyn.accel.any()  # the commanded part stayed zero: what moved was the gust
    return np.concatenate(out)


def test_gusts_are_zero_mean_with_the_configured_std():
    """Per axis: the sample mean within a normal interval of 0 (σ known) and the sample
    variance within the chi-square interval of gust_std²; the same interval rejects a
    gust twice as strong (4 σ²) and even a 10 % error in the std."""
    g = gust_samples()
    n = len(g)
    assert n == N_VEHICLES * N_STEPS
    a = ALPHA / 6  # 2 axes × (mean, variance) + the x–y correlation, two-sided
    z = norm.ppf(1 - a / 2)
    lo, hi = chi2.ppf(a / 2, n - 1), chi2.ppf(1 - a / 2, n - 1)
    # power by design: a std off by 10 % falls outside the acceptance region
    assert hi < (n - 1) * 1.1**2 and lo > (n - 1) / 1.1**2
    for ax in range(2):
        x = g[:, ax]
        assert abs(x.mean()) <= z * GUST_STD / math.sqrt(n), f"axis {ax}: mean {x.mean():.4f}"
        stat = (n - 1) * x.var(ddof=1) / GUST_STD**2
        assert lo <= stat <= hi, f"axis {ax}: var {x.var(ddof=1):.4f}, want {GUST_STD**2:.4f}"
        assert not lo <= stat / 4 <= hi  # the variance of a doubled std is rejected
    r = np.corrcoef(g[:, 0], g[:, 1])[0, 1]  # independent axes
    assert abs(r) * math.sqrt(n) <= z, f"x–y correlation {r:.4f}"
