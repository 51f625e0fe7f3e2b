"""The reproduction's figures: resilience against time, the comparison against L, the
three methods' configurations side by side and the ground-outage experiment against
time, each written as a PNG.

Bands are the 95 % bootstrap percentile intervals over seeds of `stats.mean_ci`, the
same as the claims table's CIs, so they stay within the metric's range. Each band is
drawn translucent with an outline in its curve's hue and style; each figure's title
gives the seed count and its caption the interval. The PNG's Title and Description
carry the same text (read back by the tests).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.app.reproduce.experiments import CONFIG_L, METRICS, Config, Variant
from cosim.app.reproduce.outage import FAILURE_FRACTION, Outage, arms
from cosim.app.reproduce.stats import (
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    CI_METHOD,
    CI_SHORT,
    mean_ci,
)
from cosim.observe import palette
from cosim.observe.palette import hex_color

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

LABELS = {"coverage": "coverage", "info_penetration": "information penetration",
          "fiedler": "Fiedler value λ₂"}  # fmt: skip
METHOD_COLORS = {name: hex_color(rgb) for name, rgb in palette.METHODS.items()}
LINE_STYLES = {"repulsive": "-", "lattice": "--", "cosim": ":", "consensus": "-."}
VARIANT_STYLES = {k: (ls, hex_color(palette.VARIANTS[k])) for k, ls in LINE_STYLES.items()}
SETTING_COLORS = {k: hex_color(rgb) for k, rgb in palette.CENTER_SETTINGS.items()}
BAND_ALPHA = 0.12  # the fill; where bands overlap, their outlines keep each one legible
CAPTION = (f"Line: mean over seeds. Band: {CI_METHOD} ({BOOTSTRAP_RESAMPLES} resamples, "
           f"seed {BOOTSTRAP_SEED}); it stays within the seeds' range, so within the "
           "metric's.")  # fmt: skip
OUTAGE_LABELS = {"center_error_m": "centre error [m]", "coverage": "coverage"}


def _figure(
    width: float = 7.0, height: float = 4.2, cols: int = 1, sharey: bool = True, rows: int = 1
) -> tuple[Figure, Any]:
    """A matplotlib figure on the Agg canvas (no display) and its axes (a flat array, row by
    row, if there is more than one)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharey=sharey, squeeze=False).ravel()
    return fig, axes if len(axes) > 1 else axes[0]


def _save(fig: Figure, path: Path, dpi: float | None = None, title: str = "",
          caption: str = CAPTION) -> Path:  # fmt: skip
    """Lay the figure out, the caption (if any) beneath it, and write it to `path` (PNG,
    the title and caption also as its Title and Description)."""
    if caption:
        fig.text(0.01, 0.005, caption, fontsize=7, ha="left", va="bottom", wrap=True)
        fig.tight_layout(rect=(0, 0.045, 1, 1))
    else:
        fig.tight_layout()
    fig.savefig(path, dpi=dpi, metadata={"Title": title, "Description": caption})
    return path


def _drawn_before(v: np.ndarray, drawn: list[np.ndarray]) -> np.ndarray:
    """Per sample: whether every seed of `v` (seeds, samples) equals those of a curve
    drawn before — the same runs before a failure or an outage, whose band is already
    there (NaN equals NaN)."""
    same = np.zeros(v.shape[-1], dtype=bool)
    for ref in drawn:
        if ref.shape == v.shape:
            same |= np.all((v == ref) | (np.isnan(v) & np.isnan(ref)), axis=0)
    return same


def _draw_new_band(ax: Axes, x: Any, v: np.ndarray, drawn: list[np.ndarray], color: Any,
                   ls: str) -> None:  # fmt: skip
    """The band of `v` over seeds, left out where a curve drawn before has the same seeds;
    `v` is added to `drawn`."""
    _, lo, hi = mean_ci(v)
    same = _drawn_before(v, drawn)
    _draw_band(ax, x, np.where(same, np.nan, lo), np.where(same, np.nan, hi), color, ls)
    drawn.append(v)


def _draw_band(ax: Axes, x: Any, lo: Any, hi: Any, color: Any, ls: str = "-") -> None:
    """A band: a light fill and an outline (its curve's hue and line style) at both edges;
    NaN (or masked) samples leave a gap."""
    ax.fill_between(x, lo, hi, color=color, alpha=BAND_ALPHA, lw=0)
    for edge in (lo, hi):
        ax.plot(x, edge, color=color, lw=0.6, ls=ls, alpha=0.8)


# ---------------------------------------------------------------- resilience against time


def _resilience_panel(
    ax: Axes, cells: dict[str, dict], metric: str, cfg: Config, v: Variant
) -> None:
    """One variant's panel: a mean line and band per failure (targeted dashed, in red).
    Where a cell's seeds equal an earlier cell's (before the failure: the same runs),
    only the earlier band is drawn."""
    drawn: list[np.ndarray] = []
    colors = {f"{round(100 * f)} %": hex_color(rgb) for f, rgb in palette.FAILURE_FRACTIONS.items()}
    for lab, d in cells.items():
        m = mean_ci(d[metric])[0]
        targeted = "targeted" in lab
        color = hex_color(palette.TARGETED_FAILURE) if targeted else colors.get(lab, "black")
        ls = "--" if targeted else "-"
        ax.plot(d["t"], m, color=color, lw=1.4, ls=ls, label=f"{lab} failure")
        _draw_new_band(ax, d["t"], d[metric], drawn, color, ls)
    ax.axvline(cfg.t_fail_s, color=hex_color(palette.FAILURE_TIME), lw=0.8, ls=":")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)
    ax.set_title(v.label, fontsize=9)


