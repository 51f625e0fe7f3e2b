"""FleetEndpoint, the vehicles' MAVLink side: setpoints in (type_mask, refusals),
telemetry and heartbeats out. Frames are built and parsed by pymavlink, the oracle."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink import px4modes
from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.messages import sysid_of
from cosim.vehicles.endpoint import FleetEndpoint

# type_mask bits (a set bit means IGNORE), written out from the MAVLink definition
PX, PY, PZ = 1, 2, 4
VX, VY, VZ = 8, 16, 32
AX, AY, AZ = 64, 128, 256
FORCE, YAW, YAW_RATE = 512, 1024, 2048
POS, VEL, ACC = PX | PY | PZ, VX | VY | VZ, AX | AY | AZ
CONTROLLER = YAW | YAW_RATE  # what the MAP controllers send: CONTROLLER

COMPANION = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
H = 20.0


def setpoint_frame(
    src_sysid: int,
    target_system: int,
    type_mask: int,
    *,
    t_ms: int = 1230,
    target_component: int = 1,
    frame: int = mav.MAV_FRAME_LOCAL_NED,
    pos=(12.5, -3.25, -H),
    vel=(0.75, -1.5, 0.0),
    acc=(0.125, 2.5, 0.0),
    yaw=0.0,
    yaw_rate=0.0,
) -> bytes:
    """One SET_POSITION_TARGET_LOCAL_NED frame, packed by pymavlink."""
    link = mav.MAVLink(None, srcSystem=src_sysid, srcComponent=COMPANION)
    msg = link.set_position_target_local_ned_encode(
        t_ms, target_system, target_component, frame, type_mask,
        *pos, *vel, *acc, yaw, yaw_rate,
    )  # fmt: skip
    return msg.pack(link)


def snapshot(ep: FleetEndpoint) -> dict[str, np.ndarray]:
    sp = ep.setpoints
    return {
        k: getattr(sp, k).copy()
        for k in ("pos", "vel", "acc", "use_pos", "use_vel", "use_acc", "t_target_s")
    }


def assert_same(a: dict, b: dict) -> None:
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


# --- identities -------------------------------------------------------------------------


def test_sysids_are_1_to_254():
    assert [int(sysid_of(i)) for i in (0, 1, 252, 253, 254, 255)] == [1, 2, 253, 254, 1, 2]
    ep = FleetEndpoint(300, H)
    assert ep.sysids.min() == 1 and ep.sysids.max() == 254


# --- type_mask --------------------------------------------------------------------------

T, F = True, False
MASK_CASES = {
    # name: (type_mask, use_pos(x, y), use_vel(x, y), use_acc(x, y))
    "position only (0xDF8)": (VEL | ACC | YAW | YAW_RATE, (T, T), (F, F), (F, F)),
    "MAVSDK position (0x9F8)": (0x9F8, (T, T), (F, F), (F, F)),
    "velocity only": (POS | ACC | YAW | YAW_RATE, (F, F), (T, T), (F, F)),
    "MAVSDK velocity (0x9C7)": (0x9C7, (F, F), (T, T), (F, F)),
    "acceleration only": (POS | VEL | YAW | YAW_RATE, (F, F), (F, F), (T, T)),
    "controller's pos+vel+acc (0xC00)": (0xC00, (T, T), (T, T), (T, T)),
    "everything used (0)": (0, (T, T), (T, T), (T, T)),
    "position + velocity": (ACC | YAW | YAW_RATE, (T, T), (T, T), (F, F)),
    "per axis: x position, y velocity": (PY | VX | ACC, (T, F), (F, T), (F, F)),
    "z bits do not matter": (PZ | VZ | AZ, (T, T), (T, T), (T, T)),
}


def test_type_mask_words_are_mavlinks():
    """The shared type_mask bits and the controllers' word, against the MAVLink enum."""
    bit = {name: getattr(mav, f"POSITION_TARGET_TYPEMASK_{name}_IGNORE") for name in
           ("X", "Y", "Z", "VX", "VY", "VZ", "AX", "AY", "AZ", "YAW", "YAW_RATE")}  # fmt: skip
    assert (
        (bit["X"], bit["Y"], bit["Z"]),
        (bit["VX"], bit["VY"], bit["VZ"]),
        (bit["AX"], bit["AY"], bit["AZ"]),
    ) == px4modes.AXIS_BITS
    assert px4modes.FORCE_BIT == mav.POSITION_TARGET_TYPEMASK_FORCE_SET == FORCE
    assert (bit["YAW"], bit["YAW_RATE"]) == (px4modes.YAW_BIT, px4modes.YAW_RATE_BIT)
    assert px4modes.SETPOINT_TYPE_MASK == CONTROLLER == 0xC00


