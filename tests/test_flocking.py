"""The flocking law (method.md §1, §2, §5, §6): hand-worked values and a brute-force oracle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cosim.core.params import Params
from cosim.swarm.grid import PairTracker, neighbor_pairs
from cosim.swarm.law import (
    bump,
    control_input,
    control_pairs,
    link_strength,
    pair_force,
    pair_term,
    phi,
    sigma_norm,
    zoh_step,
)


def pair_accel(dq, dp, n_users, prm: Params) -> np.ndarray:
    """The production per-pair term (`law.pair_term`) over arrays of pairs."""
    return np.array(
        [pair_term(*dq[k], *dp[k], float(n_users[k]), prm.law_record[0]) for k in range(len(dq))]
    )


PARAMS = Params()
REPULSIVE = Params(pair_force="repulsive")
LATTICE = Params(pair_force="lattice")
R_SIGMA = (math.sqrt(58.6) - 1.0) / 0.1  # ‖24‖_σ with ε = 0.1
D_SIGMA = (math.sqrt(41.0) - 1.0) / 0.1  # ‖20‖_σ
N_SIGMA = (math.sqrt(641.0) - 1.0) / 0.1  # ‖80‖_σ


# --- σ-norm -----------------------------------------------------------------


def test_sigma_norm_scalar_by_hand():
    assert float(sigma_norm(3.0, 0.1)) == pytest.approx((math.sqrt(1.9) - 1.0) / 0.1, rel=1e-14)
    assert float(sigma_norm(0.0, 0.1)) == 0.0
    assert float(sigma_norm(-3.0, 0.1)) == pytest.approx((math.sqrt(1.9) - 1.0) / 0.1)
    # ε = 1, x = √3: (√4 − 1)/1 = 1
    assert float(sigma_norm(math.sqrt(3.0), 1.0)) == pytest.approx(1.0, rel=1e-14)


def test_sigma_norm_elementwise_and_vector():
    out = sigma_norm(np.array([0.0, 3.0, -3.0, 24.0]), 0.1)
    expect = [0.0, (math.sqrt(1.9) - 1) / 0.1, (math.sqrt(1.9) - 1) / 0.1, R_SIGMA]
    np.testing.assert_allclose(out, expect, rtol=1e-13)
    v = np.array([[3.0, 4.0], [0.0, 0.0], [-6.0, 8.0]])
    # ‖(3,4)‖ = 5: (√3.5 − 1)/0.1 ; ‖(−6,8)‖ = 10: (√11 − 1)/0.1
    expect = [(math.sqrt(3.5) - 1) / 0.1, 0.0, (math.sqrt(11.0) - 1) / 0.1]
    np.testing.assert_allclose(sigma_norm(v, 0.1, axis=-1), expect, rtol=1e-13)
    assert sigma_norm(v, 0.1, axis=-1).shape == (3,)


@given(x=st.floats(0.0, 1e3), eps=st.floats(1e-3, 10.0))
def test_sigma_norm_properties(x, eps):
    s = float(sigma_norm(x, eps))
    assert s == pytest.approx((math.sqrt(1 + eps * x * x) - 1) / eps, rel=1e-12, abs=1e-12)
    assert 0.0 <= s <= x * x / 2 + 1e-9  # √(1+t) ≤ 1 + t/2
    assert s <= x / math.sqrt(eps) + 1e-9  # grows at most linearly


# --- bump -------------------------------------------------------------------


def test_bump_each_branch():
    assert float(bump(0.0, 0.2)) == 1.0
    assert float(bump(0.1, 0.2)) == 1.0  # plateau z < z1
    assert float(bump(0.2, 0.2)) == pytest.approx(1.0)  # cos(0) at z = z1
    assert float(bump(0.6, 0.2)) == pytest.approx(0.5, abs=1e-15)  # midpoint: cos(π/2)
    # z = 0.4: 0.5(1 + cos(π/4))
    assert float(bump(0.4, 0.2)) == pytest.approx(0.5 * (1 + math.sqrt(0.5)), rel=1e-14)
    assert float(bump(1.0, 0.2)) == 0.0  # z ≥ z0
    assert float(bump(7.0, 0.2)) == 0.0


def test_bump_z1_zero_and_other_z0():
    assert float(bump(0.0, 0.0)) == 1.0
    assert float(bump(0.5, 0.0)) == pytest.approx(0.5, abs=1e-15)
    assert float(bump(0.25, 0.0)) == pytest.approx(0.5 * (1 + math.sqrt(0.5)), rel=1e-14)
    assert float(bump(1.0, 0.0)) == 0.0
    assert float(bump(1.5, 1.0, 2.0)) == pytest.approx(0.5, abs=1e-15)
    assert float(bump(2.5, 1.0, 2.0)) == 0.0
    assert float(bump(0.5, 1.0, 2.0)) == 1.0


@given(z=st.floats(0.0, 3.0), z1=st.floats(0.0, 0.95))
def test_bump_matches_branch_oracle(ref, z, z1):
    assert float(bump(z, z1)) == pytest.approx(ref.bump(z, z1), abs=1e-12)
    assert 0.0 <= float(bump(z, z1)) <= 1.0


def test_bump_is_nonincreasing():
    z = np.linspace(0.0, 1.5, 2001)
    assert np.all(np.diff(bump(z, 0.2)) <= 1e-15)


def test_bump_degenerate_plateau_gamma_one():
    with np.errstate(all="ignore"):
        out = bump(np.array([0.5, 1.0, 1.5]), 1.0)
    np.testing.assert_array_equal(out, [1.0, 0.0, 0.0])


# --- φ ----------------------------------------------------------------------


def test_phi_even_case_a_equals_b():
    assert float(phi(0.0, 5.0, 5.0)) == 0.0
    # c = 0: φ(z) = 5z/√(1+z²); φ(1) = 5/√2, φ(√3) = 5√3/2
    assert float(phi(1.0, 5.0, 5.0)) == pytest.approx(5.0 / math.sqrt(2.0), rel=1e-14)
    assert float(phi(math.sqrt(3.0), 5.0, 5.0)) == pytest.approx(2.5 * math.sqrt(3.0))
    z = np.linspace(-50, 50, 1001)
    np.testing.assert_allclose(phi(-z, 5.0, 5.0), -phi(z, 5.0, 5.0), atol=1e-14)  # odd
    assert float(phi(1e8, 5.0, 5.0)) == pytest.approx(5.0, rel=1e-12)  # limit a
    assert float(phi(-1e8, 5.0, 5.0)) == pytest.approx(-5.0, rel=1e-12)


def test_phi_uneven_case():
    a, b = 3.0, 7.0
    c = 4.0 / math.sqrt(84.0)  # |a − b|/√(4ab)
    assert float(phi(-c, a, b)) == pytest.approx((a - b) / 2, rel=1e-14)  # = −2
    # c/√(1+c²) = |a−b|/(a+b), so φ(0) = ½(|a−b| + (a−b)) = 0 for a < b
    assert float(phi(0.0, a, b)) == pytest.approx(0.0, abs=1e-14)
    assert float(phi(1e9, a, b)) == pytest.approx(a, rel=1e-9)  # upper limit a
    assert float(phi(-1e9, a, b)) == pytest.approx(-b, rel=1e-9)  # lower limit −b
    # z = 1 − c: ½[10/√2 − 4]
    assert float(phi(1.0 - c, a, b)) == pytest.approx(0.5 * (10 / math.sqrt(2) - 4), rel=1e-13)


@given(z=st.floats(-100, 100), a=st.floats(0.1, 20), b=st.floats(0.1, 20))
def test_phi_matches_formula(ref, z, a, b):
    assert float(phi(z, a, b)) == pytest.approx(ref.phi(z, a, b), rel=1e-12, abs=1e-12)
    assert -b - 1e-9 <= float(phi(z, a, b)) <= a + 1e-9


# --- link strength -------------------------------------------------------------


def test_link_strength_by_hand():
    q = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 15.0], [100.0, 0.0]])
    A = link_strength(q, PARAMS)
    # 0–1 at 3 m: σ(3)/σ(24) ≈ 0.0569 < γ = 0.2 → 1 (plateau)
    assert A[0, 1] == 1.0
    # 0–2 at 15 m: ratio (√23.5 − 1)/(√58.6 − 1) in the cosine branch
    z = (math.sqrt(23.5) - 1) / (math.sqrt(58.6) - 1)
    assert 0.2 < z < 1.0
    assert A[0, 2] == pytest.approx(0.5 * (1 + math.cos(math.pi * (z - 0.2) / 0.8)), rel=1e-12)
    # 1–2 at √234 ≈ 15.3 m; 3 is isolated
    assert A[1, 2] > 0.0
    assert np.all(A[3] == 0.0) and np.all(A[:, 3] == 0.0)


def test_link_strength_exactly_at_r_is_zero():
    q = np.array([[0.0, 0.0], [24.0, 0.0], [0.0, 23.9]])
    A = link_strength(q, PARAMS)
    assert A[0, 1] == 0.0
    assert A[0, 2] > 0.0


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40), gamma=st.floats(0.0, 0.9))
def test_link_strength_properties(ref, seed, n, gamma):
    prm = Params(gamma=gamma)
    rng = np.random.default_rng(seed)
    q = rng.uniform(-40, 40, size=(n, 2))
    A = link_strength(q, prm)
    assert A.shape == (n, n)
    np.testing.assert_array_equal(A, A.T)
    np.testing.assert_array_equal(np.diag(A), 0.0)
    dist = np.sqrt(((q[:, None] - q[None]) ** 2).sum(-1))
    off = ~np.eye(n, dtype=bool)
    # away from a sliver at r where the cosine underflows to exactly 0
    clear = off & (np.abs(dist - prm.r) > 1e-4)
    np.testing.assert_array_equal((A > 0)[clear], (dist < prm.r)[clear])
    for i in range(n):
        for j in range(n):
            if i != j:
                assert A[i, j] == pytest.approx(ref.link(dist[i, j], prm), abs=1e-12)


# --- Ψ: the pair force ------------------------------------------------------------


def test_pair_force_repulsive_never_positive():
    z = np.linspace(0.0, 3 * R_SIGMA, 5001)
    psi = pair_force(z, REPULSIVE)
    assert np.all(psi <= 0.0)
    assert np.all(psi[z >= D_SIGMA] == 0.0)  # zero beyond d's σ-norm
    assert np.all(psi[(z > 0) & (z < D_SIGMA)] < 0.0)  # strictly repulsive below d


def test_pair_force_lattice_sign():
    z = np.linspace(0.0, 3 * R_SIGMA, 5001)
    psi = pair_force(z, LATTICE)
    assert np.all(psi[(z > D_SIGMA) & (z < R_SIGMA)] > 0.0)  # attracts between d and r
    assert np.all(psi[z >= R_SIGMA] == 0.0)  # zero beyond r
    assert np.all(psi[z < D_SIGMA] < 0.0)
    below = z < D_SIGMA
    np.testing.assert_array_equal(pair_force(z[below], REPULSIVE), psi[below])


def test_pair_force_by_hand():
    # at 10 m: z = (√11 − 1)/0.1 and z/σ(24) ≈ 0.348 > γ: the cosine branch
    z = (math.sqrt(11.0) - 1.0) / 0.1
    t = (z / R_SIGMA - 0.2) / 0.8
    a_ij = 0.5 * (1 + math.cos(math.pi * t))
    zd = z - D_SIGMA
    expect = a_ij * 5.0 * zd / math.sqrt(1 + zd * zd)
    assert float(pair_force(np.array([z]), LATTICE)[0]) == pytest.approx(expect, rel=1e-12)
    assert float(pair_force(np.array([z]), REPULSIVE)[0]) == pytest.approx(expect, rel=1e-12)
    assert expect < 0


@given(z=st.floats(0.0, 200.0), pf=st.sampled_from(["repulsive", "lattice"]))
def test_pair_force_matches_oracle(ref, z, pf):
    prm = Params(pair_force=pf)
    assert float(pair_force(np.array([z]), prm)[0]) == pytest.approx(ref.psi(z, prm), abs=1e-12)


def test_pair_force_uneven_sigmoid():
    prm = Params(a=3.0, b=7.0, pair_force="lattice")
    z = np.array([0.0, 10.0, D_SIGMA, 60.0])
    c = 4.0 / math.sqrt(84.0)
    for zi, out in zip(z, pair_force(z, prm), strict=True):
        zc = zi - D_SIGMA + c
        a_ij = (
            1.0
            if zi / R_SIGMA < 0.2
            else 0.5 * (1 + math.cos(math.pi * (zi / R_SIGMA - 0.2) / 0.8))
        )
        expect = a_ij * 0.5 * (10 * zc / math.sqrt(1 + zc * zc) - 4)
        assert out == pytest.approx(expect, abs=1e-12)


# --- single pairs through control_input ---------------------------------------------


def _two(q1, p0=(0.0, 0.0), p1=(0.0, 0.0), n_users=(0, 0), prm=PARAMS):
    """u of MAP 0 at the origin and MAP 1 at q1; each MAP's nearest centre is itself."""
    q = np.array([[0.0, 0.0], q1], dtype=float)
    p = np.array([p0, p1], dtype=float)
    return control_input(q, p, np.array(n_users), q.copy(), prm)


