"""Where a served vehicle returns to on RTL: the nearest of home and its rally points.

PX4's default RTL_TYPE 0 returns to the closest safe point, home or a rally point
(NAV_RALLY_POINT items of the rally upload), at RTL_RETURN_ALT or higher, and lands there.
"""

from __future__ import annotations

import numpy as np

from cosim.vehicles.px4.geo import local_xy
from cosim.vehicles.px4.missions import RALLY
from cosim.vehicles.px4.state import Px4State


def rally_points(s: Px4State, i: int) -> np.ndarray:
    """Vehicle i's rally points as local (x, y) rows (none: shape (0, 2))."""
    points = [local_xy(s.params, it.lat_deg, it.lon_deg) for it in s.missions.items(i, RALLY)]
    return np.array(points, dtype=float).reshape(-1, 2)


def return_target(s: Px4State, i: int, q: np.ndarray) -> tuple[np.ndarray, float]:
    """RTL's destination (x, y), the nearest of home and the rally points, and its NED z
    target: RTL_RETURN_ALT, or the current altitude if higher."""
    candidates = np.vstack([s.home_xy[i], rally_points(s, i)])
    nearest = candidates[np.argmin(np.hypot(*(candidates - q[i]).T))]
    z_m = min(float(s.z_m[i]), -s.param_values[i]["RTL_RETURN_ALT"])
    return nearest.copy(), z_m
