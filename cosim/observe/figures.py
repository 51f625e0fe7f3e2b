"""Run figures (PNG): the metric time series and top views of the swarm at a few times.

`SnapshotObserver` keeps the world at ~6 chosen sample times (start, just before and
just after each failure, during recovery, the end) and writes them to
DIR/snapshots.npz at close, so `cosim plot DIR` can redraw `snapshots.png` later.
`metrics.png` comes from DIR/metrics.csv, failure times from DIR/summary.json.
Drawn with matplotlib's object API on the Agg canvas (no pyplot: faster to import).
What a picture shows of one sample (`link_pairs`, `served_mask`) is in `views`, shared
with the rerun recording.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cosim.core.params import Params
from cosim.core.types import Snapshot
from cosim.observe import palette
from cosim.observe.output import read_metrics
from cosim.observe.palette import hex_color

if TYPE_CHECKING:
    from matplotlib.figure import Figure
from cosim.observe.views import link_pairs, served_mask

log = logging.getLogger(__name__)

SNAPSHOTS = "snapshots.npz"
MAX_PANELS = 6

# the palette's colours (shared with the rerun recording), as matplotlib takes them
MSD_SERVED, MSD_UNSERVED = hex_color(palette.SERVED_MSD), hex_color(palette.UNSERVED_MSD)
MAP_ALIVE, MAP_OVER = hex_color(palette.MAP_ALIVE), hex_color(palette.MAP_OVER_CAPACITY)
MAP_FAILED, CENTER = hex_color(palette.MAP_FAILED), hex_color(palette.CENTER)
LINK, EVENT = hex_color(palette.FIGURE_LINK), hex_color(palette.EVENT_MARK)
SERIES = {key: hex_color(rgb) for key, rgb in palette.SERIES.items()}


class FigureError(ValueError):
    """A directory that holds nothing to plot; the message is one line for the user."""


def snapshot_times(params: Params) -> list[float]:
    """Sample times to draw: start, before/after each failure, recovery, end (≤ 6)."""
    end, dt = params.duration_s, params.sample_period_s
    fails = sorted({e.t_s for e in params.failures if e.t_s <= end})
    if not fails:
        return [round(float(t), 9) for t in np.linspace(0.0, end, MAX_PANELS)]
    times = [0.0]
    for f in fails:
        times += [max(0.0, f - dt), f]
    times.append((fails[-1] + end) / 2)
    times.append(end)
    if len(times) < MAX_PANELS:
        times.insert(1, fails[0] / 2)
    times = sorted({round(t, 9) for t in times})
    if len(times) > MAX_PANELS:  # many failures: keep start, end and the failures' after-views
        keep = [times[0], *fails[: MAX_PANELS - 2], times[-1]]
        times = sorted({round(t, 9) for t in keep})
    return times


class SnapshotObserver:
    """Runner observer: keeps the world at the `snapshot_times` and saves them at close."""

    def __init__(self, path: Path, params: Params) -> None:
        self.path = path
        self.params = params
        self.targets = snapshot_times(params)
        self.kept: list[dict[str, np.ndarray]] = []

    def on_sample(self, snap: Snapshot) -> None:
        """Keep this sample if it is the first at or after the next target time."""
        if not self.targets or snap.t_s < self.targets[0] - 1e-9:
            return
        while self.targets and snap.t_s >= self.targets[0] - 1e-9:
            self.targets.pop(0)
        prm, w = self.params, snap.world
        over = np.zeros(prm.L, dtype=bool)
        over[snap.alive_idx] = snap.n_users > prm.n_max
        i, j, a = link_pairs(w.q, w.alive, prm)
        self.kept.append(
            {
                "t_s": np.float64(snap.t_s),
                "y": w.y.astype(np.float32),
                "served": served_mask(snap, prm),
                "q": w.q.astype(np.float32),
                "alive": w.alive.copy(),
                "over": over,
                "centers": np.array(w.centers, dtype=float),
                "link_i": i,
                "link_j": j,
                "strength": a,
                "coverage": np.float64(snap.sample.coverage),
            }
        )

    def close(self) -> None:
        """Write DIR/snapshots.npz (also after an interrupted run)."""
        if not self.kept:
            return
        n = [len(k["link_i"]) for k in self.kept]
        data = {
            name: np.stack([k[name] for k in self.kept])
            for name in ("t_s", "y", "served", "q", "alive", "over", "centers", "coverage")
        }
        for name in ("link_i", "link_j", "strength"):
            data[name] = np.concatenate([k[name] for k in self.kept])
        data["link_offsets"] = np.r_[0, np.cumsum(n)]
        data["r"] = np.float64(self.params.r)
        np.savez_compressed(self.path, **data)


# ---------------------------------------------------------------- drawing


def _figure(width_in: float, height_in: float) -> Figure:
    """A matplotlib Figure on an Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _events(out_dir: Path) -> tuple[list[tuple[float, str]], list[tuple[float, float]], str]:
    """(failures as (t, label), jamming intervals, title) from summary.json if present."""
    path = out_dir / "summary.json"
    if not path.is_file():
        return [], [], out_dir.name
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return [], [], out_dir.name
    prm = summary.get("parameters", {})
    fails = [
        (float(f["t_s"]), f"{100 * f.get('fraction', 0):.0f} % {f.get('kind', '')} failure")
        for f in prm.get("failures", [])
    ]
    jams = [(float(j["t_start_s"]), float(j["t_end_s"])) for j in prm.get("jamming", [])]
    title = (
        f"{summary.get('scenario', out_dir.name)} · seed {summary.get('seed', '?')} · "
        f"{summary.get('mode', '')}"
    )
    if summary.get("interrupted"):
        title += " · interrupted"
    return fails, jams, title


