"""Types every floor shares: one metrics row, what observers see, what a run returns."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Protocol, overload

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


class SampleSink(Protocol):
    """Where a run puts its samples as they are taken (`RunResult.samples` is it): every
    sample (`SampleColumns`), or only what a consumer needs (the summary's windows)."""

    def append(self, sample: Sample) -> None: ...

    def __len__(self) -> int: ...

    def __getitem__(self, k: int) -> Sample: ...

    def __iter__(self) -> Iterator[Sample]: ...


#: the Sample fields held as integers; every other is a float
INT_FIELDS = frozenset(f.name for f in fields(Sample) if f.type in ("int", int))


class SampleColumns(Sequence):
    """Every sample of a run as compact columns: one numpy array per `Sample` field,
    grown by doubling (8 bytes a field, ~100 B a sample, where a `Sample` object and
    its boxed floats take ~1 KB). Reads back as `Sample`s (indexing, iteration) or as
    arrays (`column`, `columns`)."""

    def __init__(self, capacity: int = 256) -> None:
        self._n = 0
        self._cols = {name: np.empty(capacity, dtype=_dtype(name)) for name in Sample.columns()}

    def append(self, sample: Sample) -> None:
        """Add one sample at the end."""
        if self._n == len(self._cols["t_s"]):
            self._grow()
        for name, col in self._cols.items():
            value = getattr(sample, name)
            if col.dtype.kind == "i" and not _integral(value):
                col = self._cols[name] = col.astype(np.float64)  # a non-integer: floats
            col[self._n] = value
        self._n += 1

    def _grow(self) -> None:
        """Double every column's room."""
        for name, col in self._cols.items():
            bigger = np.empty(max(16, 2 * len(col)), dtype=col.dtype)
            bigger[: self._n] = col[: self._n]
            self._cols[name] = bigger

    def column(self, name: str) -> np.ndarray:
        """The values of one field, a read-only view (int64 or float64)."""
        view = self._cols[name][: self._n]
        view.flags.writeable = False
        return view

    def columns(self) -> dict[str, np.ndarray]:
        """Every field's values, in `Sample.columns()` order."""
        return {name: self.column(name) for name in self._cols}

    def __len__(self) -> int:
        return self._n

    @overload
    def __getitem__(self, k: int) -> Sample: ...

    @overload
    def __getitem__(self, k: slice) -> list[Sample]: ...

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(self._n))]
        i = k + self._n if k < 0 else k
        if not 0 <= i < self._n:
            raise IndexError(f"sample {k} of {self._n}")
        return Sample(**{name: _scalar(col[i]) for name, col in self._cols.items()})

    def __iter__(self) -> Iterator[Sample]:
        return (self[i] for i in range(self._n))

    def __eq__(self, other: object) -> bool:
        """The same samples (NaN equal to NaN, as `Sample`'s shared math.nan made it)."""
        if isinstance(other, SampleColumns):
            return len(self) == len(other) and all(
                np.array_equal(a, other.column(name), equal_nan=True)
                for name, a in self.columns().items()
            )
        if isinstance(other, Sequence):
            return list(self) == list(other)
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]  (mutable)


def _dtype(name: str) -> type:
    return np.int64 if name in INT_FIELDS else np.float64


def _integral(value: Any) -> bool:
    """Whether a value fits an int64 column unchanged."""
    return isinstance(value, int | np.integer) or (
        isinstance(value, float | np.floating) and math.isfinite(value) and value == int(value)
    )


def _scalar(value: np.generic) -> float | int:
    """A column cell as the Python number a `Sample` holds (NaN as math.nan itself)."""
    out = value.item()
    return math.nan if out != out else out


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

    samples: Sequence[Sample]  # a `SampleSink`: every sample, or what was asked for
    world: World
    wall_s: float
    steps: int
    stats: dict[str, float | int] = field(default_factory=dict)
    events: list[dict] = field(default_factory=list)