@pytest.mark.parametrize("case", list(MASK_CASES), ids=list(MASK_CASES))
def test_type_mask_sets_the_used_fields(case):
    mask, use_pos, use_vel, use_acc = MASK_CASES[case]
    ep = FleetEndpoint(4, H)
    vehicle = 2
    frame = setpoint_frame(int(sysid_of(vehicle)), int(sysid_of(vehicle)), mask)
    ok = ep.receive_setpoints(FrameBatch.from_frames([frame]), np.array([vehicle]), 1.0)
    assert ok.tolist() == [True]
    sp = ep.setpoints
    assert tuple(sp.use_pos[vehicle]) == use_pos
    assert tuple(sp.use_vel[vehicle]) == use_vel
    assert tuple(sp.use_acc[vehicle]) == use_acc
    # the values are carried whatever the mask (the dynamics decide what to use)
    np.testing.assert_array_equal(sp.pos[vehicle], [12.5, -3.25])
    np.testing.assert_array_equal(sp.vel[vehicle], [0.75, -1.5])
    np.testing.assert_array_equal(sp.acc[vehicle], [0.125, 2.5])
    assert sp.t_target_s[vehicle] == pytest.approx(1.23, abs=1e-12)
    # the other vehicles keep their (empty) setpoints
    others = [i for i in range(4) if i != vehicle]
    assert not sp.use_pos[others].any() and not sp.use_vel[others].any()
    assert not sp.use_acc[others].any()
    assert ep.counters["setpoints_accepted"] == 1 and ep.counters["setpoints_refused"] == 0


def test_values_are_float32_of_the_wire():
    ep = FleetEndpoint(1, H)
    x, vy, ay = 0.1, 1.0 / 3.0, -2.0 / 7.0
    frame = setpoint_frame(
        1, 1, CONTROLLER, pos=(x, -7.7, -H), vel=(0.2, vy, 0.0), acc=(0.3, ay, 0.0)
    )
    ep.receive_setpoints(FrameBatch.from_frames([frame]), np.array([0]), 0.0)
    sp = ep.setpoints
    f32 = np.float32
    assert sp.pos[0].tolist() == [float(f32(x)), float(f32(-7.7))]
    assert sp.vel[0].tolist() == [float(f32(0.2)), float(f32(vy))]
    assert sp.acc[0].tolist() == [float(f32(0.3)), float(f32(ay))]


def test_batch_of_mixed_lengths_goes_to_the_right_vehicles():
    """Frames of different payload lengths (zero tails truncated) and targets in one batch."""
    ep = FleetEndpoint(5, H)
    link = np.array([4, 0, 3, 2])
    frames = [
        setpoint_frame(5, 5, 0xDF8, pos=(1.0, 2.0, -H), vel=(0, 0, 0), acc=(0, 0, 0)),
        setpoint_frame(1, 1, CONTROLLER, pos=(-4.0, 8.0, -H), yaw_rate=0.5),
        setpoint_frame(4, 0, 0xC3F, acc=(-1.0, 0.5, 0.0)),  # target 0: broadcast, accepted
        # MAV_FRAME_GLOBAL (0) and component 0: the zero tail is truncated; refused (frame)
        setpoint_frame(3, 3, CONTROLLER, frame=mav.MAV_FRAME_GLOBAL, target_component=0),
    ]
    assert len({len(f) for f in frames}) > 1  # really mixed lengths
    ok = ep.receive_setpoints(FrameBatch.from_frames(frames), link, 0.0)
    assert ok.tolist() == [True, True, True, False]
    sp = ep.setpoints
    np.testing.assert_array_equal(sp.pos[4], [1.0, 2.0])
    np.testing.assert_array_equal(sp.pos[0], [-4.0, 8.0])
    np.testing.assert_array_equal(sp.acc[3], [-1.0, 0.5])
    assert sp.use_pos[4].all() and not sp.use_vel[4].any()
    assert sp.use_acc[0].all() and sp.use_acc[3].all() and not sp.use_pos[3].any()
    assert not sp.use_pos[[1, 2]].any() and not sp.use_acc[[1, 2]].any()
    assert ep.counters["refused: frame other than MAV_FRAME_LOCAL_NED"] == 1


# --- refusals ---------------------------------------------------------------------------


def _heartbeat_frame(sysid: int) -> bytes:
    link = mav.MAVLink(None, srcSystem=sysid, srcComponent=COMPANION)
    return link.heartbeat_encode(mav.MAV_TYPE_ONBOARD_CONTROLLER, 0, 0, 0, 0).pack(link)


