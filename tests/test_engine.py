"""The co-simulation engine: what goes on the wire (checked by pymavlink's own parser), the
controllers' knowledge and timeouts, failures, phase order, and equivalence with the
synchronous kernel in ideal mode."""

from __future__ import annotations

import csv
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest
import simpy
from pymavlink.dialects.v20 import common as mav

from cosim import scenarios
from cosim.app.cli import main as cli_main
from cosim.core.params import Params
from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.messages import DEBUG_ARRAY
from cosim.sim.controller import NEVER_US, ControllerBank, beacon_fields, centers_fields
from cosim.sim.engine import CoSimulation, Phase, wake
from cosim.sim.kernel import Kernel

US = 1_000_000
SETPOINT_ID = mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
LOCAL_POSITION_ID = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
HEARTBEAT_ID = mav.MAVLINK_MSG_ID_HEARTBEAT
DEBUG_ARRAY_ID = mav.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY


def parse_all(batch: FrameBatch) -> list:
    """Every frame of a batch, decoded by a fresh pymavlink parser (one message per frame)."""
    parser = mav.MAVLink(None)
    out = []
    for frame in batch.frames():
        msgs = parser.parse_buffer(frame)
        assert msgs is not None and len(msgs) == 1, frame
        out.append(msgs[0])
    return out


def header(batch: FrameBatch) -> tuple[np.ndarray, np.ndarray]:
    """(sysid, msgid) of every frame, read from the MAVLink 2 header bytes."""
    starts = batch.offsets[:-1]
    b = batch.buf
    msgid = (
        b[starts + 7].astype(np.int64)
        | (b[starts + 8].astype(np.int64) << 8)
        | (b[starts + 9].astype(np.int64) << 16)
    )
    return b[starts + 5].astype(np.int64), msgid


def load(name: str, *overrides: str) -> Params:
    return scenarios.load(name, list(overrides)).params


def small(name: str = "paper", *overrides: str) -> Params:
    return load(name, "M=300", "L=12", *overrides)


def f32(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float32)


# --- phase order ------------------------------------------------------------------------


def test_phase_enum_order():
    assert [p.name for p in sorted(Phase)] == [
        "MSD_MOVE",
        "VEHICLE_STEP",
        "FAIL",
        "TELEMETRY",
        "RADIO_TX",
        "RADIO_RX",
        "GROUND_TX",
        "GROUND_RX",
        "CONTROL",
        "SAMPLE",
    ]
    assert Phase.VEHICLE_STEP < Phase.TELEMETRY < Phase.RADIO_TX < Phase.RADIO_RX
    assert Phase.RADIO_RX < Phase.CONTROL and Phase.GROUND_RX < Phase.CONTROL


def test_wake_orders_same_instant_events_by_phase_then_insertion():
    env = simpy.Environment()
    seen = []
    plan = [
        (5, Phase.CONTROL, "c"),
        (5, Phase.TELEMETRY, "t1"),
        (3, Phase.SAMPLE, "s"),
        (5, Phase.VEHICLE_STEP, "v"),
        (5, Phase.RADIO_RX, "rx"),
        (5, Phase.TELEMETRY, "t2"),
        (7, Phase.MSD_MOVE, "m"),
    ]
    for delay, phase, tag in plan:
        wake(env, delay, phase).callbacks.append(lambda _e, tag=tag: seen.append((env.now, tag)))
    env.run()
    assert seen == [(3, "s"), (5, "v"), (5, "t1"), (5, "t2"), (5, "rx"), (5, "c"), (7, "m")]