def test_repulsion_pushes_apart_and_is_symmetric():
    u = _two((6.0, 8.0))  # 10 m apart, < d
    z = (math.sqrt(11.0) - 1.0) / 0.1
    a_ij = 0.5 * (1 + math.cos(math.pi * (z / R_SIGMA - 0.2) / 0.8))
    zd = z - D_SIGMA
    mag = a_ij * 5.0 * zd / math.sqrt(1 + zd * zd)  # Ψ < 0
    n01 = np.array([6.0, 8.0]) / math.sqrt(11.0)  # n_ij = (q_j − q_i)/√(1 + ε·100)
    np.testing.assert_allclose(u[0], mag * n01, rtol=1e-12)
    np.testing.assert_allclose(u[1], -u[0], rtol=1e-12)
    assert u[0] @ np.array([6.0, 8.0]) < 0  # away from the neighbour


@pytest.mark.parametrize("dist", [20.0, 21.0, 23.0, 24.0])
def test_repulsive_reading_is_silent_between_d_and_r(dist):
    u = _two((dist, 0.0))
    np.testing.assert_array_equal(u, 0.0)


def test_lattice_attracts_between_d_and_r():
    u = _two((0.0, 22.0), prm=LATTICE)
    assert u[0, 1] > 0 and u[1, 1] < 0
    assert u[0, 0] == 0.0
    assert np.all(_two((0.0, 25.0), prm=LATTICE) == 0.0)  # beyond r: nothing


