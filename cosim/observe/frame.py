"""One sample of a rerun recording (`Frame`) and the classes its points are drawn in.

The live observer builds frames from simulator snapshots, the tlog replay from a tlog;
`TopologyRecorder` writes them. The times are seconds on the `sim_time` timeline.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TIMELINE = "sim_time"

#: class ids of the MSD points and of the MAP points (their annotation contexts)
MSD_SERVED, MSD_UNSERVED = 1, 2
MAP_ALIVE, MAP_OVER_CAPACITY, MAP_FAILED, MAP_TAKEN_OVER = 1, 2, 3, 4


@dataclass
class Frame:
    """Everything recorded at one sample time (arrays are owned copies)."""

    t_s: float
    maps_xy: np.ndarray  # n×2, every MAP known by now (failed ones at their last place)
    map_class: np.ndarray  # n
    map_ids: np.ndarray  # n, MAP id of each row (its label)
    map_values: dict[str, np.ndarray]  # per-MAP values shown on hover (e.g. users)
    link_i: np.ndarray  # undirected pairs with a_ij > 0 (row indices into maps_xy)
    link_j: np.ndarray
    strength: np.ndarray
    centers_xy: np.ndarray  # K×2
    metrics: dict[str, float]
    events: list[tuple[float, str, str]] = field(default_factory=list)  # (t_s, level, text)
    delivery: np.ndarray | None = None  # per link, NaN where nothing was sent
    msds_xy: np.ndarray | None = None  # M×2
    msd_served: np.ndarray | None = None  # M bool
    maps_z: np.ndarray | None = None  # n altitudes; None: params.h for every MAP
    #: the centres the alive MAPs hold, where they differ from the truth (`held_centers`):
    #: n×2 positions, their cluster label and the MAP holding each; None: not recorded
    held_xy: np.ndarray | None = None
    held_label: np.ndarray | None = None
    held_map: np.ndarray | None = None