def test_one_tick_runs_step_then_telemetry_then_radio_then_control():
    """Within each tick: vehicle step → telemetry frames → beacons sent and received →
    centres → control → setpoint frames, as observed from outside."""
    prm = small("paper-ideal", "duration_s=0.1")
    log: list[tuple[int, str]] = []

    def tap(t_us, link, batch, _owner):
        for _, msgid in zip(*header(batch), strict=True):
            log.append(
                (
                    t_us,
                    {
                        "vehicle": {
                            LOCAL_POSITION_ID: "telemetry",
                            SETPOINT_ID: "setpoint",
                            HEARTBEAT_ID: "heartbeat",
                        },
                        "radio": {DEBUG_ARRAY_ID: "beacon"},
                        "ground": {DEBUG_ARRAY_ID: "centres"},
                    }[link][int(msgid)],
                )
            )

    sim = CoSimulation(prm, 3, taps=[tap])
    wrap(sim.dynamics, "step", lambda *a: log.append((sim.env.now, "step")))
    wrap(sim.controllers, "on_beacons", lambda *a: log.append((sim.env.now, "beacon rx")))
    wrap(sim.controllers, "control", lambda *a: log.append((sim.env.now, "control")))
    sim.run()
    ticks = sorted({t for t, _ in log})
    assert ticks == [k * 10_000 for k in range(11)]
    expected = ["step", "telemetry", "beacon", "beacon rx", "centres", "control", "setpoint"]
    for t in ticks:
        kinds = [k for tt, k in log if tt == t and k != "heartbeat"]
        first = list(dict.fromkeys(kinds))  # order of first appearance
        assert first == (expected if t > 0 else expected[1:]), t
        last_tel = max(i for i, k in enumerate(kinds) if k == "telemetry")
        first_sp = min(i for i, k in enumerate(kinds) if k == "setpoint")
        assert last_tel < first_sp


def wrap(obj, name: str, before) -> None:
    """Record a call to obj.name (instance attribute), then do it."""
    inner = getattr(obj, name)

    def call(*args, **kw):
        before(*args)
        return inner(*args, **kw)

    setattr(obj, name, call)


@pytest.mark.parametrize("duration", [0.05, 0.25])
def test_run_reaches_duration_when_not_a_multiple_of_the_sample_period(duration):
    prm = small("paper-ideal", f"duration_s={duration}")
    sim = CoSimulation(prm, 0)
    res = sim.run()
    ker = Kernel(prm, 0).run()
    assert sim.env.now == round(duration * US)
    assert [s.t_s for s in res.samples] == [s.t_s for s in ker.samples]
    assert np.abs(res.world.q - ker.world.q).max() <= 1e-6


# --- setpoints on the wire carry the controller's u ----------------------------------------


def record_control(sim: CoSimulation) -> dict[int, dict]:
    """Wrap the controller bank: what control() computed each tick, with its inputs."""
    bank, calls = sim.controllers, {}
    inner = bank.control

    def control(ids, t_us):
        u = inner(ids, t_us)
        calls[t_us] = {
            "ids": ids.copy(),
            "u": u.copy(),
            "q": bank.own_q[ids].copy(),
            "p": bank.own_p[ids].copy(),
            "n_users": bank.own_users.copy(),
            "centers": bank.centers[ids].copy(),
        }
        return u

    bank.control = control
    return calls


