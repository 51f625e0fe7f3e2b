"""What a served vehicle stores of its three mission types: the mission, the geofence and
the rally points, as the mission protocol delivered them.

Items are kept in MISSION_ITEM_INT's form (`Item`: x, y integer degE7 in global frames,
z metres), whichever message carried them; `MissionStore` holds one list per vehicle and
type, and a version per vehicle and type that grows on every change, so the mission's
execution (`cosim.vehicles.px4.mission_flight`) and the geofence
(`cosim.vehicles.px4.fence`) see a new upload. Capacities are PX4's.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from pymavlink.dialects.v20 import common as mav

MISSION = mav.MAV_MISSION_TYPE_MISSION  # 0
FENCE = mav.MAV_MISSION_TYPE_FENCE  # 1
RALLY = mav.MAV_MISSION_TYPE_RALLY  # 2
TYPES = (MISSION, FENCE, RALLY)
TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}
#: items a vehicle can store per type (PX4's dataman: DM_KEY_WAYPOINTS_OFFBOARD_0_MAX,
#: DM_KEY_FENCE_POINTS_MAX, DM_KEY_SAFE_POINTS_MAX)
CAPACITY = {MISSION: 2000, FENCE: 64, RALLY: 8}


@dataclass(frozen=True)
class Item:
    """One stored item in MISSION_ITEM_INT's form (x, y degE7 in global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int

    @property
    def lat_deg(self) -> float:
        """x as a latitude [deg] (global frames)."""
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        """y as a longitude [deg] (global frames)."""
        return self.y * 1e-7

    def renumbered(self, seq: int) -> Item:
        """The same item at another sequence number."""
        return replace(self, seq=seq)


class MissionStore:
    """Per vehicle and mission type: the stored items and a version that grows on change."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._items: dict[int, list[list[Item]]] = {t: [[] for _ in range(n)] for t in TYPES}
        self.version = {t: np.zeros(n, dtype=np.int64) for t in TYPES}

    def items(self, i: int, mission_type: int) -> list[Item]:
        """Vehicle i's stored items of one type (a list not to be changed in place)."""
        return self._items[mission_type][i]

    def count(self, i: int, mission_type: int) -> int:
        """How many items of one type vehicle i stores."""
        return len(self._items[mission_type][i])

    def replace(self, i: int, mission_type: int, items: list[Item]) -> None:
        """Vehicle i's items of one type become `items` (an upload's end, or a clear)."""
        self._items[mission_type][i] = list(items)
        self.version[mission_type][i] += 1

    def clear(self, i: int, mission_type: int) -> None:
        """Vehicle i stores no item of this type (MISSION_CLEAR_ALL, an upload of 0)."""
        self.replace(i, mission_type, [])
