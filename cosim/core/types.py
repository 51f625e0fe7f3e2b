"""Types every floor shares: one metrics row, what observers see, what a run returns."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Sample:
    """One row of metrics.csv."""

    t_s: float
    coverage: float
    info_penetration: float
    fiedler: float
    alive_maps: int
    fiedler_unweighted: float
    components: int
    served_msds: int
    overloaded_maps: int
    #: mean and max over alive MAPs of the distance [m] from the centres a MAP holds to the
    #: centralised Lloyd centres of all MSDs (matched by label; `cosim.swarm.consensus`)
    center_error_m: float = math.nan
    center_error_max_m: float = math.nan
    #: the spread of the alive MAPs' centres [m] (0: they agree)
    center_disagreement_m: float = math.nan
    #: bytes of consensus statistics put on the air per second (beacon fields)
    consensus_bytes_per_s: float = 0.0

    @staticmethod
    def columns() -> list[str]:
        """CSV header, in order (the first five are fixed by the issue)."""
        return list(Sample.__dataclass_fields__)


@dataclass
class World:
    """True positions and velocities (float64) of everything, and who is still alive."""

    y: np.ndarray  # M×2 MSD positions [m]
    group: np.ndarray  # M mixture component of each MSD
    q: np.ndarray  # L×2 MAP positions [m]
    p: np.ndarray  # L×2 MAP velocities [m/s]
    alive: np.ndarray  # L bool
    centers: np.ndarray  # K×2 cluster centres [m]
    fail_time_s: np.ndarray  # L, NaN while alive

    @property
    def alive_idx(self) -> np.ndarray:
        """Indices of the alive MAPs, ascending."""
        return np.flatnonzero(self.alive)


@dataclass(frozen=True)
class Snapshot:
    """What an observer sees at a metrics sample; the assignment is computed on demand."""

    t_s: float
    world: World
    alive_idx: np.ndarray
    n_users: np.ndarray  # per alive MAP
    sample: Sample
    #: each MSD's serving MAP as an index into alive_idx, or −1 (computed when called)
    local_assignment: Callable[[], np.ndarray]
    extra: dict[str, float] | None = None  # mode-specific columns (e.g. radio counters)
    events: tuple[dict, ...] = ()  # run events so far (failures, jamming, refusals), in order
    #: co-simulation only: cumulative per-link counts, sparse: (sorted keys sender · L +
    #: receiver, sent, delivered) of every link that carried a beacon
    link_counts: Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
    #: nearest rule: each MSD's aspired MAP (index into alive_idx) or −1, as the matching
    #: tracker holds it at this instant (read-only)
    aspirations: Callable[[], np.ndarray] | None = None
    #: `cosim serve` only: which MAPs (all L) a MAVLink client flies at this instant
    taken_over: Callable[[], np.ndarray] | None = None
    #: the centres each MAP flies to now, (L, k, 2) over all MAPs, NaN where a MAP holds
    #: none (its consensus estimates, or the ground's last centres); the truth is
    #: `world.centers`
    centers_held: Callable[[], np.ndarray] | None = None

    def assignment(self, params: Any = None) -> np.ndarray:
        """MAP index (into all MAPs) serving each MSD, or −1 (`params`: unused, kept for
        callers of the earlier signature; the run's own rule applies)."""
        local = self.local_assignment()
        return np.where(local >= 0, self.alive_idx[np.maximum(local, 0)], -1)


#: Called at every metrics sample.
SampleHook = Callable[[Snapshot], None]
#: Called now and then with the fraction of the run done.
ProgressHook = Callable[[float], None]


@dataclass
class RunResult:
    """What a run produced: the metric samples, the final world and run statistics."""

    samples: list[Sample]
    world: World
    wall_s: float
    steps: int
    stats: dict[str, float | int] = field(default_factory=dict)
    events: list[dict] = field(default_factory=list)
