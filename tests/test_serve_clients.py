"""Real MAVLink clients against `cosim serve` on loopback: MAVSDK (the native `mavsdk` 4.x
package, its C++ core in-process), MAVProxy, and examples/mavsdk_fly_map.py.

Each test starts the real CLI (`python -m cosim serve ...`) as a subprocess on its own ports
(vehicle ports from 35000, push ports from 34000, no GCS link), waits for its endpoint JSON,
and ends it in teardown. Every wait is bounded. MAVSDK's log (which it also prints on
stderr) is kept and quoted when a wait fails.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import json
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

try:
    from mavsdk import MavsdkError  # what its calls raise (ActionError, ParamError, …)
except Exception:  # no mavsdk: those tests skip
    MavsdkError = Exception

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "mavsdk_fly_map.py"
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
VEHICLE_BASE, API_BASE, RADIO_BASE = 35000, 34000, 36000  # this file's port ranges
# (tests/test_serve.py: 26000+)
BLOCK = 20  # ports per server and range: vehicles of one server at base … base + L − 1
LOCK_DIR = Path(tempfile.gettempdir()) / "cosim-test-serve-clients-ports"
SPEED = 4.0  # ×real time: a 40 s flight in 10 s
H_M = 20.0  # the paper's MAP altitude h
HOME_ALT_M = 488.0  # home_alt_m (the default, AMSL)
SWARM = ("L=8", "M=200", "k=1")  # one MSD cluster: the 8 MAPs end as one component
# (with the paper's k = 3 the 8 MAPs split over the three clusters, 3 components at
# 40 s with no client at all: measured with `cosim run`, seeds 0 and 1)
DO_SET_MODE, MAIN_OFFBOARD, MAIN_AUTO, SUB_LOITER = 176, 6, 4, 3
MAV_RESULT_ACCEPTED = 0


# ----------------------------------------------------------------------------- helpers


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


_locks: list = []  # lock files held (open) for this process's life


def _port_bases(n: int) -> tuple[int, int, int]:
    """(vehicle, api, radio base): n free consecutive UDP ports each, locked for this process."""
    LOCK_DIR.mkdir(exist_ok=True)
    for k in range(50):
        vb, ab, rb = VEHICLE_BASE + k * BLOCK, API_BASE + k * BLOCK, RADIO_BASE + k * BLOCK
        lock = open(LOCK_DIR / f"{vb}.lock", "w")  # noqa: SIM115 (kept open: the lock)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            continue
        if all(_udp_free(vb + i) and _udp_free(ab + i) and _udp_free(rb + i) for i in range(n)):
            _locks.append(lock)
            return vb, ab, rb
        lock.close()
    raise RuntimeError(f"no free UDP ports for {n} vehicles from {VEHICLE_BASE}/{API_BASE}")


class Serve:
    """`python -m cosim serve SCENARIO` as a subprocess, on this file's ports, no GCS link."""

    def __init__(self, tmp: Path, scenario: str, sets: tuple[str, ...], n: int, speed: float):
        tmp.mkdir(parents=True, exist_ok=True)
        self.vehicle_base, self.api_base, self.radio_base = _port_bases(n)
        self.out = tmp / "out"
        self.endpoints_json = tmp / "endpoints.json"
        self.stdout_path, self.stderr_path = tmp / "serve.stdout", tmp / "serve.stderr"
        cmd = [
            sys.executable, "-m", "cosim", "serve", scenario,
            *[a for s in sets for a in ("--set", s)],
            "--speed", repr(speed),
            "--vehicle-base-port", str(self.vehicle_base),
            "--api-base-port", str(self.api_base),
            "--radio-base-port", str(self.radio_base),
            "--gcs", "none",
            "--out", str(self.out),
            "--no-figures",
            "--endpoints-json", str(self.endpoints_json),
        ]  # fmt: skip
        with open(self.stdout_path, "w") as out, open(self.stderr_path, "w") as err:
            self.proc = subprocess.Popen(
                cmd, cwd=ROOT, stdout=out, stderr=err, env={**os.environ, "PYTHONUNBUFFERED": "1"}
            )
        deadline = time.monotonic() + 60
        while True:
            with contextlib.suppress(OSError, ValueError):
                self.endpoints = json.loads(self.endpoints_json.read_text())["vehicles"]
                break
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.kill()
                pytest.fail(f"cosim serve did not start ({self.proc.returncode}): {self.stderr()}")
            time.sleep(0.05)

    def vehicle_port(self, i: int) -> int:
        return int(self.endpoints[i]["vehicle_port"])

    def push_port(self, i: int) -> int:
        return int(self.endpoints[i]["push_port"])

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")[-3000:]

    def stop(self) -> int:
        """Ctrl-C: a clean shutdown that writes the outputs; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.kill()
        return self.proc.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)

    def summary(self) -> dict:
        return json.loads((self.out / "summary.json").read_text())

    def metrics(self) -> list[dict[str, float]]:
        with open(self.out / "metrics.csv", newline="") as f:
            return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


@pytest.fixture
def serve(tmp_path):
    """serve(scenario, *sets, n=vehicles, speed=...) → a running Serve, killed at teardown."""
    servers: list[Serve] = []

    def start(scenario: str, *sets: str, n: int, speed: float = SPEED) -> Serve:
        srv = Serve(tmp_path / f"serve{len(servers)}", scenario, sets, n, speed)
        servers.append(srv)
        return srv

    yield start
    for srv in servers:
        srv.kill()


def wait_for(cond: Callable[[], object], timeout_s: float, what: str, log: list[str] | None = None):
    """cond()'s first truthy value within timeout_s, else a failure naming `what`."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            tail = "\n".join((log or [])[-25:])
            pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}\nMAVSDK log:\n{tail}")
        time.sleep(0.05)