def _mark(ax, fails: list[tuple[float, str]], jams: list[tuple[float, float]]) -> None:
    """Failure times as dashed red lines, jamming as a shaded span."""
    for t, _ in fails:
        ax.axvline(t, color=EVENT, ls="--", lw=1.2)
    for t0, t1 in jams:
        ax.axvspan(t0, t1, color=EVENT, alpha=0.08, lw=0)


def metrics_figure(out_dir: Path) -> Path:
    """DIR/metrics.png: coverage, penetration (and delivery), Fiedler value, alive MAPs."""
    path = out_dir / "metrics.png"
    metrics_plot(out_dir).savefig(path)
    return path


def metrics_plot(out_dir: Path) -> Figure:
    """The Figure of metrics.png, drawn from DIR/metrics.csv (each series labelled)."""
    csv = out_dir / "metrics.csv"
    if not csv.is_file():
        raise FigureError(f"{out_dir}: no metrics.csv to plot")
    from matplotlib.ticker import MaxNLocator

    m = read_metrics(csv)
    if len(m.get("t_s", [])) == 0:
        raise FigureError(f"{csv}: no samples")
    fails, jams, title = _events(out_dir)
    t = m["t_s"]
    fig = _figure(8.0, 7.5)
    axes = fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1.2, 1.2]})
    ax = axes[0]
    ax.plot(t, m["coverage"], color=SERIES["coverage"], lw=1.6, label="coverage")
    ax.plot(
        t, m["info_penetration"], color=SERIES["info_penetration"], lw=1.6,
        label="information penetration",
    )  # fmt: skip
    if "pdr" in m and np.isfinite(m["pdr"]).any():
        ax.plot(t, m["pdr"], color=SERIES["radio_pdr"], lw=1.0, alpha=0.8,
                label="radio delivery ratio")  # fmt: skip
    ax.set_ylim(0, 1.02)
    ax.set_ylabel("fraction")
    ax.legend(loc="lower left", fontsize=8)
    axes[1].plot(t, m["fiedler"], color=SERIES["fiedler"], lw=1.4, label="Fiedler value λ2")
    axes[1].set_ylabel("Fiedler value λ2")
    top = float(np.nanmax(m["fiedler"])) if np.isfinite(m["fiedler"]).any() else 0.0
    axes[1].set_ylim(0, top * 1.1 if top > 0 else 1e-2)
    axes[2].step(t, m["alive_maps"], where="post", color=SERIES["alive_maps"], lw=1.4,
                 label="alive MAPs")  # fmt: skip
    axes[2].set_ylabel("alive MAPs")
    axes[2].set_ylim(0, max(1.0, float(np.nanmax(m["alive_maps"]))) * 1.08)
    if "components" in m:
        ax2 = axes[2].twinx()
        ax2.step(
            t, m["components"], where="post", color=SERIES["components"], lw=1.0, alpha=0.7,
            label="components",
        )  # fmt: skip
        ax2.set_ylabel("components", color=SERIES["components"])
        ax2.set_ylim(0, max(2.0, float(np.nanmax(m["components"]))) * 1.1)
        ax2.yaxis.set_major_locator(MaxNLocator(integer=True))
    axes[-1].set_xlabel("simulated time [s]")
    for a in axes:
        a.grid(alpha=0.3)
        _mark(a, fails, jams)
    for tf, label in fails:
        axes[0].annotate(
            label,
            (tf, 0.04),
            xytext=(4, 0),
            textcoords="offset points",
            color=EVENT,
            fontsize=8,
        )
    for t0, _ in jams:
        axes[0].annotate(
            "jamming",
            (t0, 0.96),
            xytext=(4, 0),
            textcoords="offset points",
            color=EVENT,
            fontsize=8,
            alpha=0.8,
        )
    fig.suptitle(title, fontsize=10)
    fig.subplots_adjust(left=0.1, right=0.91, bottom=0.07, top=0.94, hspace=0.08)
    return fig


