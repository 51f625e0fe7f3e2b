"""A served vehicle turned to a heading other than 0° or 180° takes a MAV_FRAME_BODY_NED
velocity setpoint along its heading (vehicles/px4/offboard.py `_body_to_local`: body →
local NED by +yaw, north = v·cos ψ − right·sin ψ, east = v·sin ψ + right·cos ψ). At 0° or
180° a rotation by −yaw gives the same north component and no east one to tell; at 60°
"forward" goes north-east, and by −yaw it would go north-west (issue 22).

Real UDP: `cosim serve single` as a subprocess at --speed 2, pymavlink as the client
(tests/serve_client.py); the velocity is measured over the simulated clock (time_boot_ms).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pytest

from tests.serve_client import (
    OFFBOARD,
    POSITION_ONLY,
    VELOCITY_ONLY,
    Client,
    Streamer,
    mav,
    running,
    wait_for,
)

HEADING_DEG = 60.0
HEADING = math.radians(HEADING_DEG)
ALT_Z = -2.0  # NED: 2 m up
SPEED = 2.0  # --speed: the simulated clock at twice the wall clock
FORWARD_MPS = 2.0
TOL_MPS = 0.2


@dataclass
class FrameStreamer(Streamer):
    """A `Streamer` whose setpoints carry a frame and a yaw."""

    frame: int = mav.MAV_FRAME_LOCAL_NED
    yaw: float = 0.0

    def _run(self) -> None:
        period = 1.0 / self.hz
        nxt = time.monotonic()
        while not self._stop.is_set():
            self.client.setpoint(
                self.target, self.pos, self.vel, self.type_mask, frame=self.frame, yaw=self.yaw
            )
            self.sent += 1
            nxt += period
            self._stop.wait(max(0.0, nxt - time.monotonic()))


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("body-frame")
    with running("single", root, speed=SPEED, duration_s=120.0) as s:
        yield s


def _ack(ack, what: str) -> None:
    assert ack is not None, f"{what}: no COMMAND_ACK within 1 s"
    assert ack.result == mav.MAV_RESULT_ACCEPTED, f"{what}: COMMAND_ACK {ack}"


def _angle(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def test_body_frame_velocity_flies_along_a_60_degree_heading(server):
    with Client.speak_first(server.vehicle_port(0)) as c:
        c.send_heartbeat()
        assert c.recv("HEARTBEAT", 2.0) is not None, "no HEARTBEAT after speaking"
        _ack(c.arm(1), "arm")

        # turn to 60° and climb, holding the position (local NED, yaw field used)
        lp = c.last("LOCAL_POSITION_NED")
        hold = (lp.x, lp.y, ALT_Z)
        with FrameStreamer(c, 1, pos=hold, type_mask=POSITION_ONLY, yaw=HEADING):
            time.sleep(0.3)
            _ack(c.offboard(1), "offboard, streaming a position with yaw 60°")
            wait_for(
                c, "ATTITUDE", lambda m: _angle(m.yaw, HEADING) < 0.02, 5.0,
                f"ATTITUDE yaw {HEADING:.3f} rad ({HEADING_DEG:g}°)",
            )  # fmt: skip
            wait_for(
                c, "LOCAL_POSITION_NED", lambda m: abs(m.z - ALT_Z) < 0.2, 10.0,
                f"LOCAL_POSITION_NED z within 0.2 m of {ALT_Z}",
            )  # fmt: skip

        # "forward" in the body frame, yaw kept at 60°: the stream switches at once (well
        # within offboard_loss_s), so the vehicle stays in OFFBOARD
        with FrameStreamer(
            c, 1, vel=(FORWARD_MPS, 0.0, 0.0), type_mask=VELOCITY_ONLY,
            frame=mav.MAV_FRAME_BODY_NED, yaw=HEADING,
        ):  # fmt: skip
            c.capture(1.5 / SPEED)  # the speed settles (1.5 s simulated)
            got = [r.msg for r in c.capture(3.0 / SPEED, "LOCAL_POSITION_NED")]  # 3 s
            hb = c.last("HEARTBEAT")
            att = c.last("ATTITUDE")
    assert hb is not None and hb.custom_mode == OFFBOARD, f"not in OFFBOARD: {hb}"
    assert att is not None and _angle(att.yaw, HEADING) < 0.02, f"heading lost: {att}"
    assert len(got) > 10, "no LOCAL_POSITION_NED while flying forward"
    dt = (got[-1].time_boot_ms - got[0].time_boot_ms) / 1e3
    v = np.array([(got[-1].x - got[0].x) / dt, (got[-1].y - got[0].y) / dt])
    expected = FORWARD_MPS * np.array([math.cos(HEADING), math.sin(HEADING)])
    assert np.linalg.norm(v - expected) < TOL_MPS, (
        f"body-frame forward {FORWARD_MPS} m/s at heading {HEADING_DEG:g}°: moved at "
        f"north {v[0]:.2f}, east {v[1]:.2f} m/s, expected north {expected[0]:.2f}, east "
        f"{expected[1]:.2f} (vehicles/px4/offboard.py _body_to_local: rotated by -yaw "
        "would give east < 0)"
    )
    mean_v = np.array([np.mean([m.vx for m in got]), np.mean([m.vy for m in got])])
    assert np.linalg.norm(mean_v - expected) < TOL_MPS, (
        f"LOCAL_POSITION_NED vx, vy {mean_v.round(2)}, expected {expected.round(2)}"
    )
    assert abs(got[-1].z - ALT_Z) < 0.3, f"altitude not held: z = {got[-1].z:.2f}"
