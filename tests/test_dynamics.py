"""Vehicle dynamics under setpoints (type_mask semantics), end to end from pymavlink frames
through FleetEndpoint, against hand-written per-axis formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from cosim.core.params import Params
from cosim.mavlink.codec import FrameBatch
from cosim.vehicles.dynamics import AutopilotDynamics, IdealDynamics, Setpoints, make_dynamics
from cosim.vehicles.endpoint import FleetEndpoint

POS, VEL, ACC, YAWS = 1 | 2 | 4, 8 | 16 | 32, 64 | 128 | 256, 1024 | 2048
POS_ONLY, VEL_ONLY, ACC_ONLY, ALL = VEL | ACC | YAWS, POS | ACC | YAWS, POS | VEL | YAWS, YAWS
DT = 0.01


def frame(vehicle: int, mask: int, pos, vel, acc, t_ms: int = 0) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED for vehicle index `vehicle`, packed by pymavlink."""
    sysid = vehicle + 1
    link = mav.MAVLink(None, srcSystem=sysid, srcComponent=191)
    return link.set_position_target_local_ned_encode(
        t_ms, sysid, 1, mav.MAV_FRAME_LOCAL_NED, mask,
        pos[0], pos[1], -20.0, vel[0], vel[1], 0.0, acc[0], acc[1], 0.0, 0.0, 0.0,
    ).pack(link)  # fmt: skip


def endpoint_with(frames: list[bytes], n: int) -> FleetEndpoint:
    ep = FleetEndpoint(n, 20.0)
    link = np.array([int(f[5]) - 1 for f in frames])  # header byte 5 = sysid
    assert ep.receive_setpoints(FrameBatch.from_frames(frames), link, 0.0).all()
    return ep


# float32-exact values, so the oracle needs no wire rounding
Q0, P0 = (3.0, -4.0), (1.5, 0.5)
SP_POS, SP_VEL, SP_ACC = (10.0, -2.0), (-0.75, 2.25), (0.5, -1.25)


def ideal_oracle(mode: str, q, p, x, v, a):
    """One step of the ideal model on one axis: the most specific command wins."""
    if mode == "acc":
        return q + DT * p + 0.5 * DT * DT * a, p + DT * a
    if mode == "vel":
        return q + DT * v, v
    if mode == "pos":
        return x, 0.0
    return q + DT * p, p  # coast


IDEAL_CASES = {  # mask -> command mode per axis (x, y)
    "position only": (POS_ONLY, ("pos", "pos")),
    "velocity only": (VEL_ONLY, ("vel", "vel")),
    "acceleration only": (ACC_ONLY, ("acc", "acc")),
    "pos+vel+acc (0xC00)": (ALL, ("acc", "acc")),
    "pos+vel": (ACC | YAWS, ("vel", "vel")),
    "pos+acc": (VEL | YAWS, ("acc", "acc")),
    "x position, y velocity": (2 | 8 | ACC, ("pos", "vel")),
    "x acceleration, y nothing": (POS | VEL | 128, ("acc", "coast")),
    "nothing (all ignored)": (POS | VEL | ACC, ("coast", "coast")),
}


@pytest.mark.parametrize("case", list(IDEAL_CASES), ids=list(IDEAL_CASES))
def test_ideal_dynamics_follows_type_mask(case):
    mask, modes = IDEAL_CASES[case]
    ep = endpoint_with([frame(1, mask, SP_POS, SP_VEL, SP_ACC)], 3)
    q = np.array([[0.0, 0.0], Q0, [7.0, 7.0]])
    p = np.array([[1.0, 1.0], P0, [1.0, 1.0]])
    q_before, p_before = q.copy(), p.copy()
    IdealDynamics().step(q, p, ep.setpoints, np.array([1]), 0.0, DT)
    for ax in range(2):
        eq, ep_ = ideal_oracle(modes[ax], Q0[ax], P0[ax], SP_POS[ax], SP_VEL[ax], SP_ACC[ax])
        assert q[1, ax] == pytest.approx(eq, abs=1e-14)
        assert p[1, ax] == pytest.approx(ep_, abs=1e-14)
    # vehicles not stepped (idx) do not move
    np.testing.assert_array_equal(q[[0, 2]], q_before[[0, 2]])
    np.testing.assert_array_equal(p[[0, 2]], p_before[[0, 2]])


