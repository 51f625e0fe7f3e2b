"""Fly MAP 7 of a running `cosim serve paper` to a point, then hand it back to its controller."""

import sys
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.offboard import Offboard, PositionNedYaw

with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
    sdk.add_any_connection(sys.argv[1] if sys.argv[1:] else "udpin://127.0.0.1:14547")  # Q + 7
    offboard = Offboard(drone := sdk.first_autopilot(10.0))  # MAP 7: system id 8, component 1
    offboard.set_position_ned(PositionNedYaw(30.0, -20.0, -15.0, 0.0))  # N, E, D [m], yaw [°]
    offboard.start()  # a setpoint stream: MAP 7 leaves its controller, this script flies it
    time.sleep(8.0)
    offboard.stop()  # hold; once the stream has timed out, OFFBOARD hands it back to the swarm
    time.sleep(1.5)
    back = '{"target_system": 8, "target_component": 1, "command": 176, "param1": 1, "param2": 6}'
    MavlinkDirect(drone).send_command(MavlinkMessage("COMMAND_LONG", fields_json=back))
