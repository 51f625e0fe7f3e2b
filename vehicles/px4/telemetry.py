"""What each message a served vehicle streams says: its fields, batched over vehicles.

One function per streamed message (`FIELDS`), each reading the PX4 state and the
horizontal state (q, p) of vehicles ids at time t_s; `cosim.vehicles.px4.streams`
decides when each is due and packs it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.px4modes import MAIN_AUTO, SUB_LAND, SUB_TAKEOFF
from cosim.vehicles.px4.geo import latlon
from cosim.vehicles.px4.mission_flight import mission_current
from cosim.vehicles.px4.missions import FENCE
from cosim.vehicles.px4.standard_modes import current_mode
from cosim.vehicles.px4.state import Px4State
from cosim.vehicles.px4.timesync import system_time

SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_PREARM_CHECK
)
GEOFENCE = mav.MAV_SYS_STATUS_GEOFENCE
BATTERY_MV = 16000  # a 4S pack, charged
BATTERY_PERCENT = 80
NO_CELL = 65535  # BATTERY_STATUS.voltages: cell not present
Fields = dict[str, object]


def _ms(t_s: float) -> int:
    """Seconds as the integer milliseconds of time_boot_ms."""
    return round(t_s * 1e3)


def _us(t_s: float) -> int:
    """Seconds as the integer microseconds of time_usec."""
    return round(t_s * 1e6)


def _alt_mm(s: Px4State, z_m: np.ndarray) -> np.ndarray:
    """Altitude AMSL [mm] of NED z (down) above the scenario's home altitude."""
    return np.rint((s.params.home_alt_m - z_m) * 1e3).astype(np.int64)


def _cm(v: np.ndarray) -> np.ndarray:
    """Metres (per second) as integer centimetres (per second)."""
    return np.rint(v * 100).astype(np.int64)


def heartbeat(s: Px4State, ids: np.ndarray, q, p, t_s: float) -> Fields:
    """PX4's HEARTBEAT: quadrotor, armed flag, custom_mode of its mode."""
    armed = np.where(s.armed[ids], mav.MAV_MODE_FLAG_SAFETY_ARMED, 0)
    return {
        "type": mav.MAV_TYPE_QUADROTOR,
        "autopilot": mav.MAV_AUTOPILOT_PX4,
        "base_mode": mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | armed,
        "custom_mode": s.custom_modes()[ids],
        "system_status": np.where(s.armed[ids], mav.MAV_STATE_ACTIVE, mav.MAV_STATE_STANDBY),
        "mavlink_version": 3,
    }


def local_position(s: Px4State, ids: np.ndarray, q, p, t_s: float) -> Fields:
    """LOCAL_POSITION_NED: the horizontal state and the layer's altitude."""
    return {
        "time_boot_ms": _ms(t_s),
        "x": q[ids, 0],
        "y": q[ids, 1],
        "z": s.z_m[ids],
        "vx": p[ids, 0],
        "vy": p[ids, 1],
        "vz": s.vz_mps[ids],
    }


def attitude(s: Px4State, ids: np.ndarray, q, p, t_s: float) -> Fields:
    """ATTITUDE: level, the heading as yaw."""
    return {"time_boot_ms": _ms(t_s), "yaw": s.yaw_rad[ids]}


def global_position(s: Px4State, ids: np.ndarray, q, p, t_s: float) -> Fields:
    """GLOBAL_POSITION_INT: latitude, longitude, altitudes, velocity, heading."""
    z = s.z_m[ids]
    lat, lon = latlon(s.params, q[ids, 0], q[ids, 1])
    return {
        "time_boot_ms": _ms(t_s),
        "lat": lat,
        "lon": lon,
        "alt": _alt_mm(s, z),
        "relative_alt": np.rint(-z * 1e3).astype(np.int64),
        "vx": _cm(p[ids, 0]),
        "vy": _cm(p[ids, 1]),
        "vz": _cm(s.vz_mps[ids]),
        "hdg": np.rint(np.degrees(s.yaw_rad[ids]) % 360 * 100).astype(np.int64),
    }