def test_load_term_zero_unless_overloaded():
    for n in (0, 79, 80):
        np.testing.assert_array_equal(_two((22.0, 0.0), n_users=(n, n)), 0.0)


def test_load_term_pulls_toward_overloaded_neighbour():
    u = _two((22.0, 0.0), n_users=(0, 100))
    # excess 20: σ(20)/σ(80) = (√41 − 1)/(√641 − 1); load = 5(1 − ½(1 + cos(π ratio)))
    ratio = (math.sqrt(41.0) - 1) / (math.sqrt(641.0) - 1)
    load = 5.0 * (1 - 0.5 * (1 + math.cos(math.pi * ratio)))
    n01 = 22.0 / math.sqrt(1 + 0.1 * 22.0**2)
    assert load > 0
    np.testing.assert_allclose(u[0], [load * n01, 0.0], rtol=1e-12)  # toward MAP 1
    np.testing.assert_array_equal(u[1], 0.0)  # MAP 0 is not overloaded


def test_load_term_saturates_at_a_and_acts_up_to_r():
    u = _two((0.0, 24.0), n_users=(0, 80 + 10_000))  # ratio ≥ 1 → load = a; ‖dq‖ = r
    np.testing.assert_allclose(u[0], [0.0, 5.0 * 24.0 / math.sqrt(58.6)], rtol=1e-12)
    assert np.all(_two((0.0, 24.5), n_users=(0, 10_000)) == 0.0)


