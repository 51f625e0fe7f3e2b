"""End to end: what the co-simulation's radio, controllers and vehicles do, seen from outside.

The co-simulation runs unmodified; the tests only watch it through frame taps and
compare with independent oracles: the SPEC's a_ij (`ref.link`) on the true positions,
the README's setpoint formula, and pymavlink for every frame built or read. (The lossy
ground link inside a co-simulation is in test_radio_stats.py.)"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from cosim.core.params import Params
from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.messages import COMPANION_COMPID, SETPOINT
from cosim.sim.engine import CoSimulation
from cosim.vehicles.dynamics import make_dynamics
from cosim.vehicles.endpoint import FleetEndpoint

Z = 4.0  # normal quantile of the Poisson-binomial check (two-sided p ≈ 6e-5)


def decode(batch: FrameBatch) -> list:
    """Every frame of a batch, decoded by pymavlink."""
    msgs = mav.MAVLink(None).parse_buffer(b"".join(batch.frames())) or []
    assert len(msgs) == len(batch)
    return msgs


# --- the bump radio inside a running co-simulation ---------------------------------------


def test_cosim_bump_radio_delivers_each_beacon_with_probability_a_ij(ref):
    """At every beacon round a tap records who sends (pymavlink's array_id), the true
    positions and the link counters so far. Each copy to an alive MAP j ≠ i is then a
    Bernoulli(a_ij) with a_ij = ref.link(‖q_i − q_j‖): links with a_ij = 1 deliver every
    copy, links with a_ij = 0 are never sent, and the total delivered is Poisson-binomial,
    mean Σa, variance Σa(1 − a). The same data reject a radio delivering with a_ij²."""
    prm = Params(L=30, M=200, duration_s=3.0, radio_model="bump", init_pos_box_m=(-40.0, 40.0))
    assert prm.bit_error_rate == 0 and not prm.jamming and not prm.failures
    rounds: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def tap(t_us: int, link: str, batch: FrameBatch, _owner) -> None:
        if link == "radio":  # called right before the medium broadcasts this batch
            senders = np.array([m.array_id for m in decode(batch)])
            counts = sim.medium.counters.delivered.copy()
            rounds.append((senders, sim.alive.copy(), sim.world.q.copy(), counts))

    sim = CoSimulation(prm, 3, taps=[tap])
    sim.run()
    assert len(rounds) == round(prm.duration_s / prm.beacon_period_s) + 1
    after = [r[3] for r in rounds[1:]] + [sim.medium.counters.delivered.copy()]
    sum_a = sum_a2 = var_a = var_a2 = 0.0
    delivered = pairs = 0
    for (senders, alive, q, before), counts in zip(rounds, after, strict=True):
        got = counts - before  # this round's deliveries per directed link
        assert len(senders) == len(alive)  # every MAP beacons from the first round on
        for i in senders:
            for j in alive:
                if i == j:
                    continue
                a = ref.link(math.hypot(*(q[i] - q[j])), prm)
                pairs += a > 0
                if a == 1.0:
                    assert got[i, j] == 1, f"a_ij = 1 link {i}->{j} lost a beacon"
                elif a == 0.0:
                    assert got[i, j] == 0
                sum_a, var_a = sum_a + a, var_a + a * (1 - a)
                sum_a2, var_a2 = sum_a2 + a * a, var_a2 + a * a * (1 - a * a)
                delivered += int(got[i, j])
    assert delivered == int(sim.medium.counters.delivered.sum())
    assert pairs == int(sim.medium.counters.sent.sum())
    z = (delivered - sum_a) / math.sqrt(var_a)
    assert abs(z) <= Z, f"delivered {delivered}, Σa = {sum_a:.1f} ± {math.sqrt(var_a):.1f}"
    # power: the a_ij² radio's mean lies far outside, and the data reject it
    assert sum_a - sum_a2 > 2 * Z * math.sqrt(var_a)
    assert (delivered - sum_a2) / math.sqrt(var_a2) > Z


# --- the controllers' setpoints and the vehicles that follow them -------------------------


def test_cosim_setpoints_extrapolate_the_telemetry_and_the_vehicles_get_there():
    """Watching the vehicle links of a running co-simulation (pymavlink decodes every
    frame): each SET_POSITION_TARGET_LOCAL_NED a companion sends at t is the README's
    double-integrator state at t + T from the vehicle's LOCAL_POSITION_NED at t, x from
    x and y from y (position q̂ + T p̂ + ½T²u, velocity p̂ + T u, time_boot_ms = t + T,
    u the acceleration feed-forward), and the vehicle's telemetry at t + T reports that
    position within a centimetre: the vehicles fly to the setpoints' x and y."""
    prm = Params(L=6, M=200, duration_s=2.0, init_pos_box_m=(-40.0, 40.0))
    T, T_ms = prm.control_s, round(prm.control_s * 1000)
    telemetry: dict[tuple[int, int], object] = {}  # (sysid, time_boot_ms) -> message
    setpoints: list[tuple[int, object]] = []  # (sent at [ms], message)

    def tap(t_us: int, link: str, batch: FrameBatch, _owner) -> None:
        if link != "vehicle":
            return
        for m in decode(batch):
            if m.get_type() == "LOCAL_POSITION_NED":
                telemetry[m.get_srcSystem(), m.time_boot_ms] = m
            elif m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                setpoints.append((t_us // 1000, m))

    CoSimulation(prm, 5, taps=[tap]).run()
    assert len(setpoints) == prm.L * (round(prm.duration_s / T) + 1)
    checked = 0
    for sent_ms, sp in setpoints:
        assert sp.time_boot_ms == sent_ms + T_ms and sp.type_mask == 0xC00
        now = telemetry[sp.target_system, sent_ms]
        want = (
            now.x + T * now.vx + 0.5 * T * T * sp.afx,
            now.y + T * now.vy + 0.5 * T * T * sp.afy,
        )
        assert (sp.x, sp.y) == pytest.approx(want, abs=1e-4), f"setpoint {sp} from {now}"
        assert (sp.vx, sp.vy) == pytest.approx((now.vx + T * sp.afx, now.vy + T * sp.afy), abs=1e-4)
        later = telemetry.get((sp.target_system, sp.time_boot_ms))
        if later is None:  # the last setpoints aim past the end of the run
            assert sp.time_boot_ms > prm.duration_s * 1000
            continue
        assert (later.x, later.y) == pytest.approx((sp.x, sp.y), abs=0.01)
        checked += 1
    assert checked == len(setpoints) - prm.L


# --- a vehicle flies to the setpoint's x and y -------------------------------------------

TARGETS = np.array([[30.0, -12.0], [-7.5, 22.0]])  # x ≠ y, float32-exact [m]
POS_ONLY = 0x9F8  # velocity, acceleration and yaw rate ignored
CONTROLLER_MASK = 0xC00  # what the MAP controllers send: everything but yaw used


def setpoint_batch(builder: str, sysids: np.ndarray, mask: int) -> FrameBatch:
    """SET_POSITION_TARGET_LOCAL_NED to TARGETS (zero velocity and acceleration) from each
    vehicle's companion, packed by the batched codec or by pymavlink."""
    if builder == "codec":
        fields = {
            "target_system": sysids,
            "target_component": 1,
            "coordinate_frame": mav.MAV_FRAME_LOCAL_NED,
            "type_mask": mask,
            "x": TARGETS[:, 0],
            "y": TARGETS[:, 1],
            "z": -20.0,
        }
        return SETPOINT.pack(fields, sysid=sysids, compid=COMPANION_COMPID)
    frames = []
    for s, (x, y) in zip(sysids.tolist(), TARGETS.tolist(), strict=True):
        link = mav.MAVLink(None, srcSystem=s, srcComponent=COMPANION_COMPID)
        msg = link.set_position_target_local_ned_encode(
            0, s, 1, mav.MAV_FRAME_LOCAL_NED, mask, x, y, -20.0, *[0.0] * 8
        )
        frames.append(msg.pack(link))
    return FrameBatch.from_frames(frames)


@pytest.mark.parametrize("builder", ["codec", "pymavlink"])
@pytest.mark.parametrize(
    ("model", "mask"),
    [("autopilot", CONTROLLER_MASK), ("autopilot", POS_ONLY), ("ideal", POS_ONLY)],
)
def test_vehicle_flies_to_the_setpoints_x_and_y(builder, model, mask):
    """Setpoints reach the vehicles through FleetEndpoint.receive; after 15 s the true
    positions are the targets (x north, y east, not swapped), at rest, and the
    LOCAL_POSITION_NED telemetry decoded by pymavlink says so too."""
    n, dt = len(TARGETS), 0.01
    prm = Params(L=n, vehicle_model=model)
    ep = FleetEndpoint(n, prm.h)
    idx = np.arange(n)
    ep.receive(setpoint_batch(builder, ep.sysids, mask), idx, 0.0)
    assert ep.counters["setpoints_accepted"] == n and ep.counters["setpoints_refused"] == 0
    dyn = make_dynamics(prm, n, [np.random.default_rng(i) for i in range(n)])
    q, p = np.zeros((n, 2)), np.zeros((n, 2))
    for k in range(1, 1501):
        dyn.step(q, p, ep.setpoints, idx, k * dt, dt)
    np.testing.assert_allclose(q, TARGETS, atol=1e-3)
    np.testing.assert_allclose(p, 0.0, atol=1e-3)
    for v, msg in enumerate(decode(ep.telemetry(q, p, idx, 15_000))):
        assert msg.get_type() == "LOCAL_POSITION_NED" and msg.get_srcSystem() == ep.sysids[v]
        assert (msg.x, msg.y) == (np.float32(q[v, 0]), np.float32(q[v, 1]))
        assert msg.x == pytest.approx(TARGETS[v, 0], abs=1e-3), f"vehicle {v}: x = {msg.x}"
        assert msg.y == pytest.approx(TARGETS[v, 1], abs=1e-3), f"vehicle {v}: y = {msg.y}"
        assert msg.z == -prm.h
