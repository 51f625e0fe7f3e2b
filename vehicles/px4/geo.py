"""Local NED positions and latitude / longitude at the scenario's home (a flat earth).

What GLOBAL_POSITION_INT, GPS_RAW_INT and HOME_POSITION report, and where
DO_REPOSITION's latitude and longitude lie in the swarm's frame (x north, y east).
"""

from __future__ import annotations

import math

import numpy as np

from cosim.core.params import Params

EARTH_RADIUS_M = 6_378_137.0
DEG_E7 = 1e7  # MAVLink's integer degrees: degE7


def latlon(prm: Params, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """degE7 latitude and longitude of local NED (x north, y east) positions."""
    lat = prm.home_lat_deg + np.degrees(x_m / EARTH_RADIUS_M)
    coslat = math.cos(math.radians(prm.home_lat_deg))
    lon = prm.home_lon_deg + np.degrees(y_m / (EARTH_RADIUS_M * coslat))
    return np.rint(lat * DEG_E7).astype(np.int64), np.rint(lon * DEG_E7).astype(np.int64)


def local_xy(prm: Params, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """Local NED x (north), y (east) of a latitude and longitude (flat earth at home)."""
    x = math.radians(lat_deg - prm.home_lat_deg) * EARTH_RADIUS_M
    coslat = math.cos(math.radians(prm.home_lat_deg))
    y = math.radians(lon_deg - prm.home_lon_deg) * EARTH_RADIUS_M * coslat
    return x, y