def plot_resilience(res: dict[str, dict], cfg: Config, out: Path) -> list[Path]:
    """A figure per metric, a panel per variant: the metric's mean and 95 % band against
    time for each failure fraction."""
    variants = [v for v in cfg.chosen() if v.name in res]
    cols = 2 if len(variants) > 3 else max(2, len(variants))  # four panels: two rows of two
    rows = -(-len(variants) // cols)
    paths = []
    for metric in METRICS:
        fig, axes = _figure(5.2 * cols, 0.4 + 4.0 * rows, cols=cols, rows=rows)
        for ax, v in zip(axes, variants, strict=False):
            _resilience_panel(ax, res[v.name], metric, cfg, v)
        for ax in axes[::cols]:
            ax.set_ylabel(LABELS[metric])
        axes[0].legend(fontsize=7)
        title = (f"{LABELS[metric]} after MAP failure at t = {cfg.t_fail_s:g} s "
                 f"(mean, {CI_SHORT}, {cfg.seeds} seeds)")  # fmt: skip
        fig.suptitle(title, fontsize=10)
        paths.append(_save(fig, out / f"resilience-{metric}.png", title=title))
    return paths


# ---------------------------------------------------------------- comparison against L


def _band(ax: Axes, cells: dict, metric: str, color: str, ls: str, label: str) -> None:
    """A method's mean of `metric` against L with its 95 % band."""
    Ls = np.array(list(cells))
    stats = [mean_ci(cells[L][metric]) for L in Ls]
    m, lo, hi = (np.array(a, dtype=float) for a in zip(*stats, strict=True))
    ax.plot(Ls, m, marker="o", ms=3, color=color, lw=1.4, ls=ls, label=label)
    _draw_band(ax, Ls, lo, hi, color, ls)


def plot_comparison(comp: dict[str, dict], cfg: Config, out: Path) -> list[Path]:
    """A figure per metric against L: the baselines and a line per variant of ours."""
    first = next(iter(comp.values()))
    paths = []
    for metric in ("coverage", "fiedler", "info_penetration"):
        fig, ax = _figure(7.5, 4.6)
        for v in cfg.chosen():
            if v.name in comp:
                ls, color = VARIANT_STYLES[v.name]
                _band(ax, comp[v.name]["proposed"], metric, color, ls, f"proposed: {v.label}")
        for method in ("p-median", "circle-packing"):
            _band(ax, first[method], metric, METHOD_COLORS[method], "-", method)
        ax.set_xlabel("number of MAPs L")
        ax.set_ylabel(LABELS[metric])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        title = (f"{LABELS[metric]} against L, static MSDs (mean, {CI_SHORT}, "
                 f"{cfg.seeds} seeds)")  # fmt: skip
        ax.set_title(title, fontsize=9)
        caption = CAPTION + " Circle packing: one deterministic placement, no band."
        paths.append(_save(fig, out / f"comparison-{metric}.png", title=title, caption=caption))
    return paths


# ---------------------------------------------------------------- configurations


def plot_configurations(configs: dict[str, dict[str, Any]], out: Path) -> Path:
    """The final placements of the three methods side by side, at L = CONFIG_L."""
    from cosim.app.place import draw_on

    fig, axes = _figure(16.5, 5.8, cols=len(configs), sharey=False)
    for ax, (method, c) in zip(axes, configs.items(), strict=True):
        draw_on(ax, c["q"], c["y"], c["params"], {"method": method, "L": CONFIG_L, **c})
    title = f"final configurations at L = {CONFIG_L}, static MSDs, seed 0"
    fig.suptitle(title, fontsize=10)
    # 6 000 MSD dots: a smaller raster keeps the file small
    return _save(fig, out / f"configurations-L{CONFIG_L}.png", dpi=80, title=title, caption="")


# ---------------------------------------------------------------- the ground outage


def plot_outage(data: Outage, cfg: Config, out: Path) -> list[Path]:
    """`outage-center-error.png` and `outage-coverage.png`: the metric against time, a mean
    line and 95 % band per arm, the outage (and failure) instant marked. An arm has no
    band where its seeds equal an arm's drawn before (before the failure or outage)."""
    paths = []
    for metric, stem in (("center_error_m", "center-error"), ("coverage", "coverage")):
        fig, ax = _figure(8.0, 4.6)
        drawn: list[np.ndarray] = []
        for arm in (a for a in arms(cfg) if a.name in data):
            d, color = data[arm.name], SETTING_COLORS[arm.setting]
            ls = "--" if arm.failed else "-"
            ax.plot(d["t"], mean_ci(d[metric])[0], color=color, ls=ls, lw=1.4, label=arm.label)
            _draw_new_band(ax, d["t"], d[metric], drawn, color, ls)
        ax.axvline(cfg.t_fail_s, color=hex_color(palette.FAILURE_TIME), lw=0.8, ls=":")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(OUTAGE_LABELS[metric])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        title = (f"{OUTAGE_LABELS[metric]}, MSD groups drifting; ground outage (and "
                 f"{round(100 * FAILURE_FRACTION)} % failure, dashed) at t = "
                 f"{cfg.t_fail_s:g} s (mean, {CI_SHORT}, {cfg.outage_seeds} seeds)")  # fmt: skip
        ax.set_title(title, fontsize=8)
        paths.append(_save(fig, out / f"outage-{stem}.png", title=title))
    return paths
