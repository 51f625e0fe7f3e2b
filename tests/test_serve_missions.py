"""Missions, geofences and rally points flown on `cosim serve` by real clients on loopback:
MAVSDK 4 (Mission, MissionRaw with a QGroundControl .plan, Geofence, Param), MAVProxy
(`wp load` of a QGC WPL 110 file, `wp list`) and a swarm MAP flown by its mission.

Each waypoint is checked from telemetry: a second client (pymavlink, speaking first to
the vehicle port) records LOCAL_POSITION_NED and MISSION_ITEM_REACHED; the position last
streamed before a reached item is the vehicle's at that tick. The servers, ports and
MAVSDK helpers are tests/test_serve_clients.py's.
"""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
import threading
import time

import pytest
from test_serve_clients import (
    MAVPROXY,
    ROOT,
    SPEED,
    SWARM,
    Serve,
    _health_ok,
    _Lines,
    _mavsdk,
    _mavsdk_log,
    mavsdk_drone,
    start_mavproxy,
    wait_for,
)

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from cosim.vehicles.px4.geo import EARTH_RADIUS_M

HOME = (47.397742, 8.545594)  # the scenarios' home_lat_deg, home_lon_deg
PLAN = ROOT / "examples" / "square.plan"
EXAMPLE = ROOT / "examples" / "mavsdk_mission.py"
FORMED_MS = 20_000  # SWARM's 8 MAPs are one component by then (measured: from ~13 s)


@pytest.fixture
def server(tmp_path):
    """server(scenario, *sets, n=vehicles, speed=...) → a running Serve, killed at teardown
    (tests/test_serve_clients.py's `serve`)."""
    servers: list[Serve] = []

    def start(scenario: str, *sets: str, n: int, speed: float = SPEED) -> Serve:
        servers.append(Serve(tmp_path / f"serve{len(servers)}", scenario, sets, n, speed))
        return servers[-1]

    yield start
    for srv in servers:
        srv.kill()


def north_east(lat: float, lon: float) -> tuple[float, float]:
    """Local north, east [m] of a latitude, longitude (the vehicles' flat earth at home)."""
    north = math.radians(lat - HOME[0]) * EARTH_RADIUS_M
    east = math.radians(lon - HOME[1]) * EARTH_RADIUS_M * math.cos(math.radians(HOME[0]))
    return north, east


def offset(north_m: float, east_m: float) -> tuple[float, float]:
    """Latitude, longitude of a point north_m, east_m of home."""
    lat = HOME[0] + math.degrees(north_m / EARTH_RADIUS_M)
    lon = HOME[1] + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(HOME[0]))))
    return lat, lon