@pytest.mark.parametrize("control_period", [None, 0.05], ids=["T=ts", "T=50ms"])
def test_setpoint_frames_carry_the_controllers_u(control_period):
    over = [] if control_period is None else [f"control_period_s={control_period}"]
    prm = small("paper", "duration_s=0.6", *over)
    T = prm.control_s
    frames: dict[int, list] = defaultdict(list)
    telemetry: dict[int, dict[int, object]] = defaultdict(dict)

    def tap(t_us, link, batch, _owner):
        if link != "vehicle":
            return
        for m in parse_all(batch):
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                frames[t_us].append(m)
            elif m.get_type() == "LOCAL_POSITION_NED":
                telemetry[t_us][m.get_srcSystem()] = m

    sim = CoSimulation(prm, 11, taps=[tap])
    calls = record_control(sim)
    sim.run()
    assert len(calls) == round(prm.duration_s / T) + 1
    assert set(frames) == set(calls)
    n_checked = 0
    for t_us, c in calls.items():
        msgs = {m.target_system: m for m in frames[t_us]}
        assert sorted(msgs) == (c["ids"] + 1).tolist()
        tel = telemetry[t_us]  # telemetry of the same instant (100 Hz, every tick)
        for k, i in enumerate(c["ids"]):
            m = msgs[i + 1]
            q, p, u = c["q"][k], c["p"][k], c["u"][k]
            # the controller's own state is its vehicle's telemetry of this instant
            assert (q.real, q.imag) == (tel[i + 1].x, tel[i + 1].y)
            assert (p.real, p.imag) == (tel[i + 1].vx, tel[i + 1].vy)
            assert m.get_srcSystem() == i + 1 and m.get_srcComponent() == 191
            assert m.target_component == 1 and m.coordinate_frame == mav.MAV_FRAME_LOCAL_NED
            assert m.type_mask == 1024 | 2048  # yaw, yaw rate ignored; the rest used
            assert (m.afx, m.afy, m.afz) == (f32(u.real), f32(u.imag), 0.0)
            pos = q + T * p + 0.5 * T * T * u
            vel = p + T * u
            np.testing.assert_array_max_ulp(
                f32([m.x, m.y, m.vx, m.vy]), f32([pos.real, pos.imag, vel.real, vel.imag]), 1
            )
            assert m.z == -prm.h and m.vz == 0.0
            assert m.time_boot_ms == t_us // 1000 + round(T * 1000)
            n_checked += 1
    assert n_checked > 10 * prm.L
    # and the vehicles accepted every one of them
    assert sim.endpoint.counters["setpoints_refused"] == 0
    assert sim.endpoint.counters["setpoints_accepted"] == n_checked


def test_controller_u_in_ideal_mode_is_the_spec_law(ref):
    """paper-ideal: every MAP knows every MAP's telemetry state of this tick; u equals the
    method.md §5 law (conftest's loop oracle) evaluated on that knowledge."""
    prm = load("paper-ideal", "duration_s=0.3", "M=500", "L=30")
    sim = CoSimulation(prm, 4)
    calls = record_control(sim)
    sim.run()
    for t_us in (0, 150_000, 300_000):
        c = calls[t_us]
        assert len(c["ids"]) == prm.L
        q = np.stack([c["q"].real, c["q"].imag], axis=1)
        p = np.stack([c["p"].real, c["p"].imag], axis=1)
        centers = np.stack([c["centers"][0].real, c["centers"][0].imag], axis=1)
        expected = ref.control(q, p, c["n_users"], centers, prm)
        np.testing.assert_allclose(c["u"].real, expected[:, 0], atol=1e-9)
        np.testing.assert_allclose(c["u"].imag, expected[:, 1], atol=1e-9)


# --- DEBUG_FLOAT_ARRAY layouts and the controller's inputs -----------------------------------


def test_beacon_and_centres_layout_read_by_pymavlink():
    ids = np.array([0, 7])
    q, p, nu = np.array([1.5 - 2j, -30 + 4.25j]), np.array([0.5 + 1j, -1 - 0.25j]), [3, 81]
    batch = DEBUG_ARRAY.pack(beacon_fields(ids, q, p, np.array(nu), 777), sysid=ids + 1, compid=191)
    for m, i, qq, pp, n in zip(parse_all(batch), ids, q, p, nu, strict=True):
        assert m.name == "BEACON" and m.array_id == i and m.time_usec == 777
        assert m.get_srcSystem() == i + 1
        assert list(m.data[:5]) == [qq.real, qq.imag, pp.real, pp.imag, n]
        assert not any(m.data[5:])
    centres = np.array([[1.0, 2.0], [-3.5, 4.0], [5.0, -6.25]])
    (m,) = parse_all(DEBUG_ARRAY.pack(centers_fields(centres, 5), sysid=255, compid=190))
    assert m.name == "CENTERS" and m.array_id == 3
    assert list(m.data[:6]) == centres.ravel().tolist() and not any(m.data[6:])


def _debug_array(sysid: int, name: bytes, array_id: int, data) -> bytes:
    link = mav.MAVLink(None, srcSystem=sysid, srcComponent=191)
    data = list(data) + [0.0] * (58 - len(data))
    return link.debug_float_array_encode(0, name, array_id, data).pack(link)


