"""PX4's parameters as the served vehicles expose them, and the PX4 defaults they fly by.

Names and defaults are PX4's: what PARAM_REQUEST_LIST lists and PARAM_SET may change
(`cosim.vehicles.px4.services`), and the climb, descent and landing figures of the
flight (`cosim.vehicles.px4.flight`) that PX4 exposes as parameters of its own.
"""

from __future__ import annotations

import numpy as np

TAKEOFF_ALT_M = 2.5  # PX4 MIS_TAKEOFF_ALT
CLIMB_MPS, DESCENT_MPS, LAND_MPS = 3.0, 1.0, 0.7  # PX4 MPC_Z_VEL_MAX_UP/DN, MPC_LAND_SPEED
DISARM_AFTER_LAND_S = 2.0  # PX4 COM_DISARM_LAND
FORCE_DISARM = 21196.0  # ARM_DISARM param2: disarm even in flight
#: the parameters a vehicle exposes (PX4 names and defaults; MAV_SYS_ID and
#: COM_OF_LOSS_T are filled in per vehicle and from the scenario)
PARAMS = {
    "MAV_SYS_ID": 1.0,
    "COM_OF_LOSS_T": 1.0,
    "MIS_TAKEOFF_ALT": TAKEOFF_ALT_M,
    "RTL_RETURN_ALT": 30.0,
    "MPC_XY_VEL_MAX": 12.0,
    "NAV_RCL_ACT": 0.0,
    "NAV_ACC_RAD": 10.0,  # a waypoint's default acceptance radius [m]
    "NAV_MC_ALT_RAD": 0.8,  # ... and its altitude acceptance [m]
    "MPC_XY_CRUISE": 5.0,  # the mission's horizontal speed [m/s] (DO_CHANGE_SPEED sets it)
    "GF_ACTION": 2.0,  # geofence breach: 0 none, 1 warn, 2 hold, 3 return, 4 terminate, 5 land
}
PARAM_NAMES = list(PARAMS)
READ_ONLY = ("MAV_SYS_ID",)  # the id stays i + 1


def initial_values(sysids: np.ndarray, offboard_loss_s: float) -> list[dict[str, float]]:
    """Each vehicle's parameter values at the start: PX4's defaults, its own system id
    and the scenario's offboard loss timeout."""
    return [{**PARAMS, "MAV_SYS_ID": float(s), "COM_OF_LOSS_T": offboard_loss_s} for s in sysids]
