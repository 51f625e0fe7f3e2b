"""The live rerun observer of a run (`cosim run --rrd/--spawn`): snapshots in, frames out.

`RerunObserver` copies what a sample's picture needs from the simulator's snapshot (so
the run may go on), builds its `Frame` — links, measured delivery, served MSDs, the
events due — inline or on one recording thread for big swarms, and hands it to the
`TopologyRecorder`.
"""

from __future__ import annotations

import math
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from cosim.core.params import Params
from cosim.core.types import Snapshot
from cosim.observe.delivery import DeliveryWindow
from cosim.observe.events import EventLog
from cosim.observe.frame import MAP_ALIVE, MAP_FAILED, MAP_OVER_CAPACITY, MAP_TAKEN_OVER, Frame
from cosim.observe.recorder import TopologyRecorder
from cosim.observe.views import MSD_DISPLAY_MAX, held_centers, link_pairs, served_mask

#: the centre columns of a sample (`Sample`), plotted when the MAPs may hold centres
#: other than the true ones (`centre_series`)
CENTER_SERIES = ("center_error_m", "center_error_max_m", "center_disagreement_m")
CONSENSUS_SERIES = ("consensus_bytes_per_s",)

#: with a recording period (`RerunObserver.period_s`), the MSD layer (most of a frame's
#: bytes: 2 000 MSDs are ~28 KB a frame) is drawn once every this many recorded samples
MSD_EVERY = 10
SLACK_S = 1e-9  # a sample this much before a recording instant is still due at it

#: swarms from which frames are built on a recording thread (measured: +57 % → +12 %
#: at 1 000 MAPs with two cores; for the paper's 80 the handover cost more, +19 % → +51 %)
THREAD_FROM_MAPS, THREAD_FROM_MSDS = 300, 50_000


@dataclass
class _Taken:
    """What a sample's frame is built from: copies, so the run may go on meanwhile."""

    t_s: float
    q: np.ndarray
    alive: np.ndarray
    cls: np.ndarray
    users: np.ndarray
    centers: np.ndarray
    metrics: dict[str, float]
    events: list[tuple[float, str, str]]
    counts: tuple[np.ndarray, ...] | None  # the medium's link counts (sparse, copied)
    msd_xy: np.ndarray | None
    served: Any  # the served mask of the drawn MSDs, or the inputs to decide it
    held: tuple[np.ndarray, np.ndarray, np.ndarray] | None  # `held_centers`, or None


