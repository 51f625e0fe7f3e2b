"""The reproduction's figures: resilience against time, the comparison against L, the
three methods' configurations side by side and the ground-outage experiment against
time, each written as a PNG.

Bands are the 95 % Student-t intervals over seeds of `stats.mean_ci`, the same as the
claims table's CIs.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.app.reproduce.experiments import CONFIG_L, METRICS, Config, Variant
from cosim.app.reproduce.outage import FAILURE_FRACTION, Outage, arms
from cosim.app.reproduce.stats import mean_ci
from cosim.observe import palette
from cosim.observe.palette import hex_color

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

LABELS = {"coverage": "coverage", "info_penetration": "information penetration",
          "fiedler": "Fiedler value λ₂"}  # fmt: skip
METHOD_COLORS = {name: hex_color(rgb) for name, rgb in palette.METHODS.items()}
LINE_STYLES = {"repulsive": "-", "lattice": "--", "cosim": ":", "consensus": "-."}
# The consensus variant and the outage experiment's centre settings have no colour in
# `cosim.observe.palette` yet (outside this package); a colour written there wins.
CONSENSUS_RGB = (1, 133, 113)  # teal: the proposed method's family, apart from the greens
_VARIANT_RGB = {"consensus": CONSENSUS_RGB, **palette.VARIANTS}
VARIANT_STYLES = {k: (ls, hex_color(_VARIANT_RGB[k])) for k, ls in LINE_STYLES.items()}
SETTING_COLORS = {"ground": hex_color((33, 102, 172)), "ground-outage": hex_color((244, 109, 67)),
                  "consensus": hex_color(CONSENSUS_RGB)}  # fmt: skip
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


def _save(fig: Figure, path: Path, dpi: float | None = None) -> Path:
    """Lay the figure out and write it to `path` (PNG)."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    return path


# ---------------------------------------------------------------- resilience against time


def _resilience_panel(
    ax: Axes, cells: dict[str, dict], metric: str, cfg: Config, v: Variant
) -> None:
    """One variant's panel: a mean line and band per failure (targeted dashed, in red)."""
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    for k, (lab, d) in enumerate(cells.items()):
        m, lo, hi = mean_ci(d[metric])
        targeted = "targeted" in lab
        color = (
            hex_color(palette.TARGETED_FAILURE)
            if targeted
            else cmap(k / max(1, len(cfg.fractions) - 1) * 0.9)
        )
        ax.plot(d["t"], m, color=color, lw=1.3, ls="--" if targeted else "-",
                label=f"{lab} failure")  # fmt: skip
        ax.fill_between(d["t"], lo, hi, color=color, alpha=0.2, lw=0)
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
        fig.suptitle(f"{LABELS[metric]} after MAP failure at t = {cfg.t_fail_s:g} s "
                     f"(mean, 95 % CI, {cfg.seeds} seeds)", fontsize=10)  # fmt: skip
        paths.append(_save(fig, out / f"resilience-{metric}.png"))
    return paths


# ---------------------------------------------------------------- comparison against L


def _band(ax: Axes, cells: dict, metric: str, color: str, ls: str, label: str) -> None:
    """A method's mean of `metric` against L with its 95 % band."""
    Ls = np.array(list(cells))
    stats = [mean_ci(cells[L][metric]) for L in Ls]
    m, lo, hi = (np.array(a, dtype=float) for a in zip(*stats, strict=True))
    ax.plot(Ls, m, marker="o", ms=3, color=color, lw=1.3, ls=ls, label=label)
    ax.fill_between(Ls, lo, hi, color=color, alpha=0.15, lw=0)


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
        ax.set_title(f"{LABELS[metric]} against L, static MSDs (mean, 95 % CI, "
                     f"{cfg.seeds} seeds)", fontsize=9)  # fmt: skip
        paths.append(_save(fig, out / f"comparison-{metric}.png"))
    return paths


# ---------------------------------------------------------------- configurations


def plot_configurations(configs: dict[str, dict[str, Any]], out: Path) -> Path:
    """The final placements of the three methods side by side, at L = CONFIG_L."""
    from cosim.app.place import draw_on

    fig, axes = _figure(16.5, 5.8, cols=len(configs), sharey=False)
    for ax, (method, c) in zip(axes, configs.items(), strict=True):
        draw_on(ax, c["q"], c["y"], c["params"], {"method": method, "L": CONFIG_L, **c})
    fig.suptitle(f"final configurations at L = {CONFIG_L}, static MSDs, seed 0", fontsize=10)
    # 6 000 MSD dots: a smaller raster keeps the file small
    return _save(fig, out / f"configurations-L{CONFIG_L}.png", dpi=80)


# ---------------------------------------------------------------- the ground outage


def plot_outage(data: Outage, cfg: Config, out: Path) -> list[Path]:
    """`outage-center-error.png` and `outage-coverage.png`: the metric against time, a mean
    line and 95 % band per arm, the outage (and failure) instant marked."""
    paths = []
    for metric, stem in (("center_error_m", "center-error"), ("coverage", "coverage")):
        fig, ax = _figure(8.0, 4.6)
        for arm in (a for a in arms(cfg) if a.name in data):
            d, color = data[arm.name], SETTING_COLORS[arm.setting]
            m, lo, hi = mean_ci(d[metric])
            ax.plot(d["t"], m, color=color, ls="--" if arm.failed else "-", lw=1.3,
                    label=arm.label)  # fmt: skip
            ax.fill_between(d["t"], lo, hi, color=color, alpha=0.15, lw=0)
        ax.axvline(cfg.t_fail_s, color=hex_color(palette.FAILURE_TIME), lw=0.8, ls=":")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(OUTAGE_LABELS[metric])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_title(f"{OUTAGE_LABELS[metric]}, MSD groups drifting; ground outage (and "
                     f"{round(100 * FAILURE_FRACTION)} % failure, dashed) at t = "
                     f"{cfg.t_fail_s:g} s (mean, 95 % CI, {cfg.outage_seeds} seeds)",
                     fontsize=8)  # fmt: skip
        paths.append(_save(fig, out / f"outage-{stem}.png"))
    return paths
