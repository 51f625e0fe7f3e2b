"""The outside-vehicle link's requests (cosim/live/external.py), on its own clock: a pymavlink
autopilot on a loopback UDP socket answers; the times passed to the link are made up, so
each rule is checked at its exact edge.

PX4 accepts OFFBOARD only while a setpoint stream runs: the link asks for it
STREAM_LEAD_S after the stream started, and again after the link was lost and regained
(a request sent before the stream would be refused and wait a whole RETRY_S). For
ArduPilot the order is GUIDED, arm, NAV_TAKEOFF to the swarm's height — checked here
against a scripted ArduCopter HEARTBEAT, the nearest thing to ArduPilot SITL we can run.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from cosim.live import external as ext_mod
from cosim.live.external import ExternalVehicle
from cosim.mavlink.px4modes import MAIN_AUTO, MAIN_OFFBOARD, SUB_LOITER, custom_mode

LOITER = int(custom_mode(MAIN_AUTO, SUB_LOITER))
OFFBOARD = int(custom_mode(MAIN_OFFBOARD))
SET_OFFBOARD = (mav.MAV_CMD_DO_SET_MODE, 1.0, float(MAIN_OFFBOARD), 0.0)  # as _commands reads it


@pytest.fixture
def link():
    ap = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1,
                                    dialect="common")  # fmt: skip
    port = ap.port.getsockname()[1]
    ext = ExternalVehicle(f"udpout:127.0.0.1:{port}", np.zeros(2), 20.0, source_system=4)
    ext.tick(0.0)  # its HEARTBEAT first: the autopilot answers whoever spoke to it
    assert ap.recv_match(type="HEARTBEAT", blocking=True, timeout=2.0) is not None
    yield ap, ext
    ext.close()
    ap.close()


def _heartbeat(
    ap, ext, now_s: float, armed: bool = True, mode: int = LOITER,
    autopilot: int = mav.MAV_AUTOPILOT_PX4,
) -> str | None:  # fmt: skip
    """The autopilot's HEARTBEAT, read by the link at now_s; what the link's state did."""
    flags = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED * armed)
    heard = ext.counters["heartbeats"]
    ap.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, autopilot, flags, mode, 4)
    deadline, state = time.monotonic() + 2.0, None
    while ext.counters["heartbeats"] == heard:
        state = ext.poll(now_s) or state
        assert time.monotonic() < deadline, "the link did not read the HEARTBEAT"
        time.sleep(0.005)
    return state


def _commands(ap, window_s: float = 0.15) -> list[tuple[int, float, float, float]]:
    """COMMAND_LONGs the autopilot received, as (command, param1, param2, param7)."""
    got, deadline = [], time.monotonic() + window_s
    while time.monotonic() < deadline:
        m = ap.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.02)
        if m is not None:
            got.append((int(m.command), m.param1, m.param2, m.param7))
    return got


def _stream(ext, t0_s: float, t1_s: float, step_s: float = 0.05) -> None:
    """Setpoints every step_s over [t0, t1), with a tick after each."""
    for t in np.arange(t0_s, t1_s, step_s):
        ext.send_setpoint(np.zeros(2), np.zeros(2), np.zeros(2), int(t * 1e3), float(t))
        ext.tick(float(t))


def test_offboard_asked_for_only_once_the_stream_runs(link):
    ap, ext = link
    assert _heartbeat(ap, ext, 10.0) == "back"
    ext.tick(10.0)
    assert _commands(ap) == [], "asked for something with no setpoint stream"
    _stream(ext, 10.0, 10.0 + ext_mod.STREAM_LEAD_S - 0.06)
    assert _commands(ap) == [], "asked before the stream had run STREAM_LEAD_S"
    _stream(ext, 10.2, 10.3)
    assert _commands(ap) == [SET_OFFBOARD]
    assert ext.counters[f"sent {mav.MAV_CMD_DO_SET_MODE}"] == 1


def test_after_a_loss_the_stream_leads_again(link):
    ap, ext = link
    _heartbeat(ap, ext, 10.0)
    _stream(ext, 10.0, 10.3)
    assert _commands(ap) == [SET_OFFBOARD]
    # 3 s without a HEARTBEAT: lost (the serve loop fails the MAP; no setpoints meanwhile)
    assert ext.poll(10.0 + ext_mod.HEARTBEAT_LOSS_S + 0.01) == "lost"
    assert _heartbeat(ap, ext, 13.05) == "back"
    ext.tick(13.05)
    assert _commands(ap) == [], "asked before the setpoint stream restarted"
    _stream(ext, 13.05, 13.2)
    assert _commands(ap) == [], "asked before the restarted stream had run STREAM_LEAD_S"
    _stream(ext, 13.25, 13.35)
    assert _commands(ap) == [SET_OFFBOARD]


def test_a_stalled_stream_stops_the_requests(link):
    ap, ext = link
    _heartbeat(ap, ext, 10.0, armed=False)
    _stream(ext, 10.0, 10.3)
    assert _commands(ap) == [(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 0.0)]
    ext.tick(11.5)  # retry due, but no setpoint for 1.2 s
    assert _commands(ap) == []
    _stream(ext, 11.5, 11.8)  # restarted: the lead again, then the retry
    assert _commands(ap) == [(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 0.0)]


def _acked(ap, ext, command: int, now_s: float) -> None:
    """The autopilot accepts command; the link reads the ACK at now_s."""
    ap.mav.command_ack_send(command, mav.MAV_RESULT_ACCEPTED)
    deadline = time.monotonic() + 2.0
    key = f"ack {command} result 0"
    while not ext.counters[key]:
        ext.poll(now_s)
        assert time.monotonic() < deadline, "the link did not read the COMMAND_ACK"
        time.sleep(0.005)


def test_ardupilot_guided_then_arm_then_takeoff(link):
    """ArduCopter's order (its mode numbers: GUIDED = 4): GUIDED, arm, NAV_TAKEOFF to h."""
    ap, ext = link
    apm = mav.MAV_AUTOPILOT_ARDUPILOTMEGA

    def asked(t0_s: float) -> list:
        _stream(ext, t0_s, t0_s + 0.3)
        return _commands(ap)

    _heartbeat(ap, ext, 10.0, False, 0, apm)  # STABILIZE, disarmed
    assert asked(10.0) == [(mav.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 0.0)]
    _acked(ap, ext, mav.MAV_CMD_DO_SET_MODE, 10.4)
    _heartbeat(ap, ext, 10.5, False, 4, apm)  # GUIDED
    assert asked(10.5) == [(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 0.0)]
    _acked(ap, ext, mav.MAV_CMD_COMPONENT_ARM_DISARM, 10.9)
    _heartbeat(ap, ext, 11.0, True, 4, apm)  # armed, on the ground (z = 0)
    assert asked(11.0) == [(mav.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 20.0)]
    _acked(ap, ext, mav.MAV_CMD_NAV_TAKEOFF, 11.4)
    assert asked(14.0) == [], "takeoff asked for again after its ACK"