def test_ideal_dynamics_acceleration_is_the_exact_zoh_over_many_steps():
    sp = Setpoints(1)
    sp.use_acc[:] = True
    sp.acc[0] = (0.5, -0.25)
    q, p = np.array([[1.0, 2.0]]), np.array([[-1.0, 0.5]])
    n = 100
    for _ in range(n):
        IdealDynamics().step(q, p, sp, np.array([0]), 0.0, DT)
    t = n * DT
    np.testing.assert_allclose(
        q[0], [1.0 - t + 0.25 * t * t, 2.0 + 0.5 * t - 0.125 * t * t], atol=1e-12
    )
    np.testing.assert_allclose(p[0], [-1.0 + 0.5 * t, 0.5 - 0.25 * t], atol=1e-12)


# --- autopilot -------------------------------------------------------------------------

KP, KV = 4.0, 3.0


def autopilot(n: int = 3, **over) -> AutopilotDynamics:
    kw = {
        "vehicle_model": "autopilot",
        "autopilot_kp": KP,
        "autopilot_kv": KV,
        "autopilot_tau_s": 0.0,
        "max_speed_mps": 1e6,
        "max_accel_mps2": 1e6,
        "gust_std_mps2": 0.0,
        **over,
    }
    prm = Params(**kw)
    return AutopilotDynamics(prm, n, [np.random.default_rng(100 + i) for i in range(n)])


def autopilot_cmd(use, q, p, x, v, a, tau):
    """Per-axis command of a multicopter position controller, written out by hand:
    feed-forward + kp·(x_ref − q) + kv·(v_ref − p), the reference extrapolated over tau."""
    use_pos, use_vel, use_acc = use
    ff = a if use_acc else 0.0
    x_ref = x + (v * tau if use_vel else 0.0) + 0.5 * ff * tau * tau
    v_ref = (v if use_vel else 0.0) + ff * tau
    cmd = ff
    if use_pos:
        cmd += KP * (x_ref - q)
    if use_vel:
        cmd += KV * (v_ref - p)
    elif use_pos:
        cmd += KV * (0.0 - p)  # position only: velocity damped toward 0
    return cmd


AUTOPILOT_CASES = {
    "position only": (POS_ONLY, (True, False, False)),
    "velocity only": (VEL_ONLY, (False, True, False)),
    "acceleration only": (ACC_ONLY, (False, False, True)),
    "combined (0xC00)": (ALL, (True, True, True)),
    "pos+vel": (ACC | YAWS, (True, True, False)),
    "vel+acc": (POS | YAWS, (False, True, True)),
}


@pytest.mark.parametrize("case", list(AUTOPILOT_CASES), ids=list(AUTOPILOT_CASES))
@pytest.mark.parametrize("t_s", [0.5, 0.49])  # at the target time, and 10 ms before it
def test_autopilot_step_matches_hand_formula(case, t_s):
    mask, use = AUTOPILOT_CASES[case]
    ep = endpoint_with([frame(0, mask, SP_POS, SP_VEL, SP_ACC, t_ms=500)], 1)
    q, p = np.array([Q0]), np.array([P0])
    autopilot(1).step(q, p, ep.setpoints, np.array([0]), t_s, DT)
    tau = t_s - 0.5
    for ax in range(2):
        a = autopilot_cmd(use, Q0[ax], P0[ax], SP_POS[ax], SP_VEL[ax], SP_ACC[ax], tau)
        p_new = P0[ax] + DT * a
        assert p[0, ax] == pytest.approx(p_new, abs=1e-12)
        assert q[0, ax] == pytest.approx(Q0[ax] + 0.5 * DT * (P0[ax] + p_new), abs=1e-12)


