"""AUTO.MISSION, the geofence and rally points flown in process: the PX4 layer
(`Px4Fleet`, `Px4Dynamics`) of scenario `single` stepped at ts with the autopilot model,
missions put in its store as the mission protocol would (tests/test_mission_protocol.py
covers the protocol itself; tests/test_serve_missions.py real clients).

Every waypoint is checked from the simulated state at its MISSION_ITEM_REACHED.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

import cosim
from cosim.mavlink.px4modes import MAIN_AUTO, SUB_LOITER, SUB_MISSION, SUB_RTL, mode_name
from cosim.vehicles.dynamics import Setpoints, make_dynamics
from cosim.vehicles.px4 import Px4Dynamics, Px4Fleet
from cosim.vehicles.px4.geo import EARTH_RADIUS_M
from cosim.vehicles.px4.missions import FENCE, MISSION, RALLY, Item

REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
MIS = mav.MAV_FRAME_MISSION


class Flight:
    """One served vehicle on the ground at the origin, stepped at ts."""

    def __init__(self, **overrides) -> None:
        self.prm = cosim.scenario("single", **overrides).params
        self.px4 = Px4Fleet(self.prm, 1, np.array([1]), airborne=False, companions=False)
        self.q, self.p = np.zeros((1, 2)), np.zeros((1, 2))
        self.px4.home_xy[:] = self.q
        self.sp = Setpoints(1)
        rngs = [np.random.default_rng(0)]
        self.dyn = Px4Dynamics(make_dynamics(self.prm, 1, rngs), self.px4)
        self.t_s = 0.0
        self.reached: list[tuple[int, float, np.ndarray, float]] = []  # seq, t, xy, alt
        self.texts: list[str] = []

    def latlon(self, north_m: float, east_m: float) -> tuple[int, int]:
        """degE7 of a point north_m, east_m of home."""
        lat = self.prm.home_lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
        coslat = math.cos(math.radians(self.prm.home_lat_deg))
        lon = self.prm.home_lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * coslat))
        return round(lat * 1e7), round(lon * 1e7)

    def item(self, seq: int, command: int, north_m=0.0, east_m=0.0, alt_m=10.0, *,
             p1=0.0, p2=0.0, frame=REL, mission_type=MISSION) -> Item:  # fmt: skip
        x, y = self.latlon(north_m, east_m) if frame != MIS else (0, 0)
        return Item(seq, frame, command, 0, 1, p1, p2, 0.0, math.nan, x, y, alt_m, mission_type)

    def upload(self, mission_type: int, items: list[Item]) -> None:
        self.px4.missions.replace(0, mission_type, items)

    def command(self, command: int, *params: float) -> int:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        msg = mav.MAVLink_command_long_message(1, 1, command, 0, *p)
        msg._header = mav.MAVLink_header(msg.id, srcSystem=255, srcComponent=190)
        replies = self.px4.handle(0, msg, None, self.t_s, self.q)
        return replies[0].msg.result

    def mode(self) -> str:
        return mode_name(int(self.px4.main[0]), int(self.px4.sub[0]))

    def step(self) -> None:
        self.t_s = round(self.t_s + self.prm.ts, 9)
        self.dyn.step(self.q, self.p, self.sp, np.array([0]), self.t_s, self.prm.ts)
        for _, msg in self.px4.texts():
            if msg.get_type() == "MISSION_ITEM_REACHED":
                alt = -float(self.px4.z_m[0])
                self.reached.append((msg.seq, self.t_s, self.q[0].copy(), alt))
            elif msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)

    def run_until(self, done, limit_s: float) -> None:
        end = self.t_s + limit_s
        while not done() and self.t_s < end:
            self.step()
        assert done(), f"not done by t = {self.t_s:.1f} s: mode {self.mode()}, q {self.q[0]}"


def test_a_mission_flown_item_by_item():
    """Takeoff on the ground, two waypoints (one held, one passed through), a speed change,
    a jump repeated once, a landing: each reached within its acceptance radius, in order,
    then the landing disarms."""
    f = Flight()
    take = mav.MAV_CMD_NAV_TAKEOFF
    wp = mav.MAV_CMD_NAV_WAYPOINT
    f.upload(MISSION, [
        f.item(0, take, alt_m=10.0),
        f.item(1, wp, 40.0, 0.0, 10.0, p1=1.0, p2=2.0),  # hold 1 s, 2 m
        f.item(2, mav.MAV_CMD_DO_CHANGE_SPEED, p2=8.0, frame=MIS),
        f.item(3, wp, 40.0, 40.0, 15.0, p2=3.0),  # pass through
        f.item(4, mav.MAV_CMD_DO_JUMP, p1=1, p2=1, frame=MIS),
        f.item(5, mav.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0),
    ])  # fmt: skip
    assert f.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert f.command(mav.MAV_CMD_DO_SET_MODE, 1, MAIN_AUTO, SUB_MISSION) == 0
    assert f.mode() == "AUTO.MISSION"
    f.run_until(lambda: not f.px4.armed[0], 120.0)
    seqs = [r[0] for r in f.reached]
    assert seqs == [0, 1, 3, 1, 3, 5], seqs
    targets = {1: ((40.0, 0.0), 10.0, 2.0), 3: ((40.0, 40.0), 15.0, 3.0)}
    for seq, _t, xy, alt in f.reached:
        if seq in targets:
            (n, e), want_alt, radius = targets[seq]
            assert math.dist(xy, (n, e)) <= radius + 1e-9, (seq, xy)
            assert abs(alt - want_alt) <= f.px4.param_values[0]["NAV_MC_ALT_RAD"] + 1e-9
    t = {k: t for k, (_s, t, *_r) in enumerate(f.reached)}
    assert t[2] - t[1] > 1.0  # held 1 s at item 1 before flying to item 3
    assert math.dist(f.q[0], (0.0, 0.0)) < 1.0 and f.px4.z_m[0] > -0.01  # down
    assert "Mission finished, loitering" in f.texts


def test_waypoint_hold_time():
    """A waypoint's param1: the vehicle stays there that long after reaching it, then the
    mission goes on (here: it ends)."""
    f = Flight()
    f.upload(MISSION, [f.item(0, mav.MAV_CMD_NAV_WAYPOINT, 10, 0, 5, p1=3.0, p2=1.0)])
    f.command(mav.MAV_CMD_MISSION_START, 0, 0)
    f.run_until(lambda: f.reached, 60.0)
    reached_s, xy = f.reached[0][1], f.reached[0][2]
    f.run_until(lambda: f.px4.progress.finished[0], 10.0)
    assert f.t_s - reached_s == pytest.approx(3.0, abs=0.02)
    assert math.dist(f.q[0], xy) < 1.0


def test_speed_change_sets_the_cruise():
    """DO_CHANGE_SPEED 8 m/s: the leg after it is flown at 8 m/s, the one before at
    MPC_XY_CRUISE (5 m/s)."""
    f = Flight()
    wp = mav.MAV_CMD_NAV_WAYPOINT
    f.upload(MISSION, [
        f.item(0, wp, 0.0, 0.0, 10.0, p2=1.0),
        f.item(1, wp, 100.0, 0.0, 10.0, p2=1.0),
        f.item(2, mav.MAV_CMD_DO_CHANGE_SPEED, p2=8.0, frame=MIS),
        f.item(3, wp, 0.0, 0.0, 10.0, p2=1.0),
    ])  # fmt: skip
    f.command(mav.MAV_CMD_MISSION_START, 0, 0)  # arms and starts, as PX4's commander
    speeds = []
    while not f.px4.progress.finished[0] and f.t_s < 120:
        f.step()
        speeds.append((int(f.px4.progress.current[0]), float(np.hypot(*f.p[0]))))
    assert f.px4.progress.finished[0]
    leg1 = max(v for seq, v in speeds if seq == 1)
    leg2 = max(v for seq, v in speeds if seq == 3)
    assert leg1 == pytest.approx(5.0, abs=0.2) and leg2 == pytest.approx(8.0, abs=0.2)
    assert f.mode() == "AUTO.MISSION"  # complete: it holds, still in mission mode


def test_pause_and_resume_from_the_current_item():
    """Hold in the middle of a leg stops the vehicle; AUTO.MISSION again resumes the same
    item (not the start)."""
    f = Flight()
    wp = mav.MAV_CMD_NAV_WAYPOINT
    f.upload(MISSION, [f.item(0, wp, 0, 0, 10, p2=1.0), f.item(1, wp, 80, 0, 10, p2=1.0)])
    f.command(mav.MAV_CMD_MISSION_START, 0, 0)
    f.run_until(lambda: f.q[0, 0] > 30.0, 60.0)
    assert f.command(mav.MAV_CMD_DO_SET_MODE, 1, MAIN_AUTO, SUB_LOITER) == 0
    for _ in range(500):
        f.step()
    paused_at = f.q[0, 0]
    for _ in range(300):
        f.step()
    assert abs(f.q[0, 0] - paused_at) < 0.2 and int(f.px4.progress.current[0]) == 1
    f.command(mav.MAV_CMD_DO_SET_MODE, 1, MAIN_AUTO, SUB_MISSION)
    f.run_until(lambda: f.px4.progress.finished[0], 60.0)
    assert [r[0] for r in f.reached] == [0, 1]


def test_loiter_unlimited_never_ends_and_set_current_moves_on():
    f = Flight()
    wp = mav.MAV_CMD_NAV_WAYPOINT
    f.upload(MISSION, [
        f.item(0, mav.MAV_CMD_NAV_LOITER_UNLIM, 10, 0, 10),
        f.item(1, wp, 0, 0, 10, p2=1.0),
    ])  # fmt: skip
    f.command(mav.MAV_CMD_MISSION_START, 0, 0)
    f.run_until(lambda: f.reached, 60.0)
    for _ in range(1000):
        f.step()
    assert int(f.px4.progress.current[0]) == 0 and not f.px4.progress.finished[0]
    assert f.command(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 1, 0) == mav.MAV_RESULT_ACCEPTED
    assert f.command(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 7, 0) == mav.MAV_RESULT_FAILED
    assert f.command(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 1, 3) == mav.MAV_RESULT_DENIED
    f.run_until(lambda: f.px4.progress.finished[0], 60.0)


def test_mission_refused_without_one():
    f = Flight()
    assert f.command(mav.MAV_CMD_MISSION_START, 0, 0) == mav.MAV_RESULT_DENIED
    f.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    result = f.command(mav.MAV_CMD_DO_SET_MODE, 1, MAIN_AUTO, SUB_MISSION)
    assert result == mav.MAV_RESULT_TEMPORARILY_REJECTED and f.mode() == "POSCTL"


def test_rtl_item_returns_to_the_nearest_rally_point():
    """A mission ending in NAV_RETURN_TO_LAUNCH switches to AUTO.RTL, which flies to the
    rally point nearer than home and lands there."""
    f = Flight()
    wp = mav.MAV_CMD_NAV_WAYPOINT
    f.upload(
        RALLY,
        [
            f.item(0, mav.MAV_CMD_NAV_RALLY_POINT, 60, 10, 10, mission_type=RALLY),
            f.item(1, mav.MAV_CMD_NAV_RALLY_POINT, -90, 0, 10, mission_type=RALLY),
        ],
    )
    f.upload(MISSION, [f.item(0, wp, 50, 0, 10, p2=1.0),
                       f.item(1, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=MIS)])  # fmt: skip
    f.command(mav.MAV_CMD_MISSION_START, 0, 0)
    f.run_until(lambda: int(f.px4.sub[0]) == SUB_RTL, 60.0)
    f.run_until(lambda: not f.px4.armed[0], 120.0)
    assert math.dist(f.q[0], (60.0, 10.0)) < 1.5, f.q[0]


@pytest.mark.parametrize(
    ("action", "mode"), [(2, "AUTO.LOITER"), (3, "AUTO.RTL"), (5, "AUTO.LAND"), (1, "AUTO.MISSION")]
)
def test_geofence_breach_takes_gf_action(action, mode):
    """A mission that leaves an inclusion polygon: the breach's STATUSTEXT, event and the
    GF_ACTION mode (warn only: the mission flies on)."""
    f = Flight()
    f.px4.param_values[0]["GF_ACTION"] = float(action)
    vertex = mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    corners = [(-30, -30), (30, -30), (30, 30), (-30, 30)]
    f.upload(
        FENCE,
        [
            f.item(k, vertex, n, e, 0, p1=4, frame=mav.MAV_FRAME_GLOBAL_INT, mission_type=FENCE)
            for k, (n, e) in enumerate(corners)
        ],
    )
    f.upload(MISSION, [f.item(0, mav.MAV_CMD_NAV_WAYPOINT, 80, 0, 10, p2=1.0)])
    f.command(mav.MAV_CMD_MISSION_START, 0, 0)
    f.run_until(lambda: any(e["kind"] == "geofence_breach" for e in f.px4.events), 60.0)
    breach = next(e for e in f.px4.events if e["kind"] == "geofence_breach")
    assert breach["by"] == "mission" and 29.0 < f.q[0, 0] < 31.5
    assert any(t.startswith("Geofence breached") for t in f.texts)
    assert f.mode() == mode


def test_exclusion_circle_and_inside_rule():
    from cosim.vehicles.px4.fence import areas, inside

    f = Flight()
    circle_in = f.item(0, mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 0, 0, p1=50,
                       frame=mav.MAV_FRAME_GLOBAL_INT, mission_type=FENCE)  # fmt: skip
    circle_out = f.item(1, mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 20, 0, 0, p1=5,
                        frame=mav.MAV_FRAME_GLOBAL_INT, mission_type=FENCE)  # fmt: skip
    fence = areas(f.px4, [circle_in, circle_out])
    assert inside(fence, np.array([0.0, 0.0]))
    assert not inside(fence, np.array([20.0, 1.0]))  # in the exclusion
    assert not inside(fence, np.array([0.0, 60.0]))  # outside the inclusion
    assert inside([], np.array([1e6, 0.0]))  # no fence: inside


def test_non_finite_items_fly_without_error():
    """NaN and infinite parameters, altitudes and counts (what a hostile client may upload):
    the mission flies to its end and the fence check runs, nothing raises."""
    f = Flight()
    nan, inf = math.nan, math.inf
    wp = mav.MAV_CMD_NAV_WAYPOINT
    f.upload(MISSION, [
        f.item(0, wp, 10, 0, nan, p1=nan, p2=nan),
        f.item(1, mav.MAV_CMD_DO_JUMP, p1=nan, p2=inf, frame=MIS),
        f.item(2, mav.MAV_CMD_DO_CHANGE_SPEED, p2=nan, frame=MIS),
        f.item(3, mav.MAV_CMD_NAV_LOITER_TIME, 0, 10, 5, p1=nan),
        f.item(4, mav.MAV_CMD_NAV_DELAY, p1=-inf, frame=MIS),
    ])  # fmt: skip
    vertex = mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    circle = mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
    gint = mav.MAV_FRAME_GLOBAL_INT
    f.upload(
        FENCE,
        [
            f.item(0, vertex, 0, 0, 0, p1=nan, frame=gint, mission_type=FENCE),
            f.item(1, circle, 0, 0, 0, p1=nan, frame=gint, mission_type=FENCE),
        ],
    )
    f.command(mav.MAV_CMD_MISSION_START, 0, 0)
    f.run_until(lambda: f.px4.progress.finished[0], 60.0)
    assert [r[0] for r in f.reached] == [0, 3, 4]
    assert not any(e["kind"] == "geofence_breach" for e in f.px4.events)


def test_breach_by_the_swarm_law_is_an_event_and_takes_the_map():
    """A swarm MAP flown by its controller (OFFBOARD, airborne) that is outside its fence:
    the breach names the controller, and hold takes the MAP from it (blocked)."""
    f = Flight()
    prm = cosim.scenario("paper", L=2).params
    px4 = Px4Fleet(prm, 2, np.array([1, 2]), airborne=True, companions=True)
    q = np.array([[0.0, 0.0], [100.0, 0.0]])
    circle = f.item(0, mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 0, 0, p1=50,
                    frame=mav.MAV_FRAME_GLOBAL_INT, mission_type=FENCE)  # fmt: skip
    for i in (0, 1):
        px4.missions.replace(i, FENCE, [circle])
    assert not px4.blocked().any()
    px4.step(Setpoints(2), q, np.zeros((2, 2)), 0.01, 0.01)
    breaches = [e for e in px4.events if e["kind"] == "geofence_breach"]
    assert [(e["maps"], e["by"], e["action"]) for e in breaches] == [([1], "controller", "hold")]
    assert px4.blocked().tolist() == [False, True]
    assert mode_name(int(px4.main[1]), int(px4.sub[1])) == "AUTO.LOITER"