def snapshots_figure(out_dir: Path) -> Path:
    """DIR/snapshots.png: top views of MSDs, MAPs and links at the saved times."""
    path = out_dir / "snapshots.png"
    snapshots_plot(out_dir).savefig(path)
    return path


#: MSDs a snapshot panel draws at most (a fixed 1-in-k subset beyond)
FIGURE_MSD_MAX = 20_000


@dataclass(frozen=True)
class Look:
    """Marker sizes of a snapshot panel for a world of M MSDs and L MAPs: the paper's
    look up to 80 MAPs and 20 000 MSDs; beyond, MSDs thinned and MAPs shrunk so a
    swarm of thousands shows its structure instead of a carpet of markers."""

    stride: int  # every stride-th MSD is drawn
    msd_ms: float
    msd_alpha: float
    map_s: float  # MAP marker area (pt²)
    edge_w: float
    link_w: float  # link width factor


def _look(n_msds: int, n_maps: int) -> Look:
    """The `Look` of a panel of n_msds MSDs and n_maps MAPs."""
    stride = max(1, math.ceil(n_msds / FIGURE_MSD_MAX))
    shrink = min(1.0, math.sqrt(80.0 / max(n_maps, 1)))
    big = stride > 1
    return Look(
        stride=stride,
        msd_ms=1.2 if big else 1.5,
        msd_alpha=0.6 if big else 1.0,
        map_s=16.0 * shrink,
        edge_w=0.3 if shrink > 0.5 else 0.0,
        link_w=max(shrink, 0.3),
    )


