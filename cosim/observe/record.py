"""Rerun recordings of a run (`cosim run --rrd/--spawn`, `cosim replay`) on a `sim_time` timeline.

One entity layout serves the live run and the tlog replay:

    /world/msds             Points3D at z = 0, class served / unserved
    /world/maps             Points3D at z = h, id labels, class alive / over capacity / failed
                            (failed MAPs stay at their last place)
    /world/links            LineStrips3D, one per MAP pair with a_ij > 0, coloured by a_ij
    /world/links/delivery   (co-simulation) the same strips coloured by the measured
                            delivery ratio of the link over the last `delivery_window_s`
    /world/centers          Points3D at z = 0: cluster centres
    /world/coverage         (optional) LineStrips3D: ground ring of radius r per alive MAP
    /metrics/<name>         Scalars with static names and colours
    /events                 TextLog: failures, jamming, partitions / merges, refusals

Per-sample `log` calls are slow, so `TopologyRecorder` keeps each sample's arrays in
memory and sends them with `send_columns` every `flush_every` samples (or `flush_wall_s`
of wall time) and at close, then flushes the sink: an interrupted run loses nothing it
sampled, and `close` writes the file footer. `RerunObserver` turns simulator snapshots
into those frames; `cosim.replay` builds them from a tlog.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
import uuid
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.components import LineStrip3DBatch
from rerun.encodings import Vec3DBatch

from cosim.core.params import Params
from cosim.core.types import Snapshot
from cosim.observe.views import MSD_DISPLAY_MAX, link_pairs, served_mask, window_ratio

log = logging.getLogger(__name__)

APP_ID = "mavswarm-cosim"
TIMELINE = "sim_time"

# ---------------------------------------------------------------- classes and colours

MSD_SERVED, MSD_UNSERVED = 1, 2
MAP_ALIVE, MAP_OVER_CAPACITY, MAP_FAILED, MAP_TAKEN_OVER = 1, 2, 3, 4

MSD_CLASSES = (
    rr.AnnotationInfo(id=MSD_SERVED, label="served MSD", color=(90, 170, 255)),
    rr.AnnotationInfo(id=MSD_UNSERVED, label="unserved MSD", color=(255, 80, 60)),
)
MAP_CLASSES = (
    rr.AnnotationInfo(id=MAP_ALIVE, label="MAP", color=(60, 220, 110)),
    rr.AnnotationInfo(id=MAP_OVER_CAPACITY, label="MAP over capacity", color=(255, 200, 40)),
    rr.AnnotationInfo(id=MAP_FAILED, label="failed MAP", color=(140, 140, 140)),
    rr.AnnotationInfo(id=MAP_TAKEN_OVER, label="MAP flown by a client", color=(80, 140, 255)),
)
CENTER_COLOR = (230, 60, 230)
#: link strength a_ij: 0 → dim slate, 1 → bright cyan
STRENGTH_RAMP = ((0.0, (50, 70, 90)), (1.0, (120, 255, 255)))
#: measured delivery ratio: 0 → red, ½ → amber, 1 → green
DELIVERY_RAMP = ((0.0, (230, 40, 40)), (0.5, (250, 190, 30)), (1.0, (40, 210, 90)))
NO_DELIVERY_COLOR = (110, 110, 110, 255)  # no beacon sent over the link in the window

#: swarms from which frames are built on a recording thread (measured: +57 % → +12 %
#: at 1 000 MAPs with two cores; for the paper's 80 the handover cost more, +19 % → +51 %)
THREAD_FROM_MAPS, THREAD_FROM_MSDS = 300, 50_000
LABELS_MAX = 200  # MAPs up to which their id labels are drawn (always on hover)
LIVE_FLUSH_S = 3.0  # a viewer that does not take the data within this is given up
MSD_RADIUS, MAP_RADIUS, CENTER_RADIUS = -1.5, -5.0, -9.0  # negative: UI points
CENTER_LIFT_M = 0.3  # centres drawn just above the MSDs they sit among
LINK_RADIUS, RING_RADIUS = -0.75, -0.5
RING_SEGMENTS = 32

LEGEND = """\
**MSDs** (ground): blue served · red unserved. **MAPs** (altitude h, id labels): green alive ·
yellow over capacity (> N_max users) · grey failed, left where it failed · blue flown by a
MAVLink client (`cosim serve`). **Magenta** c0…:
cluster centres. **Links**: MAP pairs with a_ij > 0, dim = weak … bright cyan = 1.
**Radio delivery** tab: the links coloured by measured beacon delivery over the last second,
red 0 · amber ½ · green 1 · grey nothing sent. Drag to orbit, scroll to zoom, double-click
to reset the camera; hover a MAP for its user count.
"""


class RecordingError(ValueError):
    """A recording that cannot be started (e.g. --spawn without a display); one line."""


@dataclass(frozen=True)
class Series:
    """A scalar series: entity under /metrics, display name, colour."""

    key: str
    name: str
    color: tuple[int, int, int]


SERIES = {
    s.key: s
    for s in (
        Series("coverage", "coverage", (31, 119, 180)),
        Series("info_penetration", "information penetration", (255, 127, 14)),
        Series("radio_pdr", "radio delivery ratio", (44, 160, 44)),
        Series("fiedler", "Fiedler value λ2", (148, 103, 189)),
        Series("alive_maps", "alive MAPs", (140, 140, 140)),
        Series("components", "connected components", (214, 39, 40)),
        Series("beacons_per_s", "beacons sent per second", (23, 190, 207)),
    )
}
#: which series share a plot: (plot name, series keys, height share)
PLOTS = (
    ("Coverage · information · delivery", ("coverage", "info_penetration", "radio_pdr"), 2.0),
    ("Fiedler value λ2", ("fiedler",), 1.5),
    ("Alive MAPs", ("alive_maps",), 1.0),
    ("Connected components of the MAP graph", ("components",), 1.0),
    ("Beacons", ("beacons_per_s",), 1.0),
)


def ramp(values: np.ndarray, stops: tuple) -> np.ndarray:
    """RGBA uint8 colours of values by piecewise-linear interpolation between colour stops."""
    xs = [s[0] for s in stops]
    out = np.full((len(values), 4), 255, dtype=np.uint8)
    for c in range(3):
        out[:, c] = np.interp(values, xs, [s[1][c] for s in stops]).astype(np.uint8)
    return out


# ---------------------------------------------------------------- one sample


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


# ---------------------------------------------------------------- the writer


Bounds = tuple[np.ndarray, np.ndarray]


def scene_bounds(params: Params) -> Bounds:
    """(low, high) x-y corners that hold the MSD mixture (±3σ), MAP start box and goals."""
    means = np.asarray(params.msd_means_m, dtype=float)
    sd = np.sqrt(np.asarray(params.msd_vars_m2, dtype=float))
    lo_box, hi_box = params.init_pos_box_m
    pts = [means - 3 * sd, means + 3 * sd, np.array([[lo_box, lo_box], [hi_box, hi_box]])]
    if params.mobility == "group-drift":
        pts.append(np.asarray(params.group_goals_m, dtype=float))
    allp = np.vstack(pts)
    return allp.min(axis=0), allp.max(axis=0)


def camera(params: Params, bounds: Bounds | None = None) -> rrb.EyeControls3D:
    """An oblique view from the south that frames the whole scene."""
    lo, hi = bounds if bounds is not None else scene_bounds(params)
    centre = (lo + hi) / 2
    extent = float(max(hi - lo))
    target = (float(centre[0]), float(centre[1]) - 0.06 * extent, 0.0)
    eye = (float(centre[0]), float(centre[1]) - 0.62 * extent, params.h + 0.78 * extent)
    return rrb.EyeControls3D(position=eye, look_target=target, eye_up=(0.0, 0.0, 1.0))


def blueprint(
    params: Params, series: tuple[str, ...], delivery: bool, bounds: Bounds | None = None
) -> rrb.Blueprint:
    """3-D topology (and radio delivery) beside the metric plots and the event log."""
    grid = rrb.LineGrid3D(visible=True, spacing=10.0, color=(90, 90, 90, 120))
    eye = camera(params, bounds)
    topo = rrb.Spatial3DView(
        name="Topology",
        origin="/world",
        contents=["+ /world/**", "- /world/links/delivery"],
        line_grid=grid,
        eye_controls=eye,
    )
    spatial: rrb.Container | rrb.View = topo
    if delivery:
        radio = rrb.Spatial3DView(
            name="Radio delivery",
            origin="/world",
            contents=["+ /world/**", "- /world/links", "+ /world/links/delivery"],
            line_grid=grid,
            eye_controls=eye,
        )
        spatial = rrb.Tabs(topo, radio, active_tab=0)
    left = rrb.Vertical(
        spatial, rrb.TextDocumentView(origin="/legend", name="Legend"), row_shares=[4, 1]
    )
    plots, shares = [], []
    for name, keys, share in PLOTS:
        present = [k for k in keys if k in series]
        if not present:
            continue
        axis = rrb.ScalarAxis(range=(0.0, 1.05)) if keys[0] == "coverage" else None
        if len(keys) > 1:
            name = " · ".join(SERIES[k].name for k in present)
        shares.append(share)
        plots.append(
            rrb.TimeSeriesView(
                name=name,
                origin="/metrics",
                contents=[f"/metrics/{k}" for k in present],
                axis_y=axis,
                plot_legend=rrb.PlotLegend(rrb.Corner2D.RightBottom),
            )
        )
    right = rrb.Vertical(
        *plots,
        rrb.TextLogView(origin="/events", name="Events"),
        row_shares=[*shares, 2.0],
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
    )


def _rerun_binary() -> str | None:
    """The viewer binary shipped in the rerun wheel (not on PATH inside a venv)."""
    try:
        import rerun_cli
    except ImportError:  # pragma: no cover - the wheel always ships it
        return None
    path = os.path.join(os.path.dirname(rerun_cli.__file__), "rerun")
    return path if os.path.exists(path) else None


class TopologyRecorder:
    """Buffers frames and writes them to an .rrd file and/or a spawned viewer, columnar."""

    def __init__(
        self,
        params: Params,
        path: Path | None,
        *,
        spawn: bool = False,
        series: tuple[str, ...] = (),
        delivery: bool = False,
        rings: bool = False,
        flush_every: int = 50,
        flush_wall_s: float = 5.0,
        title: str = "",
        bounds: Bounds | None = None,
        legend: str = LEGEND,
        msds: bool = True,
    ) -> None:
        if path is None and not spawn:
            raise ValueError("a recording needs a file, a viewer or both")
        self.params = params
        self.series = series
        self.delivery = delivery
        self.msds = msds
        self.rings = rings
        self.flush_every = max(1, flush_every)
        self.flush_wall_s = flush_wall_s
        self.frames: list[Frame] = []
        self.samples = 0
        self.rec = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())
        bp = blueprint(params, series, delivery, bounds)
        self._open_sinks(path, spawn, bp)
        self._labels: list[str] = []
        self._closed = False
        self._flushed_at = time.monotonic()
        self._log_static(title, legend)

    def _open_sinks(self, path: Path | None, spawn: bool, bp: rrb.Blueprint) -> None:
        sinks: list[Any] = []
        self._live = spawn
        if spawn:
            if sys.platform.startswith("linux") and not (
                os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
            ):
                raise RecordingError(
                    "--spawn: no display (DISPLAY / WAYLAND_DISPLAY unset) for the rerun "
                    "viewer; write a file with --rrd FILE and open it with `rerun FILE`"
                )
            rr.spawn(
                connect=False,
                executable_path=_rerun_binary(),
                hide_welcome_screen=True,
                recording=self.rec,
            )
            sinks.append(rr.GrpcSink())
        try:
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.open("wb").close()  # fail here, in one line, not inside the sink
                sinks.append(rr.FileSink(str(path)))
            self.rec.set_sinks(*sinks, default_blueprint=bp)
        except (OSError, RuntimeError) as exc:
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
            raise RecordingError(f"--rrd {path}: cannot be written: {reason}") from None

    def _log_static(self, title: str, legend: str) -> None:
        rec = self.rec
        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("/world/maps", rr.AnnotationContext(MAP_CLASSES), static=True)
        rec.log(
            "/world/maps",
            # ids drawn up to LABELS_MAX MAPs; past that they would bury the swarm (hover)
            rr.Points3D.from_fields(radii=MAP_RADIUS, show_labels=self.params.L <= LABELS_MAX),
            static=True,
        )
        if self.msds:
            rec.log("/world/msds", rr.AnnotationContext(MSD_CLASSES), static=True)
            rec.log("/world/msds", rr.Points3D.from_fields(radii=MSD_RADIUS), static=True)
        rec.log(
            "/world/centers",
            rr.Points3D.from_fields(radii=CENTER_RADIUS, colors=CENTER_COLOR),
            static=True,
        )
        rec.log("/world/links", rr.LineStrips3D.from_fields(radii=LINK_RADIUS), static=True)
        if self.delivery:
            rec.log(
                "/world/links/delivery", rr.LineStrips3D.from_fields(radii=LINK_RADIUS), static=True
            )
        if self.rings:
            rec.log(
                "/world/coverage",
                rr.LineStrips3D.from_fields(radii=RING_RADIUS, colors=(40, 105, 60)),
                static=True,
            )
        for key in self.series:
            s = SERIES[key]
            rec.log(f"/metrics/{key}", rr.SeriesLines(names=s.name, colors=s.color), static=True)
        text = f"**{title}**\n\n{legend}" if title else legend
        rec.log("/legend", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)

    # ---------------------------------------------------------------- buffering

    def add(self, frame: Frame) -> None:
        """Buffer one sample; send the buffer every `flush_every` samples or `flush_wall_s`."""
        self.frames.append(frame)
        self.samples += 1
        now = time.monotonic()
        if len(self.frames) >= self.flush_every or now - self._flushed_at >= self.flush_wall_s:
            self.flush()
            self._flushed_at = now

    def flush(self) -> None:
        """Send every buffered frame as columns and flush the sinks."""
        if self.frames:
            self._send(self.frames)
            self.frames = []
        if not self._live:
            self.rec.flush()
            return
        try:
            self.rec.flush(timeout_sec=LIVE_FLUSH_S)
        except RuntimeError as exc:  # the viewer went away: keep writing the file
            log.warning(
                "rerun viewer unreachable (%s); live view stopped, the .rrd file "
                "(if any) is still written",
                exc,
            )
            self._live = False

    def close(self) -> None:
        """Send what is left, flush, and close the sinks (writes the file footer); idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self.flush()
        finally:
            self.rec.disconnect()

    # ---------------------------------------------------------------- columns

    def _send(self, frames: list[Frame]) -> None:
        times = np.array([f.t_s for f in frames])
        index = [rr.TimeColumn(TIMELINE, duration=times)]
        send = self.rec.send_columns
        if frames[0].msds_xy is not None:
            xy = np.concatenate([f.msds_xy for f in frames])
            cls = np.concatenate(
                [np.where(f.msd_served, MSD_SERVED, MSD_UNSERVED) for f in frames]
            ).astype(np.uint16)
            lengths = [len(f.msds_xy) for f in frames]
            send(
                "/world/msds",
                index,
                rr.Points3D.columns(positions=_lift(xy, 0.0), class_ids=cls).partition(lengths),
            )
        pos = np.concatenate([self._map_xyz(f) for f in frames])
        lengths = [len(f.maps_xy) for f in frames]
        cls = np.concatenate([f.map_class for f in frames]).astype(np.uint16)
        labels = self._map_labels(np.concatenate([f.map_ids for f in frames]))
        send(
            "/world/maps",
            index,
            rr.Points3D.columns(positions=pos, class_ids=cls, labels=labels).partition(lengths),
        )
        values = {
            k: np.concatenate([f.map_values[k] for f in frames]) for k in frames[0].map_values
        }
        if values:
            arrays = {k: pa.array(v) for k, v in values.items()}
            send("/world/maps", index, rr.AnyValues.columns(**arrays).partition(lengths))
        self._send_links(frames, index)
        xy = np.concatenate([f.centers_xy for f in frames])
        lengths = [len(f.centers_xy) for f in frames]
        labels = [f"c{k}" for f in frames for k in range(len(f.centers_xy))]
        centers = rr.Points3D.columns(positions=_lift(xy, CENTER_LIFT_M), labels=labels)
        send("/world/centers", index, centers.partition(lengths))
        if self.rings:
            self._send_rings(frames, index)
        for key in self.series:
            values = np.array([f.metrics.get(key, math.nan) for f in frames], dtype=float)
            send(f"/metrics/{key}", index, rr.Scalars.columns(scalars=values))
        self._send_events(frames)

    def _map_xyz(self, f: Frame) -> np.ndarray:
        """n×3 float32 MAP positions (altitude h unless the frame has its own)."""
        out = _lift(f.maps_xy, self.params.h)
        if f.maps_z is not None:
            out[:, 2] = f.maps_z
        return out

    def _map_labels(self, ids: np.ndarray) -> list[str]:
        """Id labels, cached as strings."""
        top = int(ids.max(initial=-1)) + 1
        if top > len(self._labels):
            self._labels += [str(k) for k in range(len(self._labels), top)]
        labels = self._labels
        return [labels[k] for k in ids.tolist()]

    def _strips(self, frames: list[Frame]) -> tuple[np.ndarray, list[int]]:
        """(k×2×3 link segments between the MAPs, strips per frame)."""
        parts = []
        for f in frames:
            xyz = self._map_xyz(f)
            seg = np.stack([xyz[f.link_i], xyz[f.link_j]], axis=1)
            parts.append(seg)
        return np.concatenate(parts), [len(p) for p in parts]

    def _send_links(self, frames: list[Frame], index: list) -> None:
        segments, lengths = self._strips(frames)
        strips = strips_arrow(segments)
        colors = ramp(np.concatenate([f.strength for f in frames]), STRENGTH_RAMP)
        self.rec.send_columns(
            "/world/links",
            index,
            rr.LineStrips3D.columns(strips=strips, colors=colors).partition(lengths),
        )
        if frames[0].delivery is None:
            return
        ratio = np.concatenate([f.delivery for f in frames])
        colors = ramp(np.nan_to_num(ratio, nan=0.0), DELIVERY_RAMP)
        colors[np.isnan(ratio)] = NO_DELIVERY_COLOR
        self.rec.send_columns(
            "/world/links/delivery",
            index,
            rr.LineStrips3D.columns(strips=strips, colors=colors).partition(lengths),
        )

    def _send_rings(self, frames: list[Frame], index: list) -> None:
        angle = np.linspace(0.0, 2 * np.pi, RING_SEGMENTS + 1)
        unit = np.stack([np.cos(angle), np.sin(angle)], axis=1) * self.params.r
        parts = []
        for f in frames:
            centre = f.maps_xy[f.map_class != MAP_FAILED]
            ring = np.zeros((len(centre), RING_SEGMENTS + 1, 3), dtype=np.float32)
            ring[:, :, :2] = centre[:, None, :] + unit[None, :, :]
            parts.append(ring)
        self.rec.send_columns(
            "/world/coverage",
            index,
            rr.LineStrips3D.columns(strips=strips_arrow(np.concatenate(parts))).partition(
                [len(p) for p in parts]
            ),
        )

    def _send_events(self, frames: list[Frame]) -> None:
        events = sorted((e for f in frames for e in f.events), key=lambda e: e[0])
        if not events:
            return
        self.rec.send_columns(
            "/events",
            [rr.TimeColumn(TIMELINE, duration=[e[0] for e in events])],
            rr.TextLog.columns(text=[e[2] for e in events], level=[e[1] for e in events]),
        )


