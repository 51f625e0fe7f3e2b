"""Fly a three-waypoint mission on `cosim serve single`; print its progress as it flies."""

import sys
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
from mavsdk.plugins.telemetry import Telemetry

with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
    sdk.add_any_connection(sys.argv[1] if sys.argv[1:] else "udpin://127.0.0.1:14540")
    drone = sdk.first_autopilot(10.0)  # vehicle 0: system id 1
    mission, telemetry = Mission(drone), Telemetry(drone)
    while not telemetry.health().is_home_position_ok:  # HOME_POSITION streams at 0.5 Hz
        time.sleep(0.1)
    home = telemetry.home()
    legs = [(0.0003, 0.0), (0.0003, 0.0004), (0.0, 0.0004)]  # [deg] from home: 33 m, 30 m, 33 m
    mission.upload_mission(MissionPlan([  # 15 m above home, 6 m/s, stop at each within 2 m
        MissionItem(home.latitude_deg + dlat, home.longitude_deg + dlon, 15.0, 6.0, False,
                    acceptance_radius_m=2.0) for dlat, dlon in legs]))  # fmt: skip
    Action(drone).arm()
    mission.start_mission()  # AUTO.MISSION: on the ground it takes off first, as PX4
    while not mission.is_mission_finished():
        progress, p = mission.mission_progress(), telemetry.position_velocity_ned().position
        print(f"item {progress.current}/{progress.total}: N {p.north_m:5.1f} E {p.east_m:5.1f} m")
        time.sleep(1.0)