def test_controller_reads_pymavlink_beacons_and_centres():
    bank = ControllerBank(Params(L=4, k=2), 4)
    frames = [
        _debug_array(2, b"BEACON", 1, [10.0, -5.0, 0.5, 0.25, 12.0]),
        _debug_array(4, b"BEACON", 3, [-1.0, 2.0, 3.0, -4.0, 90.0]),
        _debug_array(4, b"OTHER", 2, [99.0, 99.0]),
    ]  # not a beacon: ignored
    parsed = DEBUG_ARRAY.parse(FrameBatch.from_frames(frames))
    frame, receiver = np.array([0, 1, 1, 2, 2]), np.array([0, 0, 2, 0, 2])
    bank.on_beacons(parsed, frame, receiver, 4242)
    kq, kp, knu, heard_us = bank.knowledge_tables()
    assert kq[0, 1] == 10 - 5j and kp[0, 1] == 0.5 + 0.25j and knu[0, 1] == 12
    assert kq[0, 3] == -1 + 2j and kq[2, 3] == -1 + 2j and knu[2, 3] == 90
    assert heard_us[0, 1] == heard_us[0, 3] == heard_us[2, 3] == 4242
    assert heard_us[2, 1] == NEVER_US  # not delivered to MAP 2
    assert (heard_us[:, 2] == NEVER_US).all()
    assert bank.known.count.tolist() == [2, 0, 1, 0]
    assert bank.rejected["radio"]["bad_content"] == 2  # the OTHER frame's two copies
    bank.on_centers(
        DEBUG_ARRAY.parse(
            FrameBatch.from_frames([_debug_array(255, b"CENTERS", 2, [1.0, 2.0, -3.0, 4.5])])
        ),
        np.array([1, 3]),
    )
    assert bank.has_centers.tolist() == [False, True, False, True]
    assert bank.centers[1].tolist() == [1 + 2j, -3 + 4.5j]


# --- neighbour timeout ------------------------------------------------------------------


def _bank(timeout_s: float = 0.5) -> tuple[ControllerBank, Params]:
    prm = Params(L=3, k=1, neighbor_timeout_s=timeout_s)
    bank = ControllerBank(prm, 3)
    bank.own_q[:] = [0 + 0j, 10 + 0j, 4 - 15j]
    bank.own_p[:] = [0.5 + 0j, -1 + 0.5j, 0.2 + 0.2j]
    bank.own_users[:] = [40, 100, 85]
    bank.has_telemetry[:] = True
    bank.centers[:, 0] = 50 + 20j
    bank.has_centers[:] = True
    return bank, prm


def _tell(bank: ControllerBank, i: int, j: int, t_us: int) -> None:
    """MAP i heard MAP j's true state at t_us."""
    t = bank.knowledge_tables()
    t.kq[i, j], t.kp[i, j] = bank.own_q[j], bank.own_p[j]
    t.knu[i, j] = bank.own_users[j]
    t.heard_us[i, j] = t_us
    bank.load_knowledge(*t)


def _expected(ref, bank: ControllerBank, prm: Params, i: int, known: list[int]) -> np.ndarray:
    """u_i by the SPEC oracle over MAP i and the neighbours it may use."""
    members = [i, *known]
    q = np.array([[bank.own_q[m].real, bank.own_q[m].imag] for m in members])
    p = np.array([[bank.own_p[m].real, bank.own_p[m].imag] for m in members])
    return ref.control(q, p, bank.own_users[members], np.array([[50.0, 20.0]]), prm)[0]


NOW = 20 * US


@pytest.mark.parametrize(
    ("age_s", "used"),
    [(0.0, True), (0.1, True), (0.5, True), (0.500001, False), (0.6, False), (5.0, False)],
)
def test_neighbour_older_than_timeout_is_not_used(ref, age_s, used):
    bank, prm = _bank(0.5)
    _tell(bank, 0, 1, NOW - round(age_s * US))
    u = bank.control(np.array([0]), NOW)[0]
    nav_only = _expected(ref, bank, prm, 0, [])
    with_neighbour = _expected(ref, bank, prm, 0, [1])
    assert np.linalg.norm(with_neighbour - nav_only) > 1.0  # the neighbour matters (10 m < d)
    want = with_neighbour if used else nav_only
    np.testing.assert_allclose([u.real, u.imag], want, atol=1e-12)