def test_no_load_term_a_hair_beyond_r(ref):
    """A MAP 24 nm past r is no neighbour (N_i: ‖q_i − q_j‖ ≤ r), however overloaded:
    the load term, which acts up to r where a_ij = 0, must not leak past it when the pair
    is a candidate (a Verlet-list superset in the kernel, any fresh entry in a controller)."""
    users = np.array([1e4, 1e4])
    for far in [(24.0 * (1 + 1e-9), 0.0), (0.0, -24.0 * (1 + 1e-9))]:
        assert pair_term(*far, 0.3, -0.2, 1e4, PARAMS.law_record[0]) == (0.0, 0.0)
        q = np.array([(0.0, 0.0), far])
        i, j = np.array([0, 1]), np.array([1, 0])  # both directions as candidates
        u = control_pairs(q, np.zeros((2, 2)), users, q.copy(), i, j, PARAMS.law_record)
        oracle = ref.control(q, np.zeros((2, 2)), users, q.copy(), PARAMS)
        np.testing.assert_array_equal(oracle, 0.0)
        np.testing.assert_array_equal(u, oracle)


@pytest.mark.parametrize("prm", [REPULSIVE, LATTICE], ids=["repulsive", "lattice"])
def test_load_at_exactly_n_max_is_bitwise_unloaded(prm):
    """N_u = N_max is not overloaded: (N_u − N_max)⁺ = 0 and the load term is exactly 0,
    so such a neighbour's pair term is bit-identical to an unloaded one's (signed zeros
    included), also at exactly r, where a_ij = 0 and only a load term could act."""
    law = prm.law_record[0]
    for dq in [(-24.0, 0.0), (0.0, -24.0), (24.0, 0.0), (-14.4, -19.2), (-10.0, -3.0)]:
        for dp in [(-1.0, -1.0), (0.5, -2.0), (0.0, 0.0)]:
            at_max = np.array(pair_term(*dq, *dp, float(prm.n_max), law))
            unloaded = np.array(pair_term(*dq, *dp, 0.0, law))
            assert at_max.tobytes() == unloaded.tobytes(), (dq, dp, at_max, unloaded)