def _flip(frame: bytes, byte: int, bit: int = 0) -> bytes:
    b = bytearray(frame)
    b[byte] ^= 1 << bit
    return bytes(b)


VEHICLE = 1
SYS = int(sysid_of(VEHICLE))
GOOD = setpoint_frame(SYS, SYS, CONTROLLER, pos=(-30.0, 40.0, -H), vel=(1.0, 1.0, 0.0))
REFUSED = {
    "force bit 512": (
        setpoint_frame(SYS, SYS, CONTROLLER | FORCE),
        "force setpoint (type_mask 512)",
    ),
    "force, position only": (
        setpoint_frame(SYS, SYS, 0xDF8 | FORCE),
        "force setpoint (type_mask 512)",
    ),
    "MAV_FRAME_BODY_NED": (
        setpoint_frame(SYS, SYS, CONTROLLER, frame=mav.MAV_FRAME_BODY_NED),
        "frame other than MAV_FRAME_LOCAL_NED",
    ),
    "MAV_FRAME_LOCAL_OFFSET_NED": (
        setpoint_frame(SYS, SYS, CONTROLLER, frame=mav.MAV_FRAME_LOCAL_OFFSET_NED),
        "frame other than MAV_FRAME_LOCAL_NED",
    ),
    "wrong target system": (setpoint_frame(SYS, SYS + 1, CONTROLLER), "wrong target system"),
    "wrong target component": (
        setpoint_frame(SYS, SYS, CONTROLLER, target_component=2),
        "wrong target component",
    ),
    "corrupted CRC byte": (
        _flip(setpoint_frame(SYS, SYS, CONTROLLER), -1, 3),
        "bad frame or checksum",
    ),
    "corrupted payload bit": (
        _flip(setpoint_frame(SYS, SYS, CONTROLLER), 20, 6),
        "bad frame or checksum",
    ),
    "truncated frame": (setpoint_frame(SYS, SYS, CONTROLLER)[:-3], "bad frame or checksum"),
    "not a setpoint (HEARTBEAT)": (_heartbeat_frame(SYS), "bad frame or checksum"),
}


@pytest.mark.parametrize("case", list(REFUSED), ids=list(REFUSED))
def test_refused_setpoint_is_counted_and_changes_nothing(case):
    frame, reason = REFUSED[case]
    ep = FleetEndpoint(3, H)
    link = np.array([VEHICLE])
    assert ep.receive_setpoints(FrameBatch.from_frames([GOOD]), link, 0.5).tolist() == [True]
    before = snapshot(ep)
    ok = ep.receive_setpoints(FrameBatch.from_frames([frame]), link, 0.6)
    assert ok.tolist() == [False]
    assert_same(before, snapshot(ep))
    assert ep.counters["setpoints_refused"] == 1
    assert ep.counters[f"refused: {reason}"] == 1
    assert ep.counters["setpoints_accepted"] == 1
    assert ep.counters["setpoint_frames"] == 2
    assert ep.refusals == [{"t_s": 0.6, "kind": "refused", "reason": reason, "vehicles": [VEHICLE]}]


def test_refusal_in_a_batch_leaves_the_other_vehicles_served():
    ep = FleetEndpoint(3, H)
    frames = [
        setpoint_frame(1, 1, CONTROLLER, pos=(5.0, 6.0, -H)),
        setpoint_frame(2, 2, CONTROLLER | FORCE, pos=(50.0, 60.0, -H)),
        setpoint_frame(3, 3, 0xDF8, pos=(-5.0, -6.0, -H), frame=mav.MAV_FRAME_BODY_NED),
    ]
    ok = ep.receive_setpoints(FrameBatch.from_frames(frames), np.array([0, 1, 2]), 2.0)
    assert ok.tolist() == [True, False, False]
    sp = ep.setpoints
    np.testing.assert_array_equal(sp.pos[0], [5.0, 6.0])
    np.testing.assert_array_equal(sp.pos[1:], 0.0)
    assert not sp.use_pos[1:].any() and not sp.use_vel[1:].any() and not sp.use_acc[1:].any()
    assert ep.counters["setpoints_refused"] == 2
    assert sorted(r["reason"] for r in ep.refusals) == [
        "force setpoint (type_mask 512)",
        "frame other than MAV_FRAME_LOCAL_NED",
    ]


def test_frame_to_another_vehicles_link_is_refused():
    """A setpoint addressed to vehicle 2 arriving on vehicle 0's link is not applied."""
    ep = FleetEndpoint(3, H)
    frame = setpoint_frame(3, 3, CONTROLLER)
    ok = ep.receive_setpoints(FrameBatch.from_frames([frame]), np.array([0]), 0.0)
    assert ok.tolist() == [False]
    assert not ep.setpoints.use_pos.any()
    assert ep.counters["refused: wrong target system"] == 1