def test_knowledge_is_per_map():
    """MAP 0 knows MAP 1 (fresh) and MAP 2 (stale); MAP 1 knows nobody; MAP 2 knows MAP 0.
    The own column never counts."""
    bank, prm = _bank(0.5)
    _tell(bank, 0, 1, NOW - 10_000)
    _tell(bank, 0, 2, NOW - 900_000)
    _tell(bank, 2, 0, NOW)
    t = bank.knowledge_tables()
    t.kq[1, 1], t.heard_us[1, 1] = 10.5 + 0j, NOW  # a bogus own entry
    bank.load_knowledge(*t)
    u = bank.control(np.array([0, 1, 2]), NOW)
    alone = ControllerBank(prm, 3)
    for name in ("own_q", "own_p", "own_users", "has_telemetry", "centers", "has_centers"):
        setattr(alone, name, getattr(bank, name).copy())
    u_alone = alone.control(np.array([0, 1, 2]), NOW)  # nobody knows anybody
    assert u[1] == u_alone[1]
    assert abs(u[0] - u_alone[0]) > 1.0
    only_1 = ControllerBank(prm, 3)
    for name in ("own_q", "own_p", "own_users", "has_telemetry", "centers", "has_centers"):
        setattr(only_1, name, getattr(bank, name).copy())
    _tell(only_1, 0, 1, NOW)
    assert u[0] == pytest.approx(only_1.control(np.array([0]), NOW)[0], abs=1e-12)
    # MAP 2 is 16 m from MAP 0: within r, so the fresh entry counts
    assert abs(u[2] - u_alone[2]) > 1e-3
    # a subset of ids gives the same rows
    np.testing.assert_array_equal(bank.control(np.array([2, 0]), NOW), u[[2, 0]])


# --- heartbeats -------------------------------------------------------------------------


def test_heartbeats_at_1_hz_of_simulated_time():
    prm = small("paper", "duration_s=3.5")
    beats: dict[int, list[int]] = defaultdict(list)
    companion: dict[int, list[int]] = defaultdict(list)
    telemetry = Counter()

    def tap(t_us, link, batch, _owner):
        if link != "vehicle":
            return
        sysid, msgid = header(batch)
        if (msgid == HEARTBEAT_ID).any():
            for m in parse_all(batch.select(np.flatnonzero(msgid == HEARTBEAT_ID))):
                assert m.get_type() == "HEARTBEAT"
                if m.get_srcComponent() == 1:
                    assert m.type == mav.MAV_TYPE_QUADROTOR
                    beats[m.get_srcSystem()].append(t_us)
                else:  # the MAP's companion computer answers on the same link
                    assert m.get_srcComponent() == mav.MAV_COMP_ID_ONBOARD_COMPUTER
                    assert m.type == mav.MAV_TYPE_ONBOARD_CONTROLLER
                    companion[m.get_srcSystem()].append(t_us)
        telemetry.update(sysid[msgid == LOCAL_POSITION_ID].tolist())

    res = CoSimulation(prm, 0, taps=[tap]).run()
    assert sorted(beats) == list(range(1, prm.L + 1))
    for times in [*beats.values(), *companion.values()]:
        assert times == [0, 1 * US, 2 * US, 3 * US]
    assert sorted(companion) == sorted(beats)
    assert telemetry == dict.fromkeys(range(1, prm.L + 1), 351)  # 100 Hz, t = 0 … 3.5 s
    assert res.stats["heartbeats_received"] == 4 * prm.L


# --- failures ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def failure_run():
    prm = load("paper", "duration_s=2.0", "failures=[{t_s=1.0, fraction=0.2}]")
    by_time: list[tuple[int, str, np.ndarray, np.ndarray, FrameBatch]] = []

    def tap(t_us, link, batch, _owner):
        sysid, msgid = header(batch)
        by_time.append((t_us, link, sysid, msgid, batch))

    snaps = []
    sim = CoSimulation(prm, 5, taps=[tap])

    def hook(snap):
        bank = sim.controllers
        snaps.append(
            {
                "t_us": sim.env.now,
                "q": snap.world.q.copy(),
                "age_us": sim.env.now - bank.knowledge_tables().heard_us,
            }
        )

    res = sim.run(on_sample=hook)
    (event,) = [e for e in res.events if e["kind"] == "failure"]
    return prm, sim, res, np.array(event["maps"]), by_time, snaps


