"""The geofence in SYS_STATUS as MAVProxy reads it (issue 22 item 7), on `cosim serve single`.

MAVProxy's fence module (MAVProxy/modules/mavproxy_fence.py, `handle_sys_status`) reads
only SYS_STATUS's MAV_SYS_STATUS_GEOFENCE bit: "fence present" / "fence enabled" when it
appears in onboard_control_sensors_present / _enabled, and "fence breach" whenever it is
clear in onboard_control_sensors_health (it starts out healthy) — FENCE_STATUS it does not
read. PX4 (src/modules/mavlink/streams/SYS_STATUS.hpp) never sets that bit in any of the
three masks, fence or none, and streams no FENCE_STATUS; so MAVProxy says "fence breach"
of every PX4. A served vehicle clears it in present and enabled without a fence, as PX4,
but sets it in health (healthy: nothing to breach, as ArduPilot's "not failed if not
present"); with a fence, present and enabled, healthy unless the vehicle has left it.
"""

from __future__ import annotations

import sys

import pytest
from test_serve_clients import MAVPROXY, Serve, _Lines, start_mavproxy
from test_serve_missions import HOME, WPL, offset

SYS_STATUS_PERIODS_S = 4.0  # listened after connecting: SYS_STATUS at 1 Hz, several
FENCE_RADIUS_M = 8.0  # an inclusion circle at home; the mission flies 20 m north
FENCE_WPL = "QGC WPL 110\n0\t0\t0\t5003\t{r}\t0\t0\t0\t{lat}\t{lon}\t0\t1\n"


@pytest.fixture
def mavproxy_on_single(tmp_path):
    """MAVProxy on `cosim serve single`'s push port, connected; its lines."""
    if not MAVPROXY.exists():
        pytest.skip(f"MAVProxy is not installed next to {sys.executable}")
    srv = Serve(tmp_path / "serve", "single", (), 1, 1.0)
    proc = start_mavproxy(srv.push_port(0), tmp_path)
    try:
        out = _Lines(proc)
        out.expect("online system 1", 20)
        yield out
    finally:
        proc.kill()
        proc.wait(timeout=10)
        srv.kill()


def _listen(out: _Lines, seconds: float) -> None:
    """Read MAVProxy's lines for `seconds` (into out.seen)."""
    with pytest.raises(pytest.fail.Exception):
        out.expect("\0never printed\0", seconds)


def test_mavproxy_sees_no_fence_and_no_breach_without_one(mavproxy_on_single):
    out = mavproxy_on_single
    _listen(out, SYS_STATUS_PERIODS_S)
    fence = [line for line in out.seen if "fence" in line.lower()]
    assert not fence, fence  # no "fence breach", nor "fence present"


def test_mavproxy_reports_an_uploaded_fence_and_its_breach(mavproxy_on_single, tmp_path):
    """`fence load` of an inclusion circle around home: "fence present", "fence enabled",
    still no breach on the ground; the mission (`wp load`, MISSION_START) leaves it in
    the air: "fence breach"."""
    out = mavproxy_on_single
    fence_file = tmp_path / "fence.txt"
    fence_file.write_text(FENCE_WPL.format(r=FENCE_RADIUS_M, lat=HOME[0], lon=HOME[1]))
    out.send(f"fence load {fence_file}")
    out.expect("fence present", 10)
    out.expect("fence enabled", 5)
    _listen(out, 2.0)
    assert not any("fence breach" in line for line in out.seen), out.seen[-20:]
    (lat1, lon1), (lat2, lon2) = offset(20, 0), offset(20, 20)
    mission = tmp_path / "mission.txt"
    mission.write_text(WPL.format(lat0=HOME[0], lon0=HOME[1], lat1=lat1, lon1=lon1,
                                  lat2=lat2, lon2=lon2))  # fmt: skip
    out.send(f"wp load {mission}")
    out.expect("Sent all 4 waypoints", 10)
    out.send("long MISSION_START 0 0")
    out.expect("MISSION_START: ACCEPTED", 5)
    out.expect("fence breach", 40)