def test_velocity_consensus_by_hand():
    prm = Params(c1=0.0, c2=0.0)  # isolate g: f does not depend on p
    for dist in (3.0, 15.0):
        q = np.array([[0.0, 0.0], [dist, 0.0]])
        p = np.array([[1.0, -2.0], [4.0, 2.0]])
        centers = np.array([[0.0, 0.0]])
        u_p = control_input(q, p, np.zeros(2), centers, prm)
        u_0 = control_input(q, np.zeros((2, 2)), np.zeros(2), centers, prm)
        zr = ((math.sqrt(1 + 0.1 * dist * dist) - 1) / 0.1) / R_SIGMA
        a_ij = 1.0 if zr < 0.2 else 0.5 * (1 + math.cos(math.pi * (zr - 0.2) / 0.8))
        if dist == 3.0:
            assert a_ij == 1.0
        else:
            assert 0 < a_ij < 1
        np.testing.assert_allclose(u_p[0] - u_0[0], a_ij * (p[1] - p[0]), rtol=1e-12)
        np.testing.assert_allclose(u_p[1] - u_0[1], a_ij * (p[0] - p[1]), rtol=1e-12)


def test_navigation_single_map_goes_to_nearest_centre():
    q = np.array([[10.0, 0.0]])
    p = np.array([[1.5, -0.5]])
    centers = np.array([[0.0, 0.0], [12.0, 5.0], [-30.0, 0.0]])  # nearest: (12, 5)
    u = control_input(q, p, np.array([500]), centers, PARAMS)
    expect = 0.2 * (np.array([12.0, 5.0]) - q[0]) - 0.1 * p[0]
    np.testing.assert_allclose(u[0], expect, rtol=1e-14)


def test_navigation_uses_nearest_centre_per_map():
    q = np.array([[-90.0, 0.0], [90.0, 0.0]])  # far apart: no pair terms
    centers = np.array([[-50.0, 10.0], [60.0, -20.0]])
    u = control_input(q, np.zeros((2, 2)), np.zeros(2), centers, PARAMS)
    np.testing.assert_allclose(u[0], 0.2 * (centers[0] - q[0]))
    np.testing.assert_allclose(u[1], 0.2 * (centers[1] - q[1]))


# --- pair_accel --------------------------------------------------------------------


def test_pair_accel_direction_and_magnitude():
    # ‖dq‖ = 22 (Ψ = 0 under the repulsive reading), dp = 0: only the load term · n_ij
    dq = np.array([[0.0, 22.0], [-13.2, 17.6]])  # both 22 m long
    n_users = np.array([100, 100])
    out = pair_accel(dq, np.zeros_like(dq), n_users, PARAMS)
    ratio = (math.sqrt(41.0) - 1) / (math.sqrt(641.0) - 1)
    load = 5.0 * (1 - 0.5 * (1 + math.cos(math.pi * ratio)))
    root = math.sqrt(1 + 0.1 * 22.0**2)
    np.testing.assert_allclose(out, load * dq / root, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), load * 22.0 / root, rtol=1e-12)