def strips_arrow(segments: np.ndarray) -> pa.Array:
    """k×n×3 strips as a LineStrip3D arrow array, built in one go (rerun loops per strip)."""
    k, n = segments.shape[:2]
    inner = Vec3DBatch(np.ascontiguousarray(segments, dtype=np.float32).reshape(-1, 3))
    offsets = pa.array(np.arange(0, n * k + 1, n, dtype=np.int32))
    return pa.ListArray.from_arrays(
        offsets, inner.as_arrow_array(), type=LineStrip3DBatch._ARROW_DATATYPE
    )


def _lift(xy: np.ndarray, z: float) -> np.ndarray:
    """N×2 plane positions to N×3 float32 at height z."""
    out = np.empty((len(xy), 3), dtype=np.float32)
    out[:, :2] = xy
    out[:, 2] = z
    return out


# ---------------------------------------------------------------- from snapshots


class DeliveryWindow:
    """Per-link delivery ratio over a sliding window of cumulative (sent, delivered)
    counts, kept sparse: per sample the sorted link keys sender · L + receiver and their
    counts (`LinkCounters.pairs`), so 10 000 MAPs cost their links, not L²."""

    MAX_BYTES = 64_000_000

    def __init__(self, n_maps: int, samples: int) -> None:
        self.n_maps = n_maps
        self.samples = samples
        self.history: deque[tuple[np.ndarray, np.ndarray, np.ndarray]] = deque()

    @staticmethod
    def sparse(sent: np.ndarray, delivered: np.ndarray) -> tuple[np.ndarray, ...]:
        """(keys, sent, delivered) of the links of L×L count matrices (rows: senders)."""
        keys = np.flatnonzero(sent)
        return keys, sent.ravel()[keys], delivered.ravel()[keys]

    def ratio(self, counts: tuple[np.ndarray, ...], i: np.ndarray, j: np.ndarray):
        """Delivered / sent over both directions of each pair (i, j) since the window's
        first sample; NaN where none sent. counts = (sorted keys, sent, delivered)."""
        keys, sent, delivered = (np.asarray(a, dtype=np.int64) for a in counts)
        self.history.append((keys, sent, delivered))
        cap = max(2, self.MAX_BYTES // max(1, 24 * len(keys)))
        while len(self.history) > min(self.samples + 1, cap):
            self.history.popleft()
        k0, s0, d0 = self.history[0]
        i, j = np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64)
        return window_ratio(keys, sent, delivered, k0, s0, d0, i, j, self.n_maps)