# --- telemetry and heartbeat ------------------------------------------------------------


def _parse(batch: FrameBatch) -> list:
    parser = mav.MAVLink(None)
    out = []
    for frame in batch.frames():
        msgs = parser.parse_buffer(frame)
        assert msgs is not None and len(msgs) == 1
        out.append(msgs[0])
    return out


def test_telemetry_is_local_position_ned_per_vehicle():
    rng = np.random.default_rng(5)
    n = 6
    q, p = rng.uniform(-100, 100, (n, 2)), rng.uniform(-3, 3, (n, 2))
    ep = FleetEndpoint(n, H)
    idx = np.array([0, 2, 5])
    msgs = _parse(ep.telemetry(q, p, idx, 4321))
    assert [m.get_type() for m in msgs] == ["LOCAL_POSITION_NED"] * 3
    for m, i in zip(msgs, idx, strict=True):
        assert m.get_srcSystem() == i + 1 and m.get_srcComponent() == 1
        assert m.time_boot_ms == 4321
        assert (m.x, m.y) == (float(np.float32(q[i, 0])), float(np.float32(q[i, 1])))
        assert (m.vx, m.vy) == (float(np.float32(p[i, 0])), float(np.float32(p[i, 1])))
        assert m.z == -H and m.vz == 0.0
    assert ep.counters["telemetry_frames"] == 3


def test_heartbeat_fields_and_per_vehicle_sequence():
    ep = FleetEndpoint(3, H)
    q = p = np.zeros((3, 2))
    hb = _parse(ep.heartbeat(np.array([0, 1, 2])))
    for m, i in zip(hb, range(3), strict=True):
        assert m.get_type() == "HEARTBEAT"
        assert m.get_srcSystem() == i + 1 and m.get_srcComponent() == 1
        assert m.type == mav.MAV_TYPE_QUADROTOR
        assert m.base_mode & mav.MAV_MODE_FLAG_GUIDED_ENABLED
        assert m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert m.system_status == mav.MAV_STATE_ACTIVE
        assert m.get_seq() == 0
    # the sequence number counts per vehicle across message types
    tel = _parse(ep.telemetry(q, p, np.array([1]), 0))
    assert tel[0].get_seq() == 1
    hb2 = _parse(ep.heartbeat(np.array([0, 1])))
    assert [m.get_seq() for m in hb2] == [1, 2]


# --- transport and mixed batches -------------------------------------------------------


def _pymavlink_frame(build, sysid: int, compid: int) -> bytes:
    link = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return build(link).pack(link)


def test_mixed_batch_from_companions_is_split_by_message():
    """A setpoint, a companion heartbeat and a stray LOCAL_POSITION_NED on the downlink:
    the setpoint is applied, the heartbeat counted, the telemetry refused by msgid."""
    from cosim.vehicles.transport import MemoryTransport

    ep = FleetEndpoint(3, 20.0)
    setpoint = _pymavlink_frame(
        lambda m: m.set_position_target_local_ned_encode(
            500,
            2,
            1,
            mav.MAV_FRAME_LOCAL_NED,
            CONTROLLER,
            1.0,
            2.0,
            -20.0,
            0.1,
            0.2,
            0.0,
            0.5,
            -0.5,
            0.0,
            0.0,
            0.0,
        ),
        1,
        191,
    )
    heartbeat = _pymavlink_frame(
        lambda m: m.heartbeat_encode(
            mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE
        ),
        1,
        191,
    )
    stray = _pymavlink_frame(
        lambda m: m.local_position_ned_encode(0, 1.0, 1.0, -20.0, 0.0, 0.0, 0.0), 1, 191
    )
    seen: list[int] = []
    downlink = MemoryTransport(
        lambda b, link: ep.receive(b, link, 0.5), [lambda b: seen.append(len(b))]
    )
    downlink.send(FrameBatch.from_frames([heartbeat, setpoint, stray]), np.array([0, 1, 2]))
    assert seen == [3]
    assert ep.counters["companion_heartbeats"] == 1
    assert ep.counters["setpoints_accepted"] == 1
    assert ep.setpoints.acc[1].tolist() == [0.5, -0.5]
    assert ep.counters["refused: unsupported message id 32"] == 1
    assert ep.refusals[-1]["vehicles"] == [2]
    downlink.send(FrameBatch.from_frames([]), np.zeros(0, dtype=np.intp))  # nothing to send
    assert seen == [3] and downlink.frames == 3