@given(seed=st.integers(0, 2**32 - 1), pf=st.sampled_from(["repulsive", "lattice"]))
def test_pair_accel_matches_oracle(ref, seed, pf):
    prm = Params(pair_force=pf)
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * np.pi, 20)
    dist = rng.uniform(0.01, 24.0, 20)
    dq = np.stack([dist * np.cos(ang), dist * np.sin(ang)], axis=1)
    dp = rng.normal(size=(20, 2))
    n_users = rng.integers(0, 300, 20)
    out = pair_accel(dq, dp, n_users, prm)
    for k in range(20):
        d = math.hypot(*dq[k])
        coef = ref.psi(ref.sigma(d, prm.eps), prm) + ref.load(float(n_users[k]), prm)
        expect = coef * dq[k] / math.sqrt(1 + prm.eps * d * d) + ref.link(d, prm) * dp[k]
        np.testing.assert_allclose(out[k], expect, rtol=1e-10, atol=1e-12)


# --- the whole law against the O(L²) oracle -------------------------------------------


def _random_state(rng, n, spread):
    q = rng.uniform(-spread, spread, size=(n, 2))
    p = rng.normal(0.0, 2.0, size=(n, 2))
    n_users = rng.integers(0, 200, size=n)  # many above N_max = 80
    centers = rng.uniform(-60, 60, size=(rng.integers(1, 5), 2))
    return q, p, n_users, centers


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 30),
    spread=st.sampled_from([10.0, 30.0, 60.0]),
    pf=st.sampled_from(["repulsive", "lattice"]),
)
def test_control_input_matches_bruteforce(ref, seed, n, spread, pf):
    prm = Params(pair_force=pf)
    rng = np.random.default_rng(seed)
    q, p, n_users, centers = _random_state(rng, n, spread)
    u = control_input(q, p, n_users, centers, prm)
    assert u.shape == (n, 2)
    np.testing.assert_allclose(u, ref.control(q, p, n_users, centers, prm), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("pf", ["repulsive", "lattice"])
@pytest.mark.parametrize(
    "overrides",
    [
        {"a": 3.0, "b": 7.0},
        {"a": 7.0, "b": 2.0},
        {"gamma": 0.0},
        {"gamma": 0.6, "eps": 0.5},
        {"r": 40.0, "d": 10.0, "n_max": 5},
        {"c1": 1.0, "c2": 0.0},
    ],
)
def test_control_input_other_parameters(ref, pf, overrides):
    prm = Params(pair_force=pf, **overrides)
    rng = np.random.default_rng(12345)
    for _ in range(3):
        q, p, n_users, centers = _random_state(rng, 25, 30.0)
        u = control_input(q, p, n_users, centers, prm)
        np.testing.assert_allclose(
            u, ref.control(q, p, n_users, centers, prm), rtol=1e-9, atol=1e-9
        )


@pytest.mark.parametrize("pf", ["repulsive", "lattice"])
def test_control_input_overloaded_neighbours_uneven(ref, pf):
    """a = 3 ≠ b = 7 and user counts up to 3·N_max: the load term (gain a, not b) fires on
    many neighbour pairs, and `control_input` equals the O(L²) oracle."""
    prm = Params(pair_force=pf, a=3.0, b=7.0)
    rng = np.random.default_rng(2024)
    q, p = rng.uniform(-30, 30, size=(30, 2)), rng.normal(0.0, 2.0, size=(30, 2))
    n_users = rng.integers(0, 3 * prm.n_max + 1, size=30)
    centers = rng.uniform(-60, 60, size=(3, 2))
    dist = np.sqrt(((q[:, None] - q[None]) ** 2).sum(-1))
    loaded = (dist <= prm.r) & (n_users[None, :] > prm.n_max) & ~np.eye(30, dtype=bool)
    assert np.count_nonzero(loaded) > 50  # the load term fires
    u = control_input(q, p, n_users, centers, prm)
    np.testing.assert_allclose(u, ref.control(q, p, n_users, centers, prm), rtol=1e-9, atol=1e-9)


def test_control_input_exact_lattice_neighbours(ref):
    # MAPs on a square grid of spacing 24 = r: every neighbour sits exactly at r
    g = np.arange(4) * 24.0
    q = np.array([(x, y) for x in g for y in g])
    p = np.zeros_like(q)
    n_users = np.where(np.arange(16) % 3 == 0, 150, 10)
    centers = np.array([[36.0, 36.0]])
    u = control_input(q, p, n_users, centers, PARAMS)
    np.testing.assert_allclose(u, ref.control(q, p, n_users, centers, PARAMS), atol=1e-12)


def test_total_pair_force_is_internal():
    # without load terms and navigation, the pair forces cancel: Σ_i u_i = 0
    prm = Params(c1=0.0, c2=0.0, pair_force="lattice")
    rng = np.random.default_rng(7)
    q = rng.uniform(-30, 30, size=(40, 2))
    p = rng.normal(size=(40, 2))
    u = control_input(q, p, np.zeros(40), np.zeros((1, 2)), prm)
    assert np.abs(u.sum(axis=0)).max() < 1e-9
    assert np.abs(u).max() > 0.1


# --- neighbours and the pair tracker ------------------------------------------------


def _brute_pairs(q, r):
    d2 = ((q[:, None] - q[None]) ** 2).sum(-1)
    return {(i, j) for i in range(len(q)) for j in range(len(q)) if i != j and d2[i, j] <= r * r}


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 50))
def test_neighbor_pairs_bruteforce(seed, n):
    rng = np.random.default_rng(seed)
    q = np.round(rng.uniform(-50, 50, size=(n, 2)))  # integer grid: distances exactly r occur
    i, j = neighbor_pairs(q, 24.0)
    got = list(zip(i.tolist(), j.tolist(), strict=True))
    assert got == sorted(got)
    assert set(got) == _brute_pairs(q, 24.0)
    assert len(set(got)) == len(got)


