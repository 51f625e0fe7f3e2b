"""PX4-like autopilot behaviour of the served vehicles (`cosim serve`), as clients see it.

What MAVSDK, MAVProxy, QGroundControl and pymavlink scripts rely on (PX4's commander
and mavlink modules; docs/px4.md): identity (system id i + 1, component 1), HEARTBEAT
with PX4's custom_mode encoding, streams at per-link rates, COMMAND_LONG/COMMAND_INT
with exactly one COMMAND_ACK each, arming, PX4's modes (OFFBOARD, AUTO.LOITER/TAKEOFF/
LAND/RTL/MISSION, POSCTL) and the MAVLink standard modes, offboard setpoints with loss
failsafe, parameters, the mission protocol for missions, geofences and rally points,
AUTO.MISSION, PROTOCOL_VERSION, TIMESYNC. In parts, one subject each:

- `state`: what the layer knows per vehicle (arming, mode, owner, altitude, heading)
- `parameters`: PX4's parameters and the defaults the flight follows
- `modes`: mode transitions (PX4's mode numbers are `cosim.mavlink.px4modes`')
- `commands`: COMMAND_LONG / COMMAND_INT, one ACK each
- `offboard`: a client's setpoints
- `services`: parameters, MAVFTP refused; the routing of the other request messages
- `missions`, `mission_items`, `mission_transfer`: what is stored, what is accepted, the
  mission protocol (upload, download, clear)
- `mission_flight`, `fence`, `rally`: AUTO.MISSION, the geofence, RTL's destination
- `standard_modes`, `timesync`: AVAILABLE_MODES / CURRENT_MODE / PROTOCOL_VERSION,
  TIMESYNC / SYSTEM_TIME
- `flight`: the failsafe, own modes' setpoints, altitude; `Px4Dynamics`
- `telemetry`, `streams`, `geo`: what is streamed, when and on which link, positions
- `fleet`: `Px4Fleet`, the parts wired together

The names below are importable from `cosim.vehicles.px4` itself.
"""

from __future__ import annotations

from cosim.mavlink.px4modes import (
    MAIN_AUTO,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    SUB_LAND,
    SUB_LOITER,
    SUB_RTL,
    SUB_TAKEOFF,
    custom_mode,
    mode_name,
)
from cosim.vehicles.px4.commands import CAPABILITIES
from cosim.vehicles.px4.fleet import Px4Fleet
from cosim.vehicles.px4.flight import GRAVITY_MPS2, Px4Dynamics
from cosim.vehicles.px4.geo import EARTH_RADIUS_M
from cosim.vehicles.px4.parameters import (
    CLIMB_MPS,
    DESCENT_MPS,
    DISARM_AFTER_LAND_S,
    LAND_MPS,
    PARAMS,
    TAKEOFF_ALT_M,
)
from cosim.vehicles.px4.services import FTP_FILE_NOT_FOUND, FTP_NAK, FTP_OPENS, FTP_UNKNOWN_COMMAND
from cosim.vehicles.px4.state import ACK, CLIENT, COMPANION, SELF, ClientSetpoint, Reply
from cosim.vehicles.px4.streams import (
    DEFAULT_HZ,
    GCS_MAX_HZ,
    KINDS,
    MSG_ID,
    STREAMED,
    StreamBatch,
)
from cosim.vehicles.px4.telemetry import SENSORS

__all__ = [
    "ACK",
    "CAPABILITIES",
    "CLIENT",
    "CLIMB_MPS",
    "COMPANION",
    "DEFAULT_HZ",
    "DESCENT_MPS",
    "DISARM_AFTER_LAND_S",
    "EARTH_RADIUS_M",
    "FTP_FILE_NOT_FOUND",
    "FTP_NAK",
    "FTP_OPENS",
    "FTP_UNKNOWN_COMMAND",
    "GCS_MAX_HZ",
    "GRAVITY_MPS2",
    "KINDS",
    "LAND_MPS",
    "MAIN_AUTO",
    "MAIN_OFFBOARD",
    "MAIN_POSCTL",
    "MSG_ID",
    "PARAMS",
    "SELF",
    "SENSORS",
    "STREAMED",
    "SUB_LAND",
    "SUB_LOITER",
    "SUB_RTL",
    "SUB_TAKEOFF",
    "TAKEOFF_ALT_M",
    "ClientSetpoint",
    "Px4Dynamics",
    "Px4Fleet",
    "Reply",
    "StreamBatch",
    "custom_mode",
    "mode_name",
]
