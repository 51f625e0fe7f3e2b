"""What a tlog says about every MAP at every sample time (`telemetry_timeline`).

* MAP positions: LOCAL_POSITION_NED of each system (component 1 if present), the last
  one at or before each sample time; altitude from −z. A MAP is (network, system id):
  MAP id = `map_index(network, sysid)` = 254 · network + sysid − 1.
* A MAP whose telemetry has been silent for `LOST_PERIODS` of its own median period
  (at least `LOST_MIN_S`) is lost (shown as failed at its last place), and comes back
  if it speaks again.
* Beacons: the user count the latest one carries, and how many each MAP sent per second.
* Delivery per link from the receivers' RXCOUNT reports (`LinkDelivery`), if any.
* Cluster centres: the ground station's latest CENTERS frame (none in a run whose MAPs
  agree on them by consensus; frozen after a ground outage), and when those came.

Timestamps are the tlog's own (simulated time for our runs); a log stamped in Unix
time is shifted to start at 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cosim.mavlink.messages import (
    AUTOPILOT_COMPID,
    BEACON_NAME,
    CENTERS_NAME,
    DEBUG_ARRAY,
    LOCAL_POSITION,
    map_index,
    network_of,
    sysid_of,
)
from cosim.mavlink.tlog_networks import Records, message_fields
from cosim.observe.delivery import LinkDelivery
from cosim.observe.timekeys import KEY_SHIFT, group_keys, latest_index, rows_of

LOST_PERIODS = 5.0
LOST_MIN_S = 0.05
WALL_CLOCK_US = 1 << 41  # a log whose first stamp is later than this is in Unix time


class ReplayError(ValueError):
    """A tlog that cannot be replayed; the message is one line for the user."""


@dataclass
class Timeline:
    """What the tlog says at every sample time (arrays are maps × samples)."""

    times_s: np.ndarray
    maps: np.ndarray  # MAP id of each row (`map_index` of its network and system id)
    xy: np.ndarray  # n×S×2 (NaN before first seen)
    z: np.ndarray  # n×S altitude
    seen: np.ndarray  # n×S: spoke at or before t
    lost: np.ndarray  # n×S: silent too long
    users: np.ndarray  # n×S: user count of the last beacon (−1 if none)
    beacons_per_s: np.ndarray  # n×S over the last sample period
    centers: list[np.ndarray]  # per sample, K×2
    delivery: LinkDelivery | None = None  # from RXCOUNT reports, when the tlog has them
    #: times [s] of the ground station's CENTERS frames, on the timeline's clock
    centers_t_s: np.ndarray = field(default_factory=lambda: np.empty(0))

    @property
    def sysids(self) -> np.ndarray:
        """The MAVLink system id of each row (within its network)."""
        return sysid_of(self.maps)

    @property
    def networks(self) -> np.ndarray:
        """The MAVLink network of each row."""
        return network_of(self.maps)


def telemetry_timeline(rec: Records, sample_period_s: float) -> Timeline:
    """Positions, liveness, beacons and centres of every MAP on the sample grid."""
    if rec.t_us.min() > WALL_CLOCK_US:
        rec.t_us = rec.t_us - rec.t_us.min()
    if rec.t_us.max() >= KEY_SHIFT:
        raise ReplayError("the tlog spans more than 50 days: not one run")
    msgid = rec.msgid()
    tel = _telemetry(rec, msgid)
    map_of = map_index(tel["network"].astype(np.int64), tel["sysid"].astype(np.int64))
    maps = np.unique(map_of)
    t_end = int(rec.t_us.max()) / 1e6
    times = np.arange(0, math.floor(t_end / sample_period_s + 1e-9) + 1) * sample_period_s
    grid_us = np.rint(times * 1e6).astype(np.int64)
    xy, z, seen, lost = _positions(tel, np.searchsorted(maps, map_of), len(maps), grid_us)
    dbg = message_fields(rec, msgid, DEBUG_ARRAY, ("name", "array_id", "data"))
    users, rate = _beacons(dbg, maps, grid_us, sample_period_s)
    centers, centers_us = _centers(dbg, grid_us)
    delivery = LinkDelivery.from_reports(dbg, maps, grid_us)
    return Timeline(
        times, maps, xy, z, seen, lost, users, rate, centers, delivery, centers_us / 1e6
    )


def _telemetry(rec: Records, msgid: np.ndarray) -> dict[str, np.ndarray]:
    """The LOCAL_POSITION_NED frames to follow: the autopilots' (component 1) if any."""
    tel = message_fields(rec, msgid, LOCAL_POSITION, ("x", "y", "z"))
    if len(tel["t_us"]) == 0:
        raise ReplayError("no LOCAL_POSITION_NED telemetry in the tlog: nothing to replay")
    if (tel["compid"] == AUTOPILOT_COMPID).any():
        keep = tel["compid"] == AUTOPILOT_COMPID
        tel = {k: v[keep] for k, v in tel.items()}
    return tel