class RerunObserver:
    """Runner observer: records each metrics sample of a run to rerun."""

    QUEUED = 4  # samples at most waiting for the recording thread

    def __init__(
        self,
        path: Path | None,
        params: Params,
        *,
        spawn: bool = False,
        cosim: bool = True,
        rings: bool = False,
        title: str = "",
        flush_every: int = 50,
        delivery_window_s: float = 1.0,
        msd_display_max: int = MSD_DISPLAY_MAX,
        threaded: bool | None = None,
        period_s: float | None = None,
    ) -> None:
        self.params = params
        #: None: every sample recorded; else one every period_s at most (the samples
        #: between are skipped but for their event lines), and the MSDs every
        #: MSD_EVERY · period_s: a long session's recording stays small (README)
        self.period_s = period_s
        self._next_s = -math.inf  # the next recording instant, and the MSD layer's
        self._next_msds_s = -math.inf
        self._lines: list[tuple[float, str, str]] = []  # event lines not yet recorded
        #: build frames on a recording thread: worth it for big swarms only (for small
        #: ones the handover and the GIL cost more than the frame; None: decide by size)
        big = params.L >= THREAD_FROM_MAPS or params.M > THREAD_FROM_MSDS
        self.threaded = big if threaded is None else threaded
        #: the MSDs drawn: every k-th, k = ⌈M / msd_display_max⌉ (MSD order is random)
        stride = math.ceil(params.M / msd_display_max) if msd_display_max > 0 else 0
        self._msds = np.arange(0, params.M, stride) if stride else np.zeros(0, np.intp)
        if stride > 1:
            title = f"{title} · MSDs shown: 1 in {stride} ({len(self._msds)} of {params.M})"
        series = ["coverage", "info_penetration", "fiedler", "alive_maps", "components"]
        if cosim:
            series.insert(2, "radio_pdr")
        series += centre_series(params)
        self.recorder = TopologyRecorder(
            params,
            path,
            spawn=spawn,
            series=tuple(series),
            delivery=cosim,
            rings=rings,
            flush_every=flush_every,
            title=title,
            msds=len(self._msds) > 0,
        )
        recorded_s = max(period_s or 0.0, params.sample_period_s)
        self.window = DeliveryWindow(params.L, max(1, round(delivery_window_s / recorded_s)))
        self.events = EventLog(title)
        self._ids = np.arange(params.L)
        #: one recording thread: frames are built and sent in sample order, off the run's
        #: thread (the compiled loops and rerun's encoder release the GIL)
        self._pool = (
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="rerun-frames")
            if self.threaded
            else None
        )
        self._jobs: deque[Future] = deque()

    def on_sample(self, snap: Snapshot) -> None:
        """Copy what the recording needs from the snapshot; the recording thread turns it
        into a frame (links, delivery, served MSDs) and buffers it, while the run goes on."""
        lines = self.events.lines(snap)  # every sample: no split or merge goes unseen
        if not self._due(snap.t_s):
            self._lines += lines
            return
        lines, self._lines = self._lines + lines, []
        msds = self._msds_due(snap.t_s)
        w = snap.world
        cls, users = self._map_classes(snap)
        taken = _Taken(
            t_s=snap.t_s,
            q=w.q.copy(),
            alive=w.alive.copy(),
            cls=cls,
            users=users,
            centers=np.array(w.centers, dtype=float),
            metrics=_metrics(snap),
            events=lines,
            counts=None if snap.link_counts is None else snap.link_counts(),
            msd_xy=self._msd_xy(w.y) if msds else None,
            served=self._served_inputs(snap) if msds else None,
            held=_held(snap),
        )
        self._submit(taken)

    def _due(self, t_s: float) -> bool:
        """Whether the sample at t_s is recorded (every one without a period); moves the
        next recording instant to the period's next multiple."""
        if self.period_s is None:
            return True
        if t_s + SLACK_S < self._next_s:
            return False
        self._next_s = (math.floor((t_s + SLACK_S) / self.period_s) + 1) * self.period_s
        return True

    def _msds_due(self, t_s: float) -> bool:
        """Whether a recorded sample at t_s draws the MSDs (every one without a period)."""
        if self.period_s is None:
            return True
        if t_s + SLACK_S < self._next_msds_s:
            return False
        every_s = MSD_EVERY * self.period_s
        self._next_msds_s = (math.floor((t_s + SLACK_S) / every_s) + 1) * every_s
        return True

    def _map_classes(self, snap: Snapshot) -> tuple[np.ndarray, np.ndarray]:
        """(class, user count or −1 if failed) of every MAP at this sample."""
        prm = self.params
        cls = np.full(prm.L, MAP_FAILED, dtype=np.uint16)
        users = np.full(prm.L, -1, dtype=np.int64)
        cls[snap.alive_idx] = np.where(snap.n_users > prm.n_max, MAP_OVER_CAPACITY, MAP_ALIVE)
        if snap.taken_over is not None:
            cls[snap.taken_over() & snap.world.alive] = MAP_TAKEN_OVER
        users[snap.alive_idx] = snap.n_users
        return cls, users

    def _submit(self, taken: _Taken) -> None:
        """Hand a sample to the recording thread (in order; at most QUEUED pending, so a
        slow recording holds the run back instead of piling up copies)."""
        if self._pool is None:
            self._frame(taken)
            return
        while self._jobs and self._jobs[0].done():
            self._jobs.popleft().result()  # raises here what the thread raised
        if len(self._jobs) >= self.QUEUED:
            self._jobs.popleft().result()
        self._jobs.append(self._pool.submit(self._frame, taken))

    def _frame(self, t: _Taken) -> None:
        """(recording thread) The sample's frame, into the recorder."""
        i, j, a = link_pairs(t.q, t.alive, self.params)
        delivery = None if t.counts is None else self.window.ratio(t.counts, i, j)
        served = t.served
        held_xy, held_label, held_map = (None, None, None) if t.held is None else t.held
        if served is not None and not isinstance(served, np.ndarray):
            served = served_mask(served, self.params)
        if served is not None and len(served) != len(self._msds):
            served = served[self._msds]
        self.recorder.add(
            Frame(
                t_s=t.t_s,
                maps_xy=t.q,
                map_class=t.cls,
                map_ids=self._ids,
                map_values={"users": t.users},
                link_i=i,
                link_j=j,
                strength=a,
                centers_xy=t.centers,
                metrics=t.metrics,
                events=t.events,
                delivery=delivery,
                msds_xy=t.msd_xy,
                msd_served=served,
                held_xy=held_xy,
                held_label=held_label,
                held_map=held_map,
            )
        )

    def _msd_xy(self, y: np.ndarray) -> np.ndarray | None:
        """The drawn MSDs' positions (float32), or None if none are drawn."""
        if len(self._msds) == 0:
            return None
        return (y if len(self._msds) == len(y) else y[self._msds]).astype(np.float32)

    def _served_inputs(self, snap: Snapshot) -> np.ndarray | SimpleNamespace | None:
        """What the served rule needs, copied: a snapshot-like view for the recording
        thread (the nearest rule with the tracker's answers), else the mask itself."""
        if len(self._msds) == 0:
            return None
        aspirations = getattr(snap, "aspirations", None)
        if self.params.matching != "nearest" or aspirations is None:
            return served_mask(snap, self.params)  # reads live state: decided now
        j = aspirations().copy()
        world = SimpleNamespace(y=snap.world.y.copy(), q=snap.world.q.copy())
        return SimpleNamespace(
            world=world, alive_idx=snap.alive_idx.copy(), n_users=snap.n_users.copy(),
            aspirations=lambda: j,
        )  # fmt: skip

    def close(self) -> None:
        """Finish the samples handed over, write what is buffered, close the recording
        (also after an interruption: every sample taken is written)."""
        try:
            while self._jobs:
                self._jobs.popleft().result()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
            try:
                if self._lines:  # the run ended between two recording instants
                    self.recorder.add_events(self._lines)
                    self._lines = []
            finally:
                self.recorder.close()