# ----------------------------------------------------------------------------- MAVSDK

_mavsdk_log: list[str] = []


def _mavsdk():
    """The mavsdk package (skips the test, with the reason printed, where it cannot load)."""
    try:
        import mavsdk
        from mavsdk.plugins import action, mavlink_direct, offboard, param, telemetry
    except Exception as exc:  # not installed, or its native core cannot be loaded
        reason = f"the native `mavsdk` package cannot be imported: {exc!r}"
        print(reason)
        pytest.skip(reason)
    if not _mavsdk_log:

        def keep(level, message, file, line) -> bool:
            _mavsdk_log.append(f"[{level.name}] {message} ({file}:{line})")
            return False  # and MAVSDK prints it on stderr as usual

        mavsdk.log_subscribe(keep)
        _mavsdk_log.append("(MAVSDK log)")
    return mavsdk, action, mavlink_direct, offboard, param, telemetry


@contextlib.contextmanager
def mavsdk_drone(url: str, sysid: int):
    """A MAVSDK ground station on `url` and the autopilot it discovers (system id sysid)."""
    mavsdk, *_ = _mavsdk()
    config = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    with mavsdk.Mavsdk(config) as sdk:
        sdk.add_any_connection(url)
        drone = sdk.first_autopilot(10.0)
        assert drone is not None, "MAVSDK discovered no autopilot:\n" + "\n".join(_mavsdk_log)
        assert drone.has_autopilot() and drone.get_system_id() == sysid
        assert drone.autopilot_type() == mavsdk.Autopilot.PX4
        yield drone


def _health_ok(tel) -> bool:
    h = tel.health()
    positions = h.is_local_position_ok and h.is_global_position_ok and h.is_home_position_ok
    return positions and h.is_armable


def _distance(p, target: tuple[float, float, float]) -> float:
    return math.dist((p.north_m, p.east_m, p.down_m), target)


def _set_mode(md, direct, sysid: int, main: int, sub: int = 0) -> int:
    """One DO_SET_MODE (custom mode) sent with `direct`, a plugin of MAVSDK's mavlink_direct
    module `md` (MAVSDK's own API has no call that selects OFFBOARD without a setpoint); the
    result of its COMMAND_ACK."""
    fields = {"target_system": sysid, "target_component": 1, "command": DO_SET_MODE}
    fields |= {"param1": 1, "param2": main, "param3": sub}
    ack = direct.send_command(md.MavlinkMessage("COMMAND_LONG", fields_json=json.dumps(fields)))
    ack = json.loads(ack.fields_json)
    assert ack["command"] == DO_SET_MODE
    return int(ack["result"])