def test_autopilot_on_the_controller_trajectory_applies_exactly_u():
    """The controller's mapping (pos = q + Tp + ½T²u, vel = p + Tu at t + T, u as
    feed-forward) seen from a vehicle that is on that trajectory commands exactly u, and
    the step equals the double integrator's zero-order hold."""
    T = DT
    q, p, u = np.array([[3.0, -4.0]]), np.array([[1.5, 0.5]]), np.array([[0.7, -2.2]])
    sp = Setpoints(1)
    sp.use_pos[:] = sp.use_vel[:] = sp.use_acc[:] = True
    sp.pos[:] = q + T * p + 0.5 * T * T * u
    sp.vel[:] = p + T * u
    sp.acc[:] = u
    sp.t_target_s[:] = 2.0 + T
    dyn = autopilot(1)
    q1, p1 = q.copy(), p.copy()
    dyn.step(q1, p1, sp, np.array([0]), 2.0, T)
    np.testing.assert_allclose(dyn.accel, u, atol=1e-9)
    np.testing.assert_allclose(q1, q + T * p + 0.5 * T * T * u, atol=1e-12)
    np.testing.assert_allclose(p1, p + T * u, atol=1e-9)


def test_autopilot_converges_to_position_and_velocity_setpoints():
    dyn = autopilot(2, autopilot_kp=2.0, autopilot_kv=3.0)
    sp = Setpoints(2)
    sp.use_pos[0] = True
    sp.pos[0] = (25.0, -10.0)
    sp.use_vel[1] = True
    sp.vel[1] = (2.0, -1.0)
    q, p = np.zeros((2, 2)), np.array([[1.0, 1.0], [0.0, 0.0]])
    for k in range(2000):
        dyn.step(q, p, sp, np.array([0, 1]), k * DT, DT)
    np.testing.assert_allclose(q[0], [25.0, -10.0], atol=1e-3)
    np.testing.assert_allclose(p[0], [0.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(p[1], [2.0, -1.0], atol=1e-6)


def test_autopilot_limits_acceleration_and_speed():
    dyn = autopilot(1, max_accel_mps2=3.0, max_speed_mps=5.0)
    sp = Setpoints(1)
    sp.use_pos[0] = True
    sp.pos[0] = (1000.0, 1000.0)
    q, p = np.zeros((1, 2)), np.zeros((1, 2))
    dyn.step(q, p, sp, np.array([0]), 0.0, DT)
    assert math.hypot(*dyn.accel[0]) == pytest.approx(3.0, rel=1e-12)
    np.testing.assert_allclose(dyn.accel[0], [3.0 / math.sqrt(2)] * 2, rtol=1e-12)
    speeds = []
    for k in range(1, 500):
        dyn.step(q, p, sp, np.array([0]), k * DT, DT)
        speeds.append(math.hypot(*p[0]))
    assert max(speeds) <= 5.0 + 1e-9
    assert speeds[-1] == pytest.approx(5.0, rel=1e-9)


def test_autopilot_first_order_response():
    tau_s, a_ff = 0.05, 2.0
    dyn = autopilot(1, autopilot_tau_s=tau_s)
    sp = Setpoints(1)
    sp.use_acc[0] = True
    sp.acc[0] = (a_ff, 0.0)
    q, p = np.zeros((1, 2)), np.zeros((1, 2))
    for k in range(1, 21):
        dyn.step(q, p, sp, np.array([0]), 0.0, DT)
        assert dyn.accel[0, 0] == pytest.approx(a_ff * (1 - math.exp(-k * DT / tau_s)), rel=1e-12)


def test_autopilot_gusts_come_from_each_vehicles_own_stream():
    def run(idx):
        dyn = autopilot(3, gust_std_mps2=0.5)
        sp = Setpoints(3)
        q, p = np.zeros((3, 2)), np.zeros((3, 2))
        for k in range(50):
            dyn.step(q, p, sp, np.array(idx), k * DT, DT)
        return q, p

    q_all, p_all = run([0, 1, 2])
    q_one, p_one = run([1])
    np.testing.assert_array_equal(q_all[1], q_one[1])  # vehicle 1 alone: same draws
    np.testing.assert_array_equal(p_all[1], p_one[1])
    assert np.abs(p_all).min() > 0  # gusts do push
    assert not np.array_equal(p_all[0], p_all[1])
    np.testing.assert_array_equal(q_one[[0, 2]], 0.0)  # not stepped, not moved


def test_make_dynamics_picks_the_model():
    assert isinstance(make_dynamics(Params(vehicle_model="ideal"), 2, []), IdealDynamics)
    rngs = [np.random.default_rng(0)] * 2
    assert isinstance(make_dynamics(Params(vehicle_model="autopilot"), 2, rngs), AutopilotDynamics)