def centre_series(params: Params) -> list[str]:
    """The centre series worth plotting: with consensus, a ground outage or a lossy ground
    link the MAPs' centres may differ from the truth; with the ideal ground station they
    equal it (to float32 rounding), and four flat lines at 0 would only take room."""
    if params.centers == "consensus":
        return [*CENTER_SERIES, *CONSENSUS_SERIES]
    if params.ground_outage is not None or params.ground_link == "lossy":
        return list(CENTER_SERIES)
    return []


def _held(snap: Snapshot) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The centres the alive MAPs hold where they differ from the truth (`held_centers`);
    None if the simulator does not say."""
    if snap.centers_held is None:
        return None
    return held_centers(snap.centers_held(), snap.world.alive, snap.world.centers)


def _metrics(snap: Snapshot) -> dict[str, float]:
    """The sample's metric series (the radio's delivery ratio in a co-simulation)."""
    s = snap.sample
    metrics = {
        "coverage": s.coverage,
        "info_penetration": s.info_penetration,
        "fiedler": s.fiedler,
        "alive_maps": s.alive_maps,
        "components": s.components,
        **{key: getattr(s, key) for key in (*CENTER_SERIES, *CONSENSUS_SERIES)},
    }
    if snap.extra is not None:
        metrics["radio_pdr"] = snap.extra.get("pdr", math.nan)
    return metrics