def test_mavsdk_takes_over_map7_flies_it_and_hands_it_back(serve):
    """Discover MAP 7 of a flying swarm, health, arm (already armed: accepted), offboard to a
    NED point within 0.5 m, stop (hold), hand back to its MAP controller; the swarm ends as
    one component."""
    _, action, md, offboard, _, telemetry = _mavsdk()
    srv = serve("paper", *SWARM, n=8)
    log = _mavsdk_log
    with mavsdk_drone(f"udpin://127.0.0.1:{srv.push_port(7)}", sysid=8) as drone:
        tel = telemetry.Telemetry(drone)
        wait_for(lambda: _health_ok(tel), 10, "health: local, global, home position, armable", log)
        wait_for(lambda: tel.flight_mode() == telemetry.FlightMode.OFFBOARD, 5, "OFFBOARD", log)
        assert tel.armed() and tel.in_air()
        assert abs(tel.position_velocity_ned().position.down_m + H_M) < 0.5
        assert action.Action(drone).arm() == action.ActionResult.SUCCESS  # armed: accepted

        here = tel.position_velocity_ned().position
        target = (here.north_m + 12.0, here.east_m - 9.0, -14.0)
        ob = offboard.Offboard(drone)
        ob.set_position_ned(offboard.PositionNedYaw(*target, 90.0))
        assert ob.start() == offboard.OffboardResult.SUCCESS
        assert ob.is_active()
        wait_for(
            lambda: _distance(tel.position_velocity_ned().position, target) < 0.5,
            20,
            f"LOCAL_POSITION_NED within 0.5 m of {target}",
            log,
        )
        wait_for(lambda: abs(tel.heading().heading_deg - 90.0) < 1.0, 5, "heading 90°", log)

        assert ob.stop() == offboard.OffboardResult.SUCCESS  # → hold (AUTO.LOITER)
        wait_for(lambda: tel.flight_mode() == telemetry.FlightMode.HOLD, 5, "HOLD", log)
        time.sleep(2.0 / SPEED + 0.5)  # > COM_OF_LOSS_T: the setpoint stream is over
        assert tel.flight_mode() == telemetry.FlightMode.HOLD
        assert _distance(tel.position_velocity_ned().position, target) < 0.5  # holds there

        direct = md.MavlinkDirect(drone)  # OFFBOARD with no stream: back to its controller
        assert _set_mode(md, direct, 8, MAIN_OFFBOARD) == MAV_RESULT_ACCEPTED
        wait_for(lambda: tel.flight_mode() == telemetry.FlightMode.OFFBOARD, 5, "OFFBOARD", log)
        handback_s = tel.attitude_euler().timestamp_us * 1e-6  # simulated time (time_boot_ms)
        wait_for(  # the controller flies it: back up to h
            lambda: abs(tel.position_velocity_ned().position.down_m + H_M) < 0.5,
            15,
            "MAP 7 back at h under its controller",
            log,
        )
        wait_for(  # time for the swarm to close up again
            lambda: tel.attitude_euler().timestamp_us * 1e-6 > handback_s + 30.0,
            30.0 / SPEED * 3,
            "30 simulated seconds after the hand-back",
            log,
        )
    assert srv.stop() == 130, srv.stderr()  # Ctrl-C: exit 130, outputs written

    summary = srv.summary()
    events = [(e["kind"], e.get("to")) for e in summary["events"] if e["maps"] == [7]]
    takeover = events.index(("takeover", None))
    to_autopilot = events.index(("handback", "autopilot"), takeover)
    events.index(("handback", "controller"), to_autopilot)
    rows = srv.metrics()
    taken = [r for r in rows if r["maps_taken_over"] == 1]
    assert taken and rows[-1]["maps_taken_over"] == 0
    assert all(r["maps_taken_over"] <= 1 for r in rows)
    assert sum(r["setpoints_refused"] for r in taken) > 0  # its controller's, refused
    assert rows[-1]["alive_maps"] == 8
    assert rows[-1]["components"] == 1, [(r["t_s"], r["components"]) for r in rows[::50]]