class Watch(threading.Thread):
    """A pymavlink client on a vehicle port recording, per MISSION_ITEM_REACHED, the
    position (north, east, down) last streamed before it, and every STATUSTEXT."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=201)
        self.reached: list[tuple[int, tuple[float, float, float]]] = []
        self.texts: list[str] = []
        self.modes: list[int] = []
        self.pos = (math.nan, math.nan, math.nan)
        self._halt = threading.Event()
        self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # speak first: the vehicle learns us

    def run(self) -> None:
        last_beat = 0.0
        while not self._halt.is_set():
            if time.monotonic() - last_beat > 0.5:
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
                last_beat = time.monotonic()
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            kind = m.get_type()
            if kind == "LOCAL_POSITION_NED":
                self.pos = (m.x, m.y, m.z)
            elif kind == "MISSION_ITEM_REACHED":
                self.reached.append((m.seq, self.pos))
            elif kind == "STATUSTEXT":
                self.texts.append(m.text)
            elif kind == "HEARTBEAT" and (not self.modes or self.modes[-1] != m.custom_mode):
                self.modes.append(m.custom_mode)

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=5)
        self.conn.close()


def test_mavsdk_mission_upload_download_fly_pause_resume_clear(server):
    """MAVSDK's Mission on `single`: upload 4 waypoints, download them back, arm and start
    (it takes off first), pause (hold: it stops) and resume the same item, every waypoint
    reached within its acceptance radius, is_mission_finished, then clear."""
    _mavsdk()
    from mavsdk.plugins import action, mission, telemetry

    srv = server("single", n=1)
    watch = Watch(srv.vehicle_port(0))
    watch.start()
    log = _mavsdk_log
    legs = [(30.0, 0.0, 10.0, 2.0), (30.0, 30.0, 14.0, 3.0), (0.0, 30.0, 10.0, 2.0),
            (0.0, 0.0, 10.0, 1.5)]  # north, east, altitude, acceptance radius  # fmt: skip
    items = [mission.MissionItem(*offset(n, e), alt, 8.0, False, acceptance_radius_m=radius)
             for n, e, alt, radius in legs]  # fmt: skip
    try:
        with mavsdk_drone(f"udpin://127.0.0.1:{srv.push_port(0)}", sysid=1) as drone:
            tel, msn = telemetry.Telemetry(drone), mission.Mission(drone)
            wait_for(lambda: _health_ok(tel), 10, "health", log)
            assert msn.upload_mission(mission.MissionPlan(items)) == mission.MissionResult.SUCCESS
            back = msn.download_mission().mission_items
            assert [(round(b.latitude_deg, 7), round(b.longitude_deg, 7)) for b in back] == [
                (round(a.latitude_deg, 7), round(a.longitude_deg, 7)) for a in items
            ]
            assert [b.relative_altitude_m for b in back] == [a.relative_altitude_m for a in items]

            assert action.Action(drone).arm() == action.ActionResult.SUCCESS
            assert msn.start_mission() == mission.MissionResult.SUCCESS
            wait_for(lambda: tel.flight_mode() == telemetry.FlightMode.MISSION, 5, "MISSION", log)
            wait_for(lambda: msn.mission_progress().current >= 2, 30, "item 2 current", log)
            assert msn.pause_mission() == mission.MissionResult.SUCCESS
            wait_for(lambda: tel.flight_mode() == telemetry.FlightMode.HOLD, 5, "HOLD", log)
            time.sleep(1.0)  # 4 simulated seconds: stopped
            v = tel.velocity_ned()
            assert math.hypot(v.north_m_s, v.east_m_s) < 0.3 and msn.mission_progress().current == 2
            assert not msn.is_mission_finished()
            assert msn.start_mission() == mission.MissionResult.SUCCESS  # resume
            wait_for(msn.is_mission_finished, 40, "is_mission_finished", log)
            assert msn.mission_progress().current == len(items)

            assert msn.clear_mission() == mission.MissionResult.SUCCESS
            assert msn.download_mission().mission_items == []
    finally:
        watch.stop()
    reached = [seq for seq, _ in watch.reached]
    nav = [k for k in range(2 * len(items)) if k % 2 == 0]  # MAVSDK: waypoint, then its speed
    assert reached == nav, reached
    for (seq, (n, e, _d)), (tn, te, _alt, radius) in zip(watch.reached, legs, strict=True):
        assert math.hypot(n - tn, e - te) <= radius + 0.1, (seq, n, e, tn, te)
    assert "Mission finished, loitering" in watch.texts
    assert srv.stop() == 130, srv.stderr()
    kinds = [e["kind"] for e in srv.summary()["events"]]
    assert kinds.count("mission_finished") == 1


def test_qgc_plan_through_mission_raw_and_a_geofence_breach_returns(server):
    """MissionRaw imports examples/square.plan (mission, fence, rally) and uploads all three;
    they download back. Then MAVSDK's Geofence uploads a tight inclusion polygon, GF_ACTION
    is set to 3 (return) through Param, and the plan's mission leaves the fence: a breach,
    its STATUSTEXT, and AUTO.RTL to the rally point, nearer than home."""
    _mavsdk()
    from mavsdk.plugins import action, geofence, mission_raw, param, telemetry

    srv = server("single", n=1)
    watch = Watch(srv.vehicle_port(0))
    watch.start()
    log = _mavsdk_log
    try:
        with mavsdk_drone(f"udpin://127.0.0.1:{srv.push_port(0)}", sysid=1) as drone:
            tel, raw = telemetry.Telemetry(drone), mission_raw.MissionRaw(drone)
            wait_for(lambda: _health_ok(tel), 10, "health", log)
            plan = raw.import_qgroundcontrol_mission(str(PLAN))
            assert len(plan.mission_items) == 5 and len(plan.geofence_items) == 4
            assert len(plan.rally_items) == 1
            raw.upload_mission(plan.mission_items)
            raw.upload_geofence(plan.geofence_items)
            raw.upload_rally_points(plan.rally_items)
            assert len(raw.download_mission()) == 5
            assert len(raw.download_geofence()) == 4
            rally = raw.download_rallypoints()
            assert len(rally) == 1 and rally[0].command == mav.MAV_CMD_NAV_RALLY_POINT

            corners = [offset(n, e) for n, e in ((-20, -20), (20, -20), (20, 60), (-20, 60))]
            fence = geofence.Polygon([geofence.Point(*c) for c in corners],
                                     geofence.FenceType.INCLUSION)  # fmt: skip
            fences = geofence.Geofence(drone)
            fences.upload_geofence(geofence.GeofenceData([fence], []))
            param.Param(drone).set_param_float("GF_ACTION", 3.0)
            assert action.Action(drone).arm() == action.ActionResult.SUCCESS
            assert raw.start_mission() == mission_raw.MissionRawResult.SUCCESS
            wait_for(lambda: tel.flight_mode() == telemetry.FlightMode.RETURN_TO_LAUNCH, 30,
                     "RTL after the breach", log)  # fmt: skip
            wait_for(lambda: not tel.armed(), 60, "landed at the rally point, disarmed", log)
            p = tel.position_velocity_ned().position
            n, e = p.north_m, p.east_m
    finally:
        watch.stop()
    rally_ne = north_east(47.397877, 8.545727)  # 15 m N, 10 m E: nearer than home
    assert math.hypot(n - rally_ne[0], e - rally_ne[1]) < 1.5, (n, e, rally_ne)
    assert "Geofence breached: return" in watch.texts
    assert srv.stop() == 130, srv.stderr()
    breaches = [e for e in srv.summary()["events"] if e["kind"] == "geofence_breach"]
    assert [(b["action"], b["by"]) for b in breaches] == [("return", "mission")]
    assert 20.0 <= breaches[0]["north_m"] < 20.5  # where it left the polygon's north edge


WPL = """QGC WPL 110
0\t1\t3\t22\t0\t0\t0\t0\t{lat0}\t{lon0}\t10\t1
1\t0\t3\t16\t0\t2\t0\t0\t{lat1}\t{lon1}\t10\t1
2\t0\t3\t16\t0\t2\t0\t0\t{lat2}\t{lon2}\t12\t1
3\t0\t2\t20\t0\t0\t0\t0\t0\t0\t0\t1
"""


def test_mavproxy_wp_load_and_list(server, tmp_path):
    """MAVProxy's `wp load` of a QGC WPL 110 file uploads 4 items; `wp list` reads them back."""
    if not MAVPROXY.exists():
        pytest.skip(f"MAVProxy is not installed next to {sys.executable}")
    srv = server("single", n=1, speed=1.0)
    (lat1, lon1), (lat2, lon2) = offset(20, 0), offset(20, 20)
    path = tmp_path / "square.txt"
    path.write_text(WPL.format(lat0=HOME[0], lon0=HOME[1], lat1=lat1, lon1=lon1, lat2=lat2,
                               lon2=lon2))  # fmt: skip
    proc = start_mavproxy(srv.push_port(0), tmp_path)
    try:
        out = _Lines(proc)
        out.expect("online system 1", 20)
        out.expect("Mode POSCTL", 5)
        out.send(f"wp load {path}")
        out.expect("Loaded 4 waypoint", 5)
        out.expect("Sent all 4 waypoints", 10)
        out.send("wp list")
        out.expect("Requesting 4 waypoints", 5)
        out.expect("20 2 0.0000000000 0.0000000000", 5)  # the last item, read back
        out.send(f"wp save {tmp_path / 'way.txt'}")
        out.expect("Saved 4 waypoints", 5)
        out.send("long MISSION_START 0 0")  # arms and flies it (takeoff, 2 waypoints, RTL)
        out.expect("MISSION_START: ACCEPTED", 5)
        mode = out.expect("Mode ", 5)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert "MISSION" in mode, mode
    assert not any("fence breach" in line for line in out.seen)  # SYS_STATUS: fence healthy
    saved = (tmp_path / "way.txt").read_text().splitlines()
    assert saved[0].startswith("QGC WPL 110") and len(saved) == 5
    fields = [line.split("\t") for line in saved[1:]]
    assert [int(f[3]) for f in fields] == [22, 16, 16, 20]
    assert float(fields[2][8]) == pytest.approx(lat2, abs=1e-6)  # MAVProxy saves 6 decimals
    assert srv.stop() == 130, srv.stderr()


