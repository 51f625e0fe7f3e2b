"""The MAVLink vocabulary of the swarm, in one place: codecs, ids, names, field layouts.

Every message the simulator speaks has exactly one `BatchCodec` here, every system or
component id and every wire name one constant, and every compiled packer or reader
takes its message's byte offsets as a NamedTuple made from the codec (`*_AT`, passed
as a one-row record), so fields are read by name.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.core.jit import record
from cosim.mavlink.codec import BatchCodec
from cosim.mavlink.px4modes import ACC_BITS as ACC_BITS
from cosim.mavlink.px4modes import FORCE_BIT as FORCE_BIT
from cosim.mavlink.px4modes import POS_BITS as POS_BITS
from cosim.mavlink.px4modes import SETPOINT_TYPE_MASK as SETPOINT_TYPE_MASK
from cosim.mavlink.px4modes import VEL_BITS as VEL_BITS

# ----------------------------------------------------------------------------- identities

AUTOPILOT_COMPID = 1  # what MAVSDK treats as the autopilot (MAV_COMP_ID_AUTOPILOT1)
COMPANION_COMPID = mav.MAV_COMP_ID_ONBOARD_COMPUTER  # 191: each MAP's controller
GCS_SYSID, GCS_COMPID = 255, 190  # the ground station (cluster centres)
MAX_SYSID = 254  # system ids 1–254 per MAVLink network
EVERY_NETWORK = -1  # the owner of a frame sent on every network (the ground station's)


# MAPs are grouped into MAVLink networks of MAX_SYSID system ids each, as a deployment
# would give each group its own radio channel and GCS link: MAP i is system
# sysid_of(i) on network network_of(i), and (network, sysid) names it exactly.


def sysid_of(index: np.ndarray | int) -> np.ndarray | int:
    """MAVLink system id of MAP `index` within its network: 1–254 (repeats across
    networks; `network_of` says which one)."""
    return np.asarray(index) % MAX_SYSID + 1


def network_of(index: np.ndarray | int) -> np.ndarray | int:
    """The MAVLink network (0, 1, …: one tlog each) of MAP `index`; EVERY_NETWORK (−1, a
    frame of every network, e.g. the ground station's) stays itself."""
    index = np.asarray(index)
    return np.where(index < 0, EVERY_NETWORK, index // MAX_SYSID)


def map_index(network: np.ndarray | int, sysid: np.ndarray | int) -> np.ndarray | int:
    """The MAP of system id `sysid` (1–254) on `network`: the inverse of
    (`network_of`, `sysid_of`)."""
    return np.asarray(network) * MAX_SYSID + np.asarray(sysid) - 1


def networks_for(n_maps: int) -> int:
    """How many networks `n_maps` MAPs need (1 for up to 254)."""
    return max(1, -(-int(n_maps) // MAX_SYSID))


# ----------------------------------------------------------------------------- codecs

SETPOINT = BatchCodec(mav.MAVLink_set_position_target_local_ned_message)
LOCAL_POSITION = BatchCodec(mav.MAVLink_local_position_ned_message)
HEARTBEAT = BatchCodec(mav.MAVLink_heartbeat_message)
DEBUG_ARRAY = BatchCodec(mav.MAVLink_debug_float_array_message)

# ----------------------------------------------------------------------------- wire names

BEACON_NAME = b"BEACON"  # DEBUG_FLOAT_ARRAY: array_id = MAP id, data = x, y, vx, vy, N_u
CENTERS_NAME = b"CENTERS"  # DEBUG_FLOAT_ARRAY from the GCS: array_id = K, data = x0, y0, …
RX_NAME = b"RXCOUNT"  # DEBUG_FLOAT_ARRAY: array_id = receiving MAP, data = (sender, count)…
NAME_LEN = 10  # DEBUG_FLOAT_ARRAY.name: char[10], NUL-padded
DEBUG_FLOATS = 58  # DEBUG_FLOAT_ARRAY.data: float[58]
RX_PAIRS = DEBUG_FLOATS // 2  # (sender, count) pairs per RXCOUNT frame
MAX_CENTERS = DEBUG_FLOATS // 2  # (x, y) centres per CENTERS frame


def name10(name: bytes) -> np.ndarray:
    """A wire name as the 10 NUL-padded bytes compiled readers compare against."""
    return np.frombuffer(name.ljust(NAME_LEN, b"\0"), dtype=np.uint8)


# ----------------------------------------------------------------------------- setpoints
# The type_mask words and bits (SETPOINT_TYPE_MASK, the controllers' 0xC00; FORCE_BIT;
# POS_BITS, VEL_BITS, ACC_BITS) are `cosim.mavlink.px4modes`', imported above for the
# modules that read them from here.

# ----------------------------------------------------------------------------- heartbeats

#: HEARTBEAT of a flying, guided quadrotor with a generic autopilot.
VEHICLE_HEARTBEAT = {
    "type": mav.MAV_TYPE_QUADROTOR,
    "autopilot": mav.MAV_AUTOPILOT_GENERIC,
    "base_mode": mav.MAV_MODE_FLAG_GUIDED_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED,
    "custom_mode": 0,
    "system_status": mav.MAV_STATE_ACTIVE,
    "mavlink_version": 3,
}
#: HEARTBEAT of a MAP's companion computer.
COMPANION_HEARTBEAT = {
    "type": mav.MAV_TYPE_ONBOARD_CONTROLLER,
    "autopilot": mav.MAV_AUTOPILOT_INVALID,
    "base_mode": 0,
    "custom_mode": 0,
    "system_status": mav.MAV_STATE_ACTIVE,
    "mavlink_version": 3,
}

# ----------------------------------------------------------------------------- layouts


class SetpointLayout(NamedTuple):
    """Byte offsets in a SET_POSITION_TARGET_LOCAL_NED frame of the fields we use."""

    time_boot_ms: int
    target_system: int
    target_component: int
    coordinate_frame: int
    type_mask: int
    x: int
    y: int
    z: int
    vx: int
    vy: int
    afx: int
    afy: int


class LocalPositionLayout(NamedTuple):
    """Byte offsets in a LOCAL_POSITION_NED frame of the fields we use."""

    time_boot_ms: int
    x: int
    y: int
    z: int
    vx: int
    vy: int


class DebugArrayLayout(NamedTuple):
    """Byte offsets in a DEBUG_FLOAT_ARRAY frame (beacons, centres, RX reports)."""

    time_usec: int
    array_id: int
    name: int
    data: int


#: the layouts as compiled loops take them: one-row records (`core.jit.record`), at[0].x …
SETPOINT_AT = record(SETPOINT.layout(SetpointLayout))
LOCAL_POSITION_AT = record(LOCAL_POSITION.layout(LocalPositionLayout))
DEBUG_ARRAY_AT = record(DEBUG_ARRAY.layout(DebugArrayLayout))