def test_mavsdk_single_takeoff_and_land(serve):
    """`single`, on the ground, reached with udpout (the client speaks first): discover,
    health, arm, takeoff to MIS_TAKEOFF_ALT, hold, land, auto-disarm."""
    _, action, _, _, _, telemetry = _mavsdk()
    srv = serve("single", n=1)
    log = _mavsdk_log
    with mavsdk_drone(f"udpout://127.0.0.1:{srv.vehicle_port(0)}", sysid=1) as drone:
        tel, act = telemetry.Telemetry(drone), action.Action(drone)
        wait_for(lambda: _health_ok(tel), 10, "health: local, global, home position, armable", log)
        assert not tel.armed() and not tel.in_air()
        assert tel.landed_state() == telemetry.LandedState.ON_GROUND
        takeoff_m = act.get_takeoff_altitude()
        assert takeoff_m == pytest.approx(2.5)  # PX4's MIS_TAKEOFF_ALT default

        assert act.arm() == action.ActionResult.SUCCESS
        wait_for(tel.armed, 5, "armed", log)
        assert act.takeoff() == action.ActionResult.SUCCESS
        wait_for(tel.in_air, 5, "in air", log)
        wait_for(lambda: tel.flight_mode() == telemetry.FlightMode.HOLD, 15, "HOLD", log)
        assert abs(tel.position().relative_altitude_m - takeoff_m) < 0.2
        assert tel.landed_state() == telemetry.LandedState.IN_AIR

        assert act.land() == action.ActionResult.SUCCESS
        wait_for(lambda: tel.flight_mode() == telemetry.FlightMode.LAND, 5, "LAND", log)
        wait_for(lambda: not tel.in_air(), 20, "on the ground", log)
        wait_for(lambda: not tel.armed(), 10, "disarmed after landing", log)
        assert abs(tel.position().relative_altitude_m) < 0.05
        assert tel.landed_state() == telemetry.LandedState.ON_GROUND


def test_mavsdk_set_takeoff_altitude(serve):
    """MAVSDK's set_takeoff_altitude (PARAM_SET MIS_TAKEOFF_ALT, expects the new value
    echoed in PARAM_VALUE), then takeoff climbs to it."""
    _, action, _, _, _, telemetry = _mavsdk()
    srv = serve("single", n=1)
    with mavsdk_drone(f"udpin://127.0.0.1:{srv.push_port(0)}", sysid=1) as drone:
        tel, act = telemetry.Telemetry(drone), action.Action(drone)
        wait_for(lambda: _health_ok(tel), 10, "health", _mavsdk_log)
        act.set_takeoff_altitude(5.0)  # raises ActionError(PARAMETER_ERROR) today
        assert act.get_takeoff_altitude() == pytest.approx(5.0)
        act.arm()
        act.takeoff()
        wait_for(lambda: tel.flight_mode() == telemetry.FlightMode.HOLD, 15, "HOLD", _mavsdk_log)
        assert abs(tel.position().relative_altitude_m - 5.0) < 0.2