def test_mission_flown_on_a_swarm_map_while_the_rest_flocks(server):
    """A mission on MAP 5 of a swarm that has formed (pymavlink: upload, MISSION_START): a
    takeover by its mission (event, maps_taken_over 1); the swarm stays one component
    while it flies, the others flocking around it; at its end MAP 5 holds; OFFBOARD with
    no stream hands it back."""
    srv = server("paper", *SWARM, n=8)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{srv.vehicle_port(5)}",
                                     source_system=255, source_component=190)  # fmt: skip
    try:
        gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
        pos = None
        deadline = time.monotonic() + 20
        while (pos is None or pos.time_boot_ms < FORMED_MS) and time.monotonic() < deadline:
            pos = gcs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1)
        assert pos is not None and pos.time_boot_ms >= FORMED_MS, "the swarm did not form"
        legs = [(pos.x + 15.0, pos.y, 20.0), (pos.x + 15.0, pos.y + 15.0, 20.0)]
        upload(gcs, 6, [(*offset(n, e), alt) for n, e, alt in legs])
        assert command(gcs, 6, mav.MAV_CMD_MISSION_START, 0, 1) == mav.MAV_RESULT_ACCEPTED
        reached = []
        deadline = time.monotonic() + 30
        while len(reached) < 2 and time.monotonic() < deadline:
            m = gcs.recv_match(type=["MISSION_ITEM_REACHED", "LOCAL_POSITION_NED"],
                               blocking=True, timeout=1)  # fmt: skip
            if m is not None and m.get_type() == "LOCAL_POSITION_NED":
                pos = m
            elif m is not None:
                reached.append((m.seq, pos.x, pos.y))
        assert [r[0] for r in reached] == [0, 1]
        for (_seq, n, e), (tn, te, _alt) in zip(reached, legs, strict=True):
            assert math.hypot(n - tn, e - te) <= 2.0 + 0.2
        time.sleep(1.0)
        assert command(gcs, 6, mav.MAV_CMD_DO_SET_MODE, 1, 6) == mav.MAV_RESULT_ACCEPTED
        time.sleep(2.0)
    finally:
        gcs.close()
    assert srv.stop() == 130, srv.stderr()
    summary = srv.summary()
    mine = [(e["kind"], e.get("by"), e.get("to")) for e in summary["events"] if e["maps"] == [5]]
    assert ("takeover", "mission", None) in mine and ("mission_finished", None, None) in mine
    times = {e["kind"]: e["t_s"] for e in summary["events"] if e["maps"] == [5]}
    assert ("handback", None, "controller") in mine
    with open(srv.out / "metrics.csv", newline="") as f:  # (pdr is empty in a sample
        rows = list(csv.DictReader(f))  # without a beacon sent)
    rows = [{k: float(v) if v else math.nan for k, v in r.items()} for r in rows]
    assert max(r["maps_taken_over"] for r in rows) == 1 and rows[-1]["maps_taken_over"] == 0
    flown = [r for r in rows if times["takeover"] <= r["t_s"] <= times["mission_finished"]]
    assert flown and all(r["components"] == 1 for r in flown), [r["components"] for r in flown]
    assert rows[-1]["alive_maps"] == 8


