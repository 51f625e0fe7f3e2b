"""The geofence of a served vehicle, as PX4's navigator applies it.

The fence upload's items become areas in the local frame: inclusion and exclusion
polygons (consecutive NAV_FENCE_POLYGON_VERTEX_* items, param1 the vertex count) and
circles (NAV_FENCE_CIRCLE_*, param1 the radius). A vehicle is inside when it is in at
least one inclusion area (or there is none) and in no exclusion area. Leaving the fence
in the air is a breach: a STATUSTEXT, an event naming who flew the vehicle, and
GF_ACTION's action — 0 none, 1 warn, 2 hold (PX4's default), 3 return, 4 terminate
(disarm), 5 land. A vehicle breaches again only after it has been back inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from matplotlib.path import Path
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.px4modes import MAIN_AUTO, SUB_LAND, SUB_LOITER, SUB_RTL
from cosim.vehicles.px4.geo import local_xy
from cosim.vehicles.px4.missions import FENCE, Item
from cosim.vehicles.px4.modes import set_mode
from cosim.vehicles.px4.rally import return_target
from cosim.vehicles.px4.state import CLIENT, COMPANION, Px4State

POLYGONS = {
    mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True,
    mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False,
}
CIRCLES = {
    mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True,
    mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False,
}
MIN_VERTICES = 3  # a polygon of fewer is no area (the upload refuses it too)
ACTIONS = {0: "none", 1: "warn", 2: "hold", 3: "return", 4: "terminate", 5: "land"}


@dataclass
class Area:
    """One fence area in the local frame: a polygon (vertices) or a circle (centre, radius)."""

    inclusion: bool
    polygon: Path | None = None
    centre: np.ndarray = field(default_factory=lambda: np.zeros(2))
    radius_m: float = 0.0

    def contains(self, xy: np.ndarray) -> bool:
        """Whether the point xy is inside the area."""
        if self.polygon is not None:
            return bool(self.polygon.contains_point(xy))
        return bool(np.hypot(*(xy - self.centre)) <= self.radius_m)


def areas(s: Px4State, items: list[Item]) -> list[Area]:
    """The fence items of one vehicle as areas (a polygon cut short or of fewer than 3
    vertices, a circle of no finite positive radius are ignored)."""
    out, k = [], 0
    while k < len(items):
        item = items[k]
        if item.command in POLYGONS:
            n = max(int(item.param1), 1) if math.isfinite(item.param1) else 1
            group = items[k : k + n]
            whole = len(group) == n >= MIN_VERTICES
            if whole and all(it.command == item.command for it in group):
                xy = [local_xy(s.params, it.lat_deg, it.lon_deg) for it in group]
                out.append(Area(POLYGONS[item.command], polygon=Path(np.array(xy))))
            k += n
            continue
        if item.command in CIRCLES and math.isfinite(item.param1) and item.param1 > 0:
            centre = np.array(local_xy(s.params, item.lat_deg, item.lon_deg))
            out.append(Area(CIRCLES[item.command], centre=centre, radius_m=item.param1))
        k += 1
    return out


def inside(fence: list[Area], xy: np.ndarray) -> bool:
    """In an inclusion area (or none exists) and in no exclusion area."""
    included = [a.contains(xy) for a in fence if a.inclusion]
    excluded = any(a.contains(xy) for a in fence if not a.inclusion)
    return (not included or any(included)) and not excluded


def fence_of(s: Px4State, i: int) -> list[Area]:
    """Vehicle i's areas as its fence upload now says (rebuilt after a new upload)."""
    fences, version = s.fences, s.missions.version[FENCE][i]
    if fences.version[i] != version:
        fences.version[i] = version
        fences.areas[i] = areas(s, s.missions.items(i, FENCE))
        fences.outside[i] = False
    return fences.areas.get(i, [])


def check(s: Px4State, q: np.ndarray, t_s: float) -> None:
    """Breaches of each fenced vehicle in the air, and GF_ACTION's action."""
    fences = s.fences
    for i in np.flatnonzero(s.missions.version[FENCE] > 0):
        i = int(i)
        fence = fence_of(s, i)
        if not fence or not (s.armed[i] and s.in_air[i]):
            continue
        out = not inside(fence, q[i])
        if out and not fences.outside[i]:
            _breach(s, i, q, t_s)
        fences.outside[i] = out


def _breach(s: Px4State, i: int, q: np.ndarray, t_s: float) -> None:
    """A breach of vehicle i: STATUSTEXT, event, and the action GF_ACTION sets."""
    action = ACTIONS.get(int(s.param_values[i]["GF_ACTION"]), "hold")
    by = {COMPANION: "controller", CLIENT: "client"}.get(int(s.owner[i]), "autopilot")
    if s.in_mission()[i]:
        by = "mission"
    north_m, east_m = (round(float(v), 2) for v in q[i])
    s.event(t_s, "geofence_breach", i, action=action, by=by, north_m=north_m, east_m=east_m)
    s.count(f"geofence breaches: {action}")
    if action != "none":
        s.statustext(i, f"Geofence breached: {action}", mav.MAV_SEVERITY_CRITICAL)
    if action == "hold":
        set_mode(s, i, MAIN_AUTO, SUB_LOITER, t_s, q)
    elif action == "return":
        set_mode(s, i, MAIN_AUTO, SUB_RTL, t_s, q)
        s.hold_xy[i], s.z_target_m[i] = return_target(s, i, q)
    elif action == "land":
        set_mode(s, i, MAIN_AUTO, SUB_LAND, t_s, q)
    elif action == "terminate":  # PX4's flight termination: motors off
        s.armed[i] = False
        s.event(t_s, "disarmed", i, reason="geofence termination")
