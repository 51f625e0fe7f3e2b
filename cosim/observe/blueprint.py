"""The rerun viewer's layout of a recording: camera, 3-D views, metric plots, event log.

The metric series (entity under /metrics, display name, colour) and which of them
share a plot are here too, as the plots are built from them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import rerun.blueprint as rrb

from cosim.core.params import Params
from cosim.observe import palette
from cosim.observe.frame import TIMELINE

Bounds = tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class Series:
    """A scalar series: entity under /metrics, display name, colour."""

    key: str
    name: str
    color: palette.RGB


SERIES = {
    s.key: s
    for s in (
        Series("coverage", "coverage", palette.SERIES["coverage"]),
        Series("info_penetration", "information penetration", palette.SERIES["info_penetration"]),
        Series("radio_pdr", "radio delivery ratio", palette.SERIES["radio_pdr"]),
        Series("fiedler", "Fiedler value λ2", palette.SERIES["fiedler"]),
        Series("alive_maps", "alive MAPs", palette.SERIES["alive_maps"]),
        Series("components", "connected components", palette.SERIES["components"]),
        Series("beacons_per_s", "beacons sent per second", palette.SERIES["beacons_per_s"]),
        Series("center_error_m", "mean centre error [m]", palette.SERIES["center_error_m"]),
        Series(
            "center_error_max_m", "worst centre error [m]", palette.SERIES["center_error_max_m"]
        ),
        Series(
            "center_disagreement_m",
            "centre disagreement [m]",
            palette.SERIES["center_disagreement_m"],
        ),
        Series(
            "consensus_bytes_per_s",
            "consensus bytes sent per second",
            palette.SERIES["consensus_bytes_per_s"],
        ),
    )
}
#: which series share a plot: (plot name, series keys, height share); no name: the names
#: of the series it holds (which of them a recording has varies)
PLOTS: tuple[tuple[str | None, tuple[str, ...], float], ...] = (
    (None, ("coverage", "info_penetration", "radio_pdr"), 2.0),
    ("Fiedler value λ2", ("fiedler",), 1.5),
    ("Alive MAPs", ("alive_maps",), 1.0),
    ("Connected components of the MAP graph", ("components",), 1.0),
    ("Beacons", ("beacons_per_s",), 1.0),
    (
        "Centres the MAPs hold vs the true ones [m]",
        ("center_error_m", "center_error_max_m", "center_disagreement_m"),
        1.5,
    ),
    ("Consensus traffic", ("consensus_bytes_per_s",), 1.0),
)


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


def _spatial(params: Params, delivery: bool, bounds: Bounds | None) -> rrb.Container | rrb.View:
    """The 3-D topology view, in a tab beside the radio delivery view if there is one."""
    grid = rrb.LineGrid3D(visible=True, spacing=10.0, color=palette.GRID)
    eye = camera(params, bounds)
    topo = rrb.Spatial3DView(
        name="Topology",
        origin="/world",
        contents=["+ /world/**", "- /world/links/delivery"],
        line_grid=grid,
        eye_controls=eye,
    )
    if not delivery:
        return topo
    radio = rrb.Spatial3DView(
        name="Radio delivery",
        origin="/world",
        contents=["+ /world/**", "- /world/links", "+ /world/links/delivery"],
        line_grid=grid,
        eye_controls=eye,
    )
    return rrb.Tabs(topo, radio, active_tab=0)


def _plots(series: tuple[str, ...]) -> tuple[list[rrb.TimeSeriesView], list[float]]:
    """(one time-series view per plot of `PLOTS` holding a recorded series, their heights)."""
    plots, shares = [], []
    for name, keys, share in PLOTS:
        present = [k for k in keys if k in series]
        if not present:
            continue
        axis = rrb.ScalarAxis(range=(0.0, 1.05)) if keys[0] == "coverage" else None
        title = name or " · ".join(SERIES[k].name for k in present)
        shares.append(share)
        plots.append(
            rrb.TimeSeriesView(
                name=title,
                origin="/metrics",
                contents=[f"/metrics/{k}" for k in present],
                axis_y=axis,
                plot_legend=rrb.PlotLegend(rrb.Corner2D.RightBottom),
            )
        )
    return plots, shares


def blueprint(
    params: Params, series: tuple[str, ...], delivery: bool, bounds: Bounds | None = None
) -> rrb.Blueprint:
    """3-D topology (and radio delivery) beside the metric plots and the event log."""
    left = rrb.Vertical(
        _spatial(params, delivery, bounds),
        rrb.TextDocumentView(origin="/legend", name="Legend"),
        row_shares=[4, 1],
    )
    plots, shares = _plots(series)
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