def command(gcs, target: int, cmd: int, *params: float) -> int | None:
    """One COMMAND_LONG; the result of its COMMAND_ACK (None: none within 5 s)."""
    while gcs.recv_match(blocking=False) is not None:  # what queued up before it
        pass
    gcs.mav.command_long_send(target, 1, cmd, 0, *(list(params) + [0.0] * 7)[:7])
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if ack is not None and ack.command == cmd:
            return ack.result
    return None


def upload(gcs, target: int, points: list[tuple[float, float, float]]) -> None:
    """A mission of waypoints (lat, lon, relative altitude) through the mission protocol."""
    gcs.mav.mission_count_send(target, 1, len(points), mav.MAV_MISSION_TYPE_MISSION)
    for _ in points:
        req = gcs.recv_match(type="MISSION_REQUEST_INT", blocking=True, timeout=2)
        assert req is not None, "no MISSION_REQUEST_INT"
        lat, lon, alt = points[req.seq]
        gcs.mav.mission_item_int_send(
            target, 1, req.seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT,
            0, 1, 0.0, 2.0, 0.0, math.nan, round(lat * 1e7), round(lon * 1e7), alt,
            mav.MAV_MISSION_TYPE_MISSION,
        )  # fmt: skip
    ack = gcs.recv_match(type="MISSION_ACK", blocking=True, timeout=2)
    assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED


def test_example_mavsdk_mission_runs(server):
    """examples/mavsdk_mission.py flies its three waypoints to the end on `single`."""
    _mavsdk()
    srv = server("single", n=1)
    done = subprocess.run(
        [sys.executable, str(EXAMPLE), f"udpin://127.0.0.1:{srv.push_port(0)}"],
        cwd=ROOT, capture_output=True, text=True, timeout=90,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("item")]
    assert lines and lines[-1].startswith(("item 2/3", "item 3/3")), lines
    assert srv.stop() == 130
    assert [e["kind"] for e in srv.summary()["events"]].count("mission_finished") == 1