def snapshots_plot(out_dir: Path) -> Figure:
    """The Figure of snapshots.png, drawn from DIR/snapshots.npz (artists labelled by what
    they show: served MSD, unserved MSD, MAP, MAP over capacity, failed MAP, centre, links)."""
    npz = out_dir / SNAPSHOTS
    if not npz.is_file():
        raise FigureError(f"{out_dir}: no {SNAPSHOTS} to plot (run with --out first)")
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    d = np.load(npz)
    n = len(d["t_s"])
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig = _figure(4.0 * cols, 3.9 * rows + 0.9)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True, sharey=True).ravel()
    lo = np.minimum(d["y"].min(axis=(0, 1)), d["q"].min(axis=(0, 1))) - 5
    hi = np.maximum(d["y"].max(axis=(0, 1)), d["q"].max(axis=(0, 1))) + 5
    off = d["link_offsets"]
    look = _look(d["y"].shape[1], d["q"].shape[1])
    for k in range(n):
        ax = axes[k]
        y, q, alive, over = d["y"][k], d["q"][k], d["alive"][k], d["over"][k]
        served = d["served"][k]
        y, served = y[:: look.stride], served[:: look.stride]  # a fixed 1-in-k subset
        msd = {"ls": "", "marker": ".", "mew": 0, "alpha": look.msd_alpha}
        if look.stride > 1:  # a big world: unserved first, so neither hides the other's mass
            ax.plot(*y[~served].T, ms=look.msd_ms, color=MSD_UNSERVED, gid="unserved", **msd)
            ax.plot(*y[served].T, ms=look.msd_ms, color=MSD_SERVED, gid="served", **msd)
        else:
            ax.plot(*y[served].T, ms=1.5, color=MSD_SERVED, gid="served", **msd)
            ax.plot(*y[~served].T, ms=2.5, color=MSD_UNSERVED, gid="unserved", **msd)
        sl = slice(off[k], off[k + 1])
        i, j, a = d["link_i"][sl], d["link_j"][sl], d["strength"][sl]
        segs = np.stack([q[i], q[j]], axis=1)
        links = LineCollection(
            segs, colors=LINK, linewidths=look.link_w * (0.3 + 0.9 * a), alpha=0.7
        )
        links.set_gid("links")
        ax.add_collection(links)
        ok = alive & ~over
        mark = {"edgecolors": "k", "linewidths": look.edge_w, "zorder": 3}
        ax.scatter(*q[ok].T, s=look.map_s, c=MAP_ALIVE, gid="map", **mark)
        ax.scatter(*q[alive & over].T, s=look.map_s, c=MAP_OVER, gid="map over capacity", **mark)
        ax.scatter(*q[~alive].T, s=1.4 * look.map_s, c=MAP_FAILED, marker="x", zorder=3,
                   linewidths=1.2 * look.link_w + 0.3, gid="failed map")  # fmt: skip
        ax.scatter(*d["centers"][k].T, s=70, c=CENTER, marker="+", linewidths=1.8, zorder=4,
                   gid="centre")  # fmt: skip
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal", adjustable="box")
        ax.tick_params(labelsize=7)
        ax.set_title(
            f"t = {float(d['t_s'][k]):g} s · coverage {float(d['coverage'][k]):.2f} · "
            f"{int(alive.sum())} MAPs",
            fontsize=9,
        )
    for ax in axes[n:]:
        ax.set_visible(False)
    handles = [
        Line2D([], [], ls="", marker="o", ms=4, color=MSD_SERVED, label="served MSD"),
        Line2D([], [], ls="", marker="o", ms=4, color=MSD_UNSERVED, label="unserved MSD"),
        Line2D([], [], ls="", marker="o", ms=6, color=MAP_ALIVE, mec="k", label="MAP"),
        Line2D([], [], ls="", marker="o", ms=6, color=MAP_OVER, mec="k", label="MAP over capacity"),
        Line2D([], [], ls="", marker="x", ms=6, color=MAP_FAILED, label="failed MAP"),
        Line2D([], [], ls="", marker="+", ms=9, color=CENTER, mew=1.8, label="cluster centre"),
        Line2D([], [], color=LINK, lw=1, label="link (width ∝ a_ij)"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    _, _, title = _events(out_dir)
    if look.stride > 1:
        title += f" · MSDs: 1 in {look.stride} shown (coverage counts all)"
    fig.suptitle(f"{title} · top views, x and y in m", fontsize=10)
    fig.subplots_adjust(left=0.05, right=0.99, bottom=0.09, top=0.92, wspace=0.06, hspace=0.14)
    return fig


def render(out_dir: Path) -> list[Path]:
    """Both figures of a run directory (snapshots.png only if snapshots.npz exists)."""
    paths = [metrics_figure(out_dir)]
    if (out_dir / SNAPSHOTS).is_file():
        paths.append(snapshots_figure(out_dir))
    return paths