def test_failed_maps_go_silent(failure_run):
    prm, sim, _res, victims, by_time, _ = failure_run
    assert len(victims) == round(0.2 * prm.L)
    victim_sysids = set((victims + 1).tolist())
    t_fail = 1 * US
    before = Counter()
    for t_us, link, sysid, msgid, batch in by_time:
        hits = np.isin(sysid, list(victim_sysids))
        if t_us < t_fail:
            before.update((link, int(m)) for m in msgid[hits])
            continue
        assert not hits.any(), (t_us, link, sysid[hits])
        if link == "vehicle" and (msgid == SETPOINT_ID).any():
            for m in parse_all(batch.select(np.flatnonzero(msgid == SETPOINT_ID))):
                assert m.target_system not in victim_sysids
    # before the failure they did send all four kinds
    for kind in [
        ("vehicle", LOCAL_POSITION_ID),
        ("vehicle", HEARTBEAT_ID),
        ("vehicle", SETPOINT_ID),
        ("radio", DEBUG_ARRAY_ID),
    ]:
        assert before[kind] > 0, kind
    assert not sim.world.alive[victims].any()


def test_failed_maps_stop_flying(failure_run):
    _, _, _, victims, _, snaps = failure_run
    after = [s for s in snaps if s["t_us"] >= US]
    assert len(after) >= 10
    for s in after:
        np.testing.assert_array_equal(s["q"][victims], after[0]["q"][victims])
    alive = np.setdiff1d(np.arange(len(after[0]["q"])), victims)
    assert np.abs(after[-1]["q"][alive] - after[0]["q"][alive]).max() > 0.1


def test_neighbours_drop_a_failed_map_after_the_timeout(failure_run):
    prm, sim, _, victims, _, snaps = failure_run
    timeout = round(prm.neighbor_timeout_s * US)
    alive = np.flatnonzero(sim.world.alive)
    still_fresh = []
    for s in snaps:
        if s["t_us"] < US:
            continue
        fresh = s["age_us"][np.ix_(alive, victims)] <= timeout
        still_fresh.append((s["t_us"], int(fresh.sum())))
        if s["t_us"] >= US + timeout + 100_000:  # last beacon at ≤ 0.9 s + delay
            assert fresh.sum() == 0, s["t_us"]
    assert dict(still_fresh)[US + 200_000] > 0  # heard before the failure, still in use
    # at the end: moving the victims' last known state onto every MAP changes no u
    bank, now = sim.controllers, sim.env.now
    ids = bank.ready(alive)
    u = bank.control(ids, now)
    t = bank.knowledge_tables()
    t.kq[:, victims] = bank.own_q[:, None] + 1.0  # 1 m away: a huge force, if used
    t.knu[:, victims] = 1000.0
    bank.load_knowledge(*t)
    np.testing.assert_array_equal(bank.control(ids, now), u)
    t.heard_us[:, victims] = now  # sanity: the same knowledge, fresh, would matter
    bank.load_knowledge(*t)
    assert np.abs(bank.control(ids, now) - u).max() > 1.0


# --- ideal mode equals the kernel -------------------------------------------------------


def _trajectory(mode_cls, prm: Params, seed: int):
    out = []

    def hook(snap):
        idx = snap.alive_idx
        out.append((snap.t_s, idx.copy(), snap.world.q[idx].copy(), snap.world.p[idx].copy()))

    res = mode_cls(prm, seed).run(on_sample=hook)
    return out, res