def _positions(
    tel: dict[str, np.ndarray], group: np.ndarray, n: int, grid_us: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(xy, altitude, seen, lost) per MAP row and sample from the telemetry frames, each
    of MAP row `group`: the latest frame at or before each sample time."""
    order, keys = group_keys(group, tel["t_us"])
    at = latest_index(keys, np.arange(n), grid_us)
    seen = at >= 0
    src = order[np.maximum(at, 0)]
    xy = np.stack([tel["x"][src], tel["y"][src]], axis=-1).astype(np.float64)
    xy[~seen] = np.nan
    z = -tel["z"][src].astype(np.float64)
    last_us = tel["t_us"][src]
    lost = seen & ((grid_us[None, :] - last_us) > lost_after_us(keys, n))
    return xy, z, seen, lost


def lost_after_us(keys: np.ndarray, n: int) -> np.ndarray:
    """Per MAP (n×1): silence after which it counts as failed — `LOST_PERIODS` of its
    median telemetry period (distinct stamps; at least `LOST_MIN_S`), all MAPs at once
    from the sorted (MAP row, µs) keys of its telemetry."""
    u = keys[np.r_[True, keys[1:] != keys[:-1]]]  # sorted: each stamp once
    g, t = u // KEY_SHIFT, u % KEY_SHIFT
    same = g[1:] == g[:-1]
    dg, dt = g[1:][same], np.diff(t)[same]  # periods, grouped by MAP
    dt = dt[np.lexsort((dt, dg))]  # sorted within each MAP
    m = np.bincount(dg, minlength=n)
    start = np.cumsum(m) - m
    out = np.full(n, LOST_MIN_S * 1e6)
    has = m > 1  # more than two stamps, as np.median of their periods
    lo = dt[start[has] + (m[has] - 1) // 2].astype(np.float64)
    hi = dt[start[has] + m[has] // 2].astype(np.float64)
    out[has] = np.maximum(LOST_PERIODS * ((lo + hi) / 2), LOST_MIN_S * 1e6)
    return out[:, None]


def _beacons(
    dbg: dict[str, np.ndarray], maps: np.ndarray, grid_us: np.ndarray, period_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """(user count of the latest beacon, beacons sent per second) per MAP and sample; a
    beacon's array_id is its sender's MAP id."""
    n, s = len(maps), len(grid_us)
    users, rate = np.full((n, s), -1, dtype=np.int64), np.zeros((n, s))
    if len(dbg["t_us"]) == 0:
        return users, rate
    is_beacon = np.asarray(dbg["name"]).astype(bytes) == BEACON_NAME
    group, known = rows_of(maps, dbg["array_id"][is_beacon])
    t = dbg["t_us"][is_beacon]
    data = np.asarray(dbg["data"])[is_beacon]
    group, t, data = group[known], t[known], data[known]
    if len(t) == 0:
        return users, rate
    order, keys = group_keys(group, t)
    at = latest_index(keys, np.arange(n), grid_us)
    has = at >= 0
    users[has] = np.rint(data[order[at[has]], 4]).astype(np.int64)
    before = latest_index(keys, np.arange(n), grid_us - round(period_s * 1e6))
    first = np.searchsorted(keys, np.arange(n, dtype=np.int64) * KEY_SHIFT)
    count = np.where(has, at, first[:, None] - 1) - np.where(
        before >= 0, before, first[:, None] - 1
    )
    rate[:] = count / period_s
    return users, rate


def _centers(
    dbg: dict[str, np.ndarray], grid_us: np.ndarray
) -> tuple[list[np.ndarray], np.ndarray]:
    """(cluster centres of the latest CENTERS frame at each sample (empty before any and
    in a tlog without any), the CENTERS frames' times [µs])."""
    if len(dbg["t_us"]) == 0:
        return [np.empty((0, 2))] * len(grid_us), np.empty(0)
    is_c = np.asarray(dbg["name"]).astype(bytes) == CENTERS_NAME
    t, k, data = dbg["t_us"][is_c], dbg["array_id"][is_c], np.asarray(dbg["data"])[is_c]
    at = np.searchsorted(t, grid_us, side="right") - 1
    out = []
    for a in at.tolist():
        if a < 0:
            out.append(np.empty((0, 2)))
            continue
        kk = min(int(k[a]), data.shape[1] // 2)
        out.append(data[a, : 2 * kk].astype(np.float64).reshape(kk, 2))
    return out, t.astype(np.float64)