def test_qgc_style_takeoff_to_amsl_altitude(serve):
    """QGroundControl's PX4 takeoff: NAV_TAKEOFF with param7 = home AMSL + 5 m."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    srv = serve("single", n=1)
    gcs = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{srv.vehicle_port(0)}", source_system=255, source_component=190
    )
    try:
        gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
        assert gcs.wait_heartbeat(timeout=5)
        m = mavutil.mavlink
        gcs.mav.command_long_send(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        nan = float("nan")
        gcs.mav.command_long_send(
            1, 1, m.MAV_CMD_NAV_TAKEOFF, 0, -1, 0, 0, nan, nan, nan, HOME_ALT_M + 5.0
        )
        rel, t0_ms, t_ms = None, None, 0
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and (t0_ms is None or t_ms - t0_ms < 12_000):
            msg = gcs.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=1)
            if msg is not None:  # 12 simulated seconds: a 5 m climb takes ~3
                t0_ms = msg.time_boot_ms if t0_ms is None else t0_ms
                t_ms, rel = msg.time_boot_ms, msg.relative_alt * 1e-3
        assert rel is not None and abs(rel - 5.0) < 0.3, f"relative altitude {rel} m, not 5 m"
    finally:
        gcs.close()


# ----------------------------------------------------------------------------- MAVProxy


class _Lines:
    """A subprocess's merged output, line by line, read on a thread."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc, self.seen, self._q = proc, [], queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._q.put(line.rstrip())

    def expect(self, text: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append(line)
            if text in line:
                return line
        pytest.fail(f"MAVProxy never printed {text!r} in {timeout_s:g} s; it printed:\n"
                    + "\n".join(self.seen[-40:]))  # fmt: skip

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()


def start_mavproxy(push_port: int, cwd: Path) -> subprocess.Popen:
    """MAVProxy listening on a push port (no state files), its output merged, text mode."""
    return subprocess.Popen(
        [sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{push_port}", "--no-state"],
        cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip


def test_mavproxy_sees_the_px4_vehicle_and_its_offboard_mode(serve, tmp_path):
    """MAVProxy on MAP 3's push port: heartbeat, PX4 detected (its mode names), OFFBOARD;
    a mode change to hold and the hand-back through MAVProxy's `long` command."""
    if not MAVPROXY.exists():
        pytest.skip(f"MAVProxy is not installed next to {sys.executable}")
    srv = serve("paper", "L=8", "M=200", n=8, speed=1.0)
    proc = start_mavproxy(srv.push_port(3), tmp_path)
    try:
        out = _Lines(proc)
        out.expect("Detected vehicle 4:1", 20)  # system id 4 = MAP 3, component 1
        out.expect("online system 4", 5)
        out.expect("Mode OFFBOARD", 5)  # PX4's name of custom_mode 0x00060000
        out.send("mode")
        modes = out.expect("Available modes:", 5)
        assert "OFFBOARD" in modes and "POSCTL" in modes  # PX4's mode table, not ArduPilot's
        # (`mode LOITER` itself fails inside MAVProxy 1.8.75 for any PX4: pymavlink's
        # set_mode_px4 gets px4_map's tuple as a float; `long` sends DO_SET_MODE directly)
        out.send(f"long DO_SET_MODE 1 {MAIN_AUTO} {SUB_LOITER}")
        out.expect("DO_SET_MODE: ACCEPTED", 5)
        out.expect("Mode LOITER", 5)
        out.send(f"long DO_SET_MODE 1 {MAIN_OFFBOARD} 0")  # no stream: back to its controller
        out.expect("DO_SET_MODE: ACCEPTED", 5)
        out.expect("Mode OFFBOARD", 5)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert srv.stop() == 130, srv.stderr()
    events = [(e["kind"], e.get("to"), e.get("mode")) for e in srv.summary()["events"]]
    assert ("mode", None, "AUTO.LOITER") in events and ("handback", "controller", None) in events


# ----------------------------------------------------------------------------- example


def test_example_mavsdk_fly_map_runs_against_a_server(serve):
    """examples/mavsdk_fly_map.py flies MAP 7 to (30, −20, −15) and hands it back; watched
    by a second client (pymavlink, speaking first to the vehicle port)."""
    _mavsdk()
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    srv = serve("paper", *SWARM, n=8)
    watch = mavutil.mavlink_connection(f"udpout:127.0.0.1:{srv.vehicle_port(7)}", source_system=201)
    example = subprocess.Popen(
        [sys.executable, str(EXAMPLE), f"udpin://127.0.0.1:{srv.push_port(7)}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    target, best, last_beat = (30.0, -20.0, -15.0), math.inf, 0.0
    modes: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while example.poll() is None and time.monotonic() < deadline:
            if time.monotonic() - last_beat > 0.5:  # the watcher is a learned peer
                watch.mav.heartbeat_send(6, 8, 0, 0, 0)
                last_beat = time.monotonic()
            msg = watch.recv_match(type=["LOCAL_POSITION_NED", "HEARTBEAT"], timeout=0.2)
            if msg is None:
                continue
            if msg.get_type() == "HEARTBEAT":
                modes.append(msg.custom_mode)
            else:
                best = min(best, math.dist((msg.x, msg.y, msg.z), target))
        output = example.communicate(timeout=10)[0] if example.poll() is not None else ""
        assert example.returncode == 0, f"the example failed or hung:\n{output}"
    finally:
        if example.poll() is None:
            example.kill()
            example.wait(timeout=10)
        watch.close()
    assert best < 0.5, f"MAP 7 came no closer than {best:.2f} m to {target}"
    assert 0x03040000 in modes  # hold after offboard.stop()
    assert srv.stop() == 130, srv.stderr()
    events = [(e["kind"], e.get("to")) for e in srv.summary()["events"] if e["maps"] == [7]]
    assert events.index(("takeover", None)) < events.index(("handback", "controller"))