def test_neighbor_pairs_includes_distance_exactly_r():
    i, j = neighbor_pairs(np.array([[0.0, 0.0], [24.0, 0.0], [48.5, 0.0]]), 24.0)
    assert list(zip(i.tolist(), j.tolist(), strict=True)) == [(0, 1), (1, 0)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pair_tracker_exact_under_drift_and_jumps(seed):
    rng = np.random.default_rng(seed)
    n, r = 40, 24.0
    q = rng.uniform(-60, 60, size=(n, 2))
    v = rng.normal(0, 0.3, size=(n, 2))
    tr = PairTracker(r)
    for step in range(120):
        q = q + v
        if step % 37 == 5:
            q[rng.integers(n)] += rng.uniform(-30, 30, 2)  # a big jump: forces a rebuild
        i, j, mask = tr.pairs(q)
        cand = set(zip(i.tolist(), j.tolist(), strict=True))
        assert len(cand) == len(i)
        true = _brute_pairs(q, r)
        assert true <= cand
        got = {(a, b) for a, b, m in zip(i.tolist(), j.tolist(), mask.tolist(), strict=True) if m}
        assert got == true
    assert 1 < tr.rebuilds < 120


def test_pair_tracker_rebuilds_when_size_changes():
    tr = PairTracker(24.0)
    q = np.array([[0.0, 0.0], [10.0, 0.0], [40.0, 0.0]])
    tr.pairs(q)
    *_, mask = tr.pairs(q[[0, 2]])  # MAP 1 removed: indices shift
    assert tr.rebuilds == 2
    assert not mask.any()


# --- ZOH integration -------------------------------------------------------------------


def test_zoh_one_step_by_hand():
    q, p, u = np.array([[1.0, 2.0]]), np.array([[3.0, -1.0]]), np.array([[2.0, 4.0]])
    q1, p1 = zoh_step(q, p, u, 0.5)
    np.testing.assert_allclose(q1, [[1 + 1.5 + 0.25, 2 - 0.5 + 0.5]])
    np.testing.assert_allclose(p1, [[4.0, 1.0]])


@given(
    seed=st.integers(0, 2**32 - 1),
    ts=st.sampled_from([0.01, 0.05, 0.1]),
    n_steps=st.integers(1, 1000),
)
def test_zoh_exact_for_constant_input(seed, ts, n_steps):
    rng = np.random.default_rng(seed)
    q0, p0, u = (rng.normal(0, 10, size=(5, 2)) for _ in range(3))
    q, p = q0, p0
    for _ in range(n_steps):
        q, p = zoh_step(q, p, u, ts)
    t = n_steps * ts
    np.testing.assert_allclose(q, q0 + t * p0 + 0.5 * t * t * u, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(p, p0 + t * u, rtol=1e-9, atol=1e-9)
