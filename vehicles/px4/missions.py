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
#: items a vehicle can store per type (PX4's dataman: DM_KEY_WAYPOINTS_OFFBOARD_0_MAX as
#: PX4 SITL builds it, 10 000 (boards: 500); DM_KEY_FENCE_POINTS_MAX 64;
#: DM_KEY_SAFE_POINTS_MAX 32)
CAPACITY = {MISSION: 10_000, FENCE: 64, RALLY: 32}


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
        #: per type, each vehicle's item count (what the streams read, vectorised)
        self.counts = {t: np.zeros(n, dtype=np.int64) for t in TYPES}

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
        self.counts[mission_type][i] = len(items)

    def clear(self, i: int, mission_type: int) -> None:
        """Vehicle i stores no item of this type (MISSION_CLEAR_ALL, an upload of 0)."""
        self.replace(i, mission_type, [])


class MissionProgress:
    """Per vehicle: where its mission stands (`cosim.vehicles.px4.mission_flight` flies it).

    `current` the item flown next (MISSION_CURRENT.seq), `reached` the last reached (−1:
    none), `finished` after the last item, `started` once flown, `seen` the mission's
    store version these refer to (a new upload starts over), `hold_until_s` the end of
    a hold at a reached waypoint (NaN: not reached yet), `speed_mps` the cruise speed
    (MPC_XY_CRUISE, DO_CHANGE_SPEED), `landing` a NAV_LAND descending, `takeoff_first`
    the climb PX4 inserts when a mission starts on the ground, `last_nav` the mission's
    last navigation item (where it stops), `jumps` the DO_JUMP repeats left per
    (vehicle, item)."""

    def __init__(self, n: int) -> None:
        self.current = np.zeros(n, dtype=np.int64)
        self.reached = np.full(n, -1, dtype=np.int64)
        self.finished = np.zeros(n, dtype=bool)
        self.started = np.zeros(n, dtype=bool)
        self.seen = np.zeros(n, dtype=np.int64)
        self.hold_until_s = np.full(n, np.nan)
        self.speed_mps = np.zeros(n)  # set from MPC_XY_CRUISE when the mission starts
        self.landing = np.zeros(n, dtype=bool)
        self.takeoff_first = np.zeros(n, dtype=bool)
        self.last_nav = np.full(n, -1, dtype=np.int64)  # the mission's last nav item
        self.jumps: dict[tuple[int, int], int] = {}

    def restart(self, i: int, seq: int = 0) -> None:
        """Vehicle i's mission from item seq, as new: nothing reached, jumps reset."""
        self.current[i], self.reached[i] = seq, -1
        self.finished[i] = self.started[i] = self.landing[i] = False
        self.hold_until_s[i] = np.nan
        self.jumps = {k: v for k, v in self.jumps.items() if k[0] != i}

    def go_to(self, i: int, seq: int) -> None:
        """Vehicle i flies item seq next (DO_SET_MISSION_CURRENT, MISSION_SET_CURRENT)."""
        self.current[i] = seq
        self.finished[i] = self.landing[i] = False
        self.hold_until_s[i] = np.nan


class FenceState:
    """Per vehicle: its fence areas (`cosim.vehicles.px4.fence`), the store version they
    were built from, and whether the vehicle is outside."""

    def __init__(self, n: int) -> None:
        self.version = np.zeros(n, dtype=np.int64)
        self.areas: dict[int, list] = {}
        self.outside = np.zeros(n, dtype=bool)