def event_text(e: dict) -> tuple[str, str]:
    """(level, one line) of a run event."""
    kind = e.get("kind", "")
    if kind == "failure":
        maps = e.get("maps", [])
        ids = ", ".join(str(m) for m in maps)
        return "WARN", f"failure: {len(maps)} MAP(s) down: {ids}"
    if kind == "jamming_start":
        (x, y), r = e.get("center_m", (0, 0)), e.get("radius_m", math.nan)
        return "WARN", f"jamming starts: disk at ({x:g}, {y:g}) m, radius {r:g} m"
    if kind == "jamming_end":
        x, y = e.get("center_m", (0, 0))
        return "INFO", f"jamming ends: disk at ({x:g}, {y:g}) m"
    maps = ", ".join(str(m) for m in e.get("maps", []))
    if kind == "takeover":
        return "WARN", f"takeover: MAP {maps} flown by a MAVLink client"
    if kind == "handback":
        return "INFO", f"handback: MAP {maps} back to its {e.get('to', 'controller')}"
    if kind == "mode":
        return "INFO", f"mode: MAP {maps} now {e.get('mode', '?')}"
    if kind in ("armed", "disarmed"):
        return "INFO", f"{kind}: MAP {maps}" + (f" ({e['reason']})" if "reason" in e else "")
    if kind == "refused":
        n = len(e.get("vehicles", []))
        return "ERROR", f"{n} setpoint(s) refused: {e.get('reason', '?')}"
    return "INFO", f"{kind}: {e}"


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
    ) -> None:
        self.params = params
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
        self.window = DeliveryWindow(
            params.L, max(1, round(delivery_window_s / params.sample_period_s))
        )
        self._seen_events = 0
        self._pending: list[dict] = []
        self._components: int | None = None
        self._title = title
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
        prm, w = self.params, snap.world
        cls = np.full(prm.L, MAP_FAILED, dtype=np.uint16)
        users = np.full(prm.L, -1, dtype=np.int64)
        cls[snap.alive_idx] = np.where(snap.n_users > prm.n_max, MAP_OVER_CAPACITY, MAP_ALIVE)
        if snap.taken_over is not None:
            cls[snap.taken_over() & w.alive] = MAP_TAKEN_OVER
        users[snap.alive_idx] = snap.n_users
        s = snap.sample
        metrics = {
            "coverage": s.coverage,
            "info_penetration": s.info_penetration,
            "fiedler": s.fiedler,
            "alive_maps": s.alive_maps,
            "components": s.components,
        }
        if snap.extra is not None:
            metrics["radio_pdr"] = snap.extra.get("pdr", math.nan)
        taken = _Taken(
            t_s=snap.t_s,
            q=w.q.copy(),
            alive=w.alive.copy(),
            cls=cls,
            users=users,
            centers=np.array(w.centers, dtype=float),
            metrics=metrics,
            events=self._events(snap),
            counts=None if snap.link_counts is None else snap.link_counts(),
            msd_xy=self._msd_xy(w.y),
            served=self._served_inputs(snap),
        )
        self._submit(taken)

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
            )
        )

    def _msd_xy(self, y: np.ndarray) -> np.ndarray | None:
        """The drawn MSDs' positions (float32), or None if none are drawn."""
        if len(self._msds) == 0:
            return None
        return (y if len(self._msds) == len(y) else y[self._msds]).astype(np.float32)

    def _served_inputs(self, snap: Snapshot):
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

    def _events(self, snap: Snapshot) -> list[tuple[float, str, str]]:
        """Run events due by this sample (refusals summed per sample), graph splits/merges."""
        t = snap.t_s
        out: list[tuple[float, str, str]] = []
        if self._components is None:
            out.append((t, "INFO", f"start: {self._title}".rstrip(": ")))
        self._pending.extend(snap.events[self._seen_events :])
        self._seen_events = len(snap.events)
        due = [e for e in self._pending if e["t_s"] <= t + 1e-9]
        self._pending = [e for e in self._pending if e["t_s"] > t + 1e-9]
        refused: dict[str, set[int]] = {}
        counts: dict[str, int] = {}
        for e in due:
            if e["kind"] == "refused":
                reason = e.get("reason", "?")
                refused.setdefault(reason, set()).update(e.get("vehicles", []))
                counts[reason] = counts.get(reason, 0) + len(e.get("vehicles", []))
                continue
            out.append((float(e["t_s"]), *event_text(e)))
        for reason, vehicles in refused.items():
            out.append(
                (
                    t,
                    "ERROR",
                    f"{counts[reason]} setpoint(s) refused by {len(vehicles)} vehicle(s): {reason}",
                )
            )
        out.extend(self._graph_change(t, snap.sample.components, snap.sample.alive_maps))
        return out

    def _graph_change(self, t: float, comps: int, alive: int) -> list[tuple[float, str, str]]:
        """A partition or merge of the MAP graph since the previous sample."""
        prev, self._components = self._components, comps
        if prev is None:
            if comps > 1:
                return [(t, "INFO", f"MAP graph starts in {comps} components")]
            return []
        if comps > prev:
            return [
                (
                    t,
                    "WARN",
                    f"partition: MAP graph split into {comps} components "
                    f"(was {prev}; {alive} MAPs alive)",
                )
            ]
        if comps < prev:
            return [(t, "INFO", f"merge: MAP graph now {comps} component(s) (was {prev})")]
        return []

    def close(self) -> None:
        """Finish the samples handed over, write what is buffered, close the recording
        (also after an interruption: every sample taken is written)."""
        try:
            while self._jobs:
                self._jobs.popleft().result()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
            self.recorder.close()


# ---------------------------------------------------------------- reading back


def read_rrd(path: Path) -> dict[str, dict[str, tuple[np.ndarray, list]]]:
    """entity → component → (sim_time seconds, one value list per row), sorted by time.

    For tests and tools; static components get time NaN. Needs the file footer.
    """
    store = rr.chunk.RrdReader(str(path)).store()
    parts: dict[str, dict[str, list]] = {}
    for chunk in store.stream():
        rb = chunk.to_record_batch()
        names = rb.schema.names
        if TIMELINE in names:
            t = rb.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False) / 1e9
        else:
            t = np.full(rb.num_rows, np.nan)
        comps = parts.setdefault(chunk.entity_path, {})
        for name in names:
            if name == TIMELINE or name.startswith("rerun.controls"):
                continue
            comps.setdefault(name, []).append((t, rb.column(name).to_pylist()))
    out: dict[str, dict[str, tuple[np.ndarray, list]]] = {}
    for entity, comps in parts.items():
        out[entity] = {}
        for name, chunks in comps.items():
            t = np.concatenate([c[0] for c in chunks])
            values = [v for c in chunks for v in c[1]]
            order = np.argsort(t, kind="stable")
            out[entity][name] = (t[order], [values[k] for k in order])
    return out