def sys_status(s: Px4State, ids: np.ndarray, q, p, t_s: float) -> Fields:
    """SYS_STATUS: every sensor present and healthy, a charged battery; the geofence bit
    present and enabled with a fence, healthy unless the vehicle is outside it, and so
    healthy without one (MAVProxy reads only this bit and says "fence breach" whenever
    its health is clear; PX4 sets it in no mask, so MAVProxy says that of every PX4)."""
    fenced = s.missions.counts[FENCE][ids] > 0
    fence_bit = np.where(fenced, GEOFENCE, 0)
    healthy = np.where(s.fences.outside[ids], 0, GEOFENCE)
    return {
        "onboard_control_sensors_present": SENSORS | fence_bit,
        "onboard_control_sensors_enabled": SENSORS | fence_bit,
        "onboard_control_sensors_health": SENSORS | healthy,
        "load": 200,
        "voltage_battery": BATTERY_MV,
        "current_battery": -1,
        "battery_remaining": BATTERY_PERCENT,
    }


def extended_sys_state(s: Px4State, ids: np.ndarray, q, p, t_s: float) -> Fields:
    """EXTENDED_SYS_STATE: on the ground, taking off, in the air or landing."""
    in_air = s.in_air[ids]
    auto = s.main[ids] == MAIN_AUTO
    state = np.where(in_air, mav.MAV_LANDED_STATE_IN_AIR, mav.MAV_LANDED_STATE_ON_GROUND)
    state = np.where(auto & (s.sub[ids] == SUB_TAKEOFF), mav.MAV_LANDED_STATE_TAKEOFF, state)
    landing = auto & (s.sub[ids] == SUB_LAND) & in_air
    state = np.where(landing, mav.MAV_LANDED_STATE_LANDING, state)
    return {"vtol_state": 0, "landed_state": state}


def gps_raw(s: Px4State, ids: np.ndarray, q, p, t_s: float) -> Fields:
    """GPS_RAW_INT: a 3D fix at the vehicle's position, its ground speed."""
    lat, lon = latlon(s.params, q[ids, 0], q[ids, 1])
    return {
        "time_usec": _us(t_s),
        "fix_type": mav.GPS_FIX_TYPE_3D_FIX,
        "lat": lat,
        "lon": lon,
        "alt": _alt_mm(s, s.z_m[ids]),
        "eph": 80,
        "epv": 120,
        "vel": _cm(np.hypot(p[ids, 0], p[ids, 1])),
        "cog": 65535,
        "satellites_visible": 14,
    }


def home_position(s: Px4State, ids: np.ndarray, q, p, t_s: float) -> Fields:
    """HOME_POSITION: where each vehicle armed (the start until then)."""
    hx, hy = s.home_xy[ids, 0], s.home_xy[ids, 1]
    hlat, hlon = latlon(s.params, hx, hy)
    quat = np.zeros((len(ids), 4), dtype=np.float32)
    quat[:, 0] = 1.0
    return {
        "latitude": hlat,
        "longitude": hlon,
        "altitude": round(s.params.home_alt_m * 1e3),
        "x": hx,
        "y": hy,
        "z": 0.0,
        "q": quat,
        "time_usec": _us(t_s),
    }


def battery_status(s: Px4State, ids: np.ndarray, q, p, t_s: float) -> Fields:
    """BATTERY_STATUS: one LiPo pack, charged."""
    volts = np.full((len(ids), 10), NO_CELL, dtype=np.uint16)
    volts[:, 0] = BATTERY_MV
    return {
        "id": 0,
        "battery_function": mav.MAV_BATTERY_FUNCTION_ALL,
        "type": mav.MAV_BATTERY_TYPE_LIPO,
        "temperature": 32767,
        "voltages": volts,
        "current_battery": -1,
        "current_consumed": -1,
        "energy_consumed": -1,
        "battery_remaining": BATTERY_PERCENT,
    }


#: the streamed messages (pymavlink's lower-case names) and their fields
FIELDS: dict[str, Callable[..., Fields]] = {
    "heartbeat": heartbeat,
    "sys_status": sys_status,
    "extended_sys_state": extended_sys_state,
    "local_position_ned": local_position,
    "attitude": attitude,
    "global_position_int": global_position,
    "gps_raw_int": gps_raw,
    "home_position": home_position,
    "battery_status": battery_status,
    "system_time": system_time,
    "current_mode": current_mode,
    "mission_current": mission_current,
}
