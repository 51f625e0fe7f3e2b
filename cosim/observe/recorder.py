"""The rerun sink of a run or a replay: `TopologyRecorder` writes frames to a file and/or a viewer.

The entity layout (the live run and the tlog replay share it):

    /world/msds             Points3D at z = 0, class served / unserved
    /world/maps             Points3D at z = h, id labels, class alive / over capacity / failed
                            (failed MAPs stay at their last place)
    /world/links            LineStrips3D, one per MAP pair with a_ij > 0, coloured by a_ij
    /world/links/delivery   (co-simulation) the same strips coloured by the measured
                            delivery ratio of the link over the last `delivery_window_s`
    /world/centers          Points3D at z = 0: cluster centres
    /world/centers/held     LineStrips3D: faint crosses, the centres each alive MAP holds
                            (consensus estimates, or the last a lost ground station
                            sent), class = cluster label; none where they are the truth
    /world/coverage         (optional) LineStrips3D: ground ring of radius r per alive MAP
    /metrics/<name>         Scalars with static names and colours
    /events                 TextLog: failures, jamming, partitions / merges, refusals

Per-sample `log` calls are slow, so the recorder keeps each sample's arrays in memory and
sends them with `send_columns` every `flush_every` samples (or `flush_wall_s` of wall
time) and at close, then flushes the sink: an interrupted run loses nothing it sampled,
and `close` writes the file footer.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.components import LineStrip3DBatch
from rerun.encodings import Vec3DBatch

from cosim.core.params import Params
from cosim.observe import palette
from cosim.observe.blueprint import SERIES, Bounds, blueprint
from cosim.observe.frame import (
    MAP_ALIVE,
    MAP_FAILED,
    MAP_OVER_CAPACITY,
    MAP_TAKEN_OVER,
    MSD_SERVED,
    MSD_UNSERVED,
    TIMELINE,
    Frame,
)

log = logging.getLogger(__name__)

APP_ID = "mavswarm-cosim"

MSD_CLASSES = (
    rr.AnnotationInfo(id=MSD_SERVED, label="served MSD", color=palette.SERVED_MSD),
    rr.AnnotationInfo(id=MSD_UNSERVED, label="unserved MSD", color=palette.UNSERVED_MSD),
)
MAP_CLASSES = (
    rr.AnnotationInfo(id=MAP_ALIVE, label="MAP", color=palette.MAP_ALIVE),
    rr.AnnotationInfo(
        id=MAP_OVER_CAPACITY, label="MAP over capacity", color=palette.MAP_OVER_CAPACITY
    ),
    rr.AnnotationInfo(id=MAP_FAILED, label="failed MAP", color=palette.MAP_FAILED),
    rr.AnnotationInfo(
        id=MAP_TAKEN_OVER, label="MAP flown by a client", color=palette.MAP_TAKEN_OVER
    ),
)

LABELS_MAX = 200  # MAPs up to which their id labels are drawn (always on hover)
LIVE_FLUSH_S = 3.0  # a viewer that does not take the data within this is given up
MSD_RADIUS, MAP_RADIUS, CENTER_RADIUS = -1.5, -5.0, -9.0  # negative: UI points
CENTER_LIFT_M = 0.3  # centres drawn just above the MSDs they sit among
HELD_RADIUS = -0.6  # the held centres' cross strokes (UI points: thin at any zoom)
HELD_ARM_R = 0.08  # half a cross's width, as a fraction of the range r
LINK_RADIUS, RING_RADIUS = -0.75, -0.5
RING_SEGMENTS = 32

LEGEND = """\
**MSDs** (ground): blue served · red unserved. **MAPs** (altitude h, id labels): green alive ·
yellow over capacity (> N_max users) · grey failed, left where it failed · blue flown by a
MAVLink client or its mission (`cosim serve`). **Magenta** c0…: cluster centres; **faint
magenta crosses**: the centres each MAP holds where they are not the true ones (consensus
estimates, or the last a lost ground station sent). **Links**: MAP pairs with a_ij > 0,
dim = weak … bright cyan = 1.
**Radio delivery** tab: the links coloured by measured beacon delivery over the last second,
red 0 · amber ½ · green 1 · grey nothing sent. Drag to orbit, scroll to zoom, double-click
to reset the camera; hover a MAP for its user count.
"""


class RecordingError(ValueError):
    """A recording that cannot be started (e.g. --spawn without a display); one line."""


def ramp(values: np.ndarray, stops: tuple) -> np.ndarray:
    """RGBA uint8 colours of values by piecewise-linear interpolation between colour stops."""
    xs = [s[0] for s in stops]
    out = np.full((len(values), 4), 255, dtype=np.uint8)
    for c in range(3):
        out[:, c] = np.interp(values, xs, [s[1][c] for s in stops]).astype(np.uint8)
    return out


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
        self._held_sent = False  # held centres sent yet (`_send_held`)
        self._closed = False
        self._flushed_at = time.monotonic()
        self._log_static(title, legend)

    def _open_sinks(self, path: Path | None, spawn: bool, bp: rrb.Blueprint) -> None:
        """Connect the recording to a spawned viewer and/or the file; errors in one line."""
        sinks: list[Any] = []
        self._live = spawn
        if spawn:
            sinks.append(self._spawn_viewer())
        try:
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.open("wb").close()  # fail here, in one line, not inside the sink
                sinks.append(rr.FileSink(str(path)))
            self.rec.set_sinks(*sinks, default_blueprint=bp)
        except (OSError, RuntimeError) as exc:
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
            raise RecordingError(f"--rrd {path}: cannot be written: {reason}") from None

    def _spawn_viewer(self) -> rr.GrpcSink:
        """Start the rerun viewer (a display is needed) and the sink that streams to it."""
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
        return rr.GrpcSink()

    def _log_static(self, title: str, legend: str) -> None:
        """What holds for the whole recording: axes, classes, radii, series, legend."""
        self._log_world_static()
        rec = self.rec
        for key in self.series:
            s = SERIES[key]
            rec.log(f"/metrics/{key}", rr.SeriesLines(names=s.name, colors=s.color), static=True)
        text = f"**{title}**\n\n{legend}" if title else legend
        rec.log("/legend", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)

    def _log_world_static(self) -> None:
        """The 3-D scene's axes, annotation classes, point radii and fixed colours."""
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
            rr.Points3D.from_fields(radii=CENTER_RADIUS, colors=palette.CENTER),
            static=True,
        )
        strips = rr.LineStrips3D.from_fields(radii=LINK_RADIUS)
        rec.log("/world/links", strips, static=True)
        if self.delivery:
            rec.log("/world/links/delivery", strips, static=True)
        if self.rings:
            rec.log(
                "/world/coverage",
                rr.LineStrips3D.from_fields(radii=RING_RADIUS, colors=palette.COVERAGE_RING),
                static=True,
            )

    def _log_held_static(self) -> None:
        """The held centres' look, logged with their first crosses: thin faint-magenta
        strokes, one class per cluster label (hover: which centre, and the MAP holding
        it); labels never drawn (L·k of them)."""
        classes = [
            rr.AnnotationInfo(id=c, label=f"c{c} held by a MAP", color=palette.HELD_CENTER)
            for c in range(self.params.k)
        ]
        self.rec.log("/world/centers/held", rr.AnnotationContext(classes), static=True)
        self.rec.log(
            "/world/centers/held",
            rr.LineStrips3D.from_fields(
                radii=HELD_RADIUS, colors=palette.HELD_CENTER, show_labels=False
            ),
            static=True,
        )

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
        """Send the frames' MSDs, MAPs, links, centres, rings, metrics and events."""
        index = [rr.TimeColumn(TIMELINE, duration=np.array([f.t_s for f in frames]))]
        drawn = [f for f in frames if f.msds_xy is not None]  # a long session's: some
        if len(drawn) == len(frames):
            self._send_msds(frames, index)
        elif drawn:
            self._send_msds(drawn, [rr.TimeColumn(TIMELINE, duration=[f.t_s for f in drawn])])
        self._send_maps(frames, index)
        self._send_links(frames, index)
        self._send_centers(frames, index)
        self._send_held(frames, index)
        if self.rings:
            self._send_rings(frames, index)
        for key in self.series:
            values = np.array([f.metrics.get(key, math.nan) for f in frames], dtype=float)
            self.rec.send_columns(f"/metrics/{key}", index, rr.Scalars.columns(scalars=values))
        self._send_events(frames)

    def _send_msds(self, frames: list[Frame], index: list) -> None:
        """The drawn MSDs on the ground, classed served or unserved."""
        xy = np.concatenate([f.msds_xy for f in frames])
        cls = np.concatenate(
            [np.where(f.msd_served, MSD_SERVED, MSD_UNSERVED) for f in frames]
        ).astype(np.uint16)
        lengths = [len(f.msds_xy) for f in frames]
        points = rr.Points3D.columns(positions=_lift(xy, 0.0), class_ids=cls)
        self.rec.send_columns("/world/msds", index, points.partition(lengths))

    def _send_maps(self, frames: list[Frame], index: list) -> None:
        """The MAPs at their altitude, with class, id label and the values shown on hover."""
        pos = np.concatenate([self._map_xyz(f) for f in frames])
        lengths = [len(f.maps_xy) for f in frames]
        cls = np.concatenate([f.map_class for f in frames]).astype(np.uint16)
        labels = self._map_labels(np.concatenate([f.map_ids for f in frames]))
        points = rr.Points3D.columns(positions=pos, class_ids=cls, labels=labels)
        self.rec.send_columns("/world/maps", index, points.partition(lengths))
        values = {
            k: np.concatenate([f.map_values[k] for f in frames]) for k in frames[0].map_values
        }
        if values:
            arrays = {k: pa.array(v) for k, v in values.items()}
            hover = rr.AnyValues.columns(**arrays).partition(lengths)
            self.rec.send_columns("/world/maps", index, hover)

    def _send_centers(self, frames: list[Frame], index: list) -> None:
        """The cluster centres, labelled c0, c1, …, just above the ground."""
        xy = np.concatenate([f.centers_xy for f in frames])
        lengths = [len(f.centers_xy) for f in frames]
        labels = [f"c{k}" for f in frames for k in range(len(f.centers_xy))]
        centers = rr.Points3D.columns(positions=_lift(xy, CENTER_LIFT_M), labels=labels)
        self.rec.send_columns("/world/centers", index, centers.partition(lengths))

    def _send_held(self, frames: list[Frame], index: list) -> None:
        """The centres the MAPs hold, as faint crosses (two strokes each) at the true
        centres' height; a frame without any clears the previous ones. Nothing is sent
        until a frame has some (a run whose MAPs always hold the truth, or a replay, has
        no such entity)."""
        if all(f.held_xy is None for f in frames):
            return
        held = [_held_of(f) for f in frames]
        lengths = [2 * len(h[0]) for h in held]
        if not self._held_sent:
            if not any(lengths):
                return
            self._log_held_static()
            self._held_sent = True
        xy, label, maps = (np.concatenate(part) for part in zip(*held, strict=True))
        strips = strips_arrow(cross_strokes(xy, HELD_ARM_R * self.params.r, CENTER_LIFT_M))
        label = np.repeat(label, 2).astype(np.uint16)
        crosses = rr.LineStrips3D.columns(strips=strips, class_ids=label)
        self.rec.send_columns("/world/centers/held", index, crosses.partition(lengths))
        maps = np.repeat(maps, 2).astype(np.int64)
        hover = rr.AnyValues.columns(map=pa.array(maps)).partition(lengths)
        self.rec.send_columns("/world/centers/held", index, hover)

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
        """The links coloured by strength a_ij, and by measured delivery when there is one."""
        segments, lengths = self._strips(frames)
        strips = strips_arrow(segments)
        colors = ramp(np.concatenate([f.strength for f in frames]), palette.STRENGTH_RAMP)
        self.rec.send_columns(
            "/world/links",
            index,
            rr.LineStrips3D.columns(strips=strips, colors=colors).partition(lengths),
        )
        if frames[0].delivery is None:
            return
        ratio = np.concatenate([f.delivery for f in frames])
        colors = ramp(np.nan_to_num(ratio, nan=0.0), palette.DELIVERY_RAMP)
        colors[np.isnan(ratio)] = palette.NO_DELIVERY
        self.rec.send_columns(
            "/world/links/delivery",
            index,
            rr.LineStrips3D.columns(strips=strips, colors=colors).partition(lengths),
        )

    def _send_rings(self, frames: list[Frame], index: list) -> None:
        """A ground ring of radius r around each MAP that has not failed."""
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

    def add_events(self, events: list[tuple[float, str, str]]) -> None:
        """Event lines that came after the last frame (a run sampled more often than it
        is recorded ends between two recorded samples): sent now, with what is buffered."""
        self.flush()
        self._send_lines(events)

    def _send_events(self, frames: list[Frame]) -> None:
        """The frames' events, in time order, on the event log."""
        self._send_lines([e for f in frames for e in f.events])

    def _send_lines(self, lines: list[tuple[float, str, str]]) -> None:
        """(t_s, level, text) lines, in time order, on the event log."""
        events = sorted(lines, key=lambda e: e[0])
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


def _held_of(f: Frame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions, labels, MAP ids) of a frame's held centres; empty if it has none."""
    if f.held_xy is None or f.held_label is None or f.held_map is None:
        return np.empty((0, 2)), np.empty(0, np.intp), np.empty(0, np.intp)
    return f.held_xy, f.held_label, f.held_map


def cross_strokes(xy: np.ndarray, arm: float, z: float) -> np.ndarray:
    """(2n)×2×3 float32 strokes of an × of half-width `arm` around each of n points at
    height z: for point p, the strokes p−(a, a) → p+(a, a), then p−(a, −a) → p+(a, −a)."""
    diag = np.array([[[-arm, -arm], [arm, arm]], [[-arm, arm], [arm, -arm]]])  # (2, 2, 2)
    out = np.empty((len(xy), 2, 2, 3), dtype=np.float32)
    out[..., :2] = xy[:, None, None, :] + diag[None]
    out[..., 2] = z
    return out.reshape(-1, 2, 3)


def _lift(xy: np.ndarray, z: float) -> np.ndarray:
    """N×2 plane positions to N×3 float32 at height z."""
    out = np.empty((len(xy), 3), dtype=np.float32)
    out[:, :2] = xy
    out[:, 2] = z
    return out