@pytest.mark.parametrize(
    "overrides",
    [
        ["duration_s=3"],
        ["duration_s=2", "failures=[{t_s=1.0, fraction=0.2}]"],
        ["duration_s=2", "failures=[{t_s=1.0, fraction=0.2, kind='targeted'}]"],
    ],
    ids=["no failure", "random failure", "targeted failure"],
)
def test_ideal_cosimulation_equals_kernel(overrides):
    prm = load("paper-ideal", *overrides)
    seed = 7
    cos, res_c = _trajectory(CoSimulation, prm, seed)
    ker, res_k = _trajectory(Kernel, prm, seed)
    assert len(cos) == len(ker) == round(prm.duration_s / prm.sample_period_s) + 1
    for (tc, ic, qc, pc), (tk, ik, qk, pk) in zip(cos, ker, strict=True):
        assert tc == pytest.approx(tk, abs=1e-12)
        np.testing.assert_array_equal(ic, ik)
        assert np.abs(qc - qk).max() <= 1e-6, tc
        assert np.abs(pc - pk).max() <= 1e-6, tc
    fail_c = [e["maps"] for e in res_c.events if e["kind"] == "failure"]
    fail_k = [e["maps"] for e in res_k.events if e["kind"] == "failure"]
    assert fail_c == fail_k and len(fail_c) == len(prm.failures)
    assert np.abs(cos[-1][2] - cos[0][2][: len(cos[-1][2])]).max() > 1.0  # they did fly
    assert res_c.stats["vehicle"].get("setpoints_refused", 0) == 0


def _read_csv(path: Path) -> dict[str, list[str]]:
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: [r[k] for r in rows] for k in rows[0]}


def test_cli_cosim_and_kernel_write_the_same_core_metrics(tmp_path):
    core = ("t_s", "coverage", "info_penetration", "fiedler", "alive_maps")
    tables = {}
    for mode in ("cosim", "kernel"):
        out = tmp_path / mode
        rc = cli_main(
            [
                "run",
                "paper-ideal",
                "--mode",
                mode,
                "--set",
                "duration_s=2",
                "--out",
                str(out),
                "--quiet",
                "--no-figures",
            ]
        )
        assert rc == 0
        tables[mode] = _read_csv(out / "metrics.csv")
    c, k = tables["cosim"], tables["kernel"]
    assert len(c["t_s"]) == len(k["t_s"]) == 21
    for col in core:
        np.testing.assert_allclose(
            np.array(c[col], float), np.array(k[col], float), atol=1e-9, rtol=0, err_msg=col
        )
    assert "pdr" in c and "pdr" not in k


# --- determinism of the MSD population ----------------------------------------------------


def test_adding_a_map_does_not_change_the_msds_draws():
    def msd_track(L):
        prm = load("paper", "duration_s=0.5", f"L={L}")
        ys = []
        CoSimulation(prm, 2).run(on_sample=lambda s: ys.append(s.world.y.copy()))
        return ys

    a, b = msd_track(80), msd_track(81)
    assert len(a) == len(b) == 6
    for ya, yb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ya, yb)
    assert not np.array_equal(a[0], a[-1])  # they do move


def test_adding_a_map_keeps_the_other_maps_initial_state():
    from cosim.sim.world import initial_world

    w80, w81 = initial_world(Params(L=80), 0), initial_world(Params(L=81), 0)
    np.testing.assert_array_equal(w80.q, w81.q[:80])
    np.testing.assert_array_equal(w80.p, w81.p[:80])


# --- radio counters in the run's columns ----------------------------------------------------


def test_radio_columns_add_up_to_the_link_counters():
    prm = small("paper", "duration_s=1.0", "bit_error_rate=1e-4")
    extras = []
    sim = CoSimulation(prm, 6)
    res = sim.run(on_sample=lambda s: extras.append(dict(s.extra)))
    radio = res.stats["radio"]
    assert radio["corrupted"] > 0
    assert sum(e["frames_corrupted"] for e in extras) == radio["corrupted"]
    delivered = sum(e["beacons_delivered_per_s"] * prm.sample_period_s for e in extras)
    assert delivered == pytest.approx(radio["delivered"], rel=1e-9)
    assert radio["sent"] == radio["delivered"] + radio["dropped"] + radio["corrupted"]
    assert res.stats["radio_pdr"] == pytest.approx(radio["delivered"] / radio["sent"])
