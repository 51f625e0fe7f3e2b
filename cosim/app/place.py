"""`cosim place METHOD SCENARIO`: where each method puts the MAPs, and what that gives.

Methods (docs/method.md §12, the paper's comparison, MSDs static):

* `proposed` — the paper's loop run to its end without MSD mobility (the kernel);
* `p-median` — k-medians on the MSD positions (`cosim.swarm.baselines.p_median`);
* `circle-packing` — the hexagonal packing in the MSDs' enclosing circle.

Writes DIR/placement.json (method, L, coverage, info_penetration, fiedler, components,
maps_m as L × 2 positions, msds_m as M × 2 positions, in metres) and a top view
DIR/placement.png.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.core.params import Params
from cosim.core.rng import stream
from cosim.observe.palette import FIGURE_LINK, MAP_ALIVE, SERVED_MSD, hex_color
from cosim.observe.views import link_pairs
from cosim.sim.kernel import Kernel
from cosim.sim.world import initial_world
from cosim.swarm.baselines import circle_packing, p_median
from cosim.swarm.matching import match
from cosim.swarm.metrics import sample

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.patches import Circle

log = logging.getLogger(__name__)

METHODS = ("proposed", "p-median", "circle-packing")


def place(method: str, params: Params, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(MAP positions L×2, MSD positions M×2) of one method on the scenario's static MSDs."""
    params = params.model_copy(update={"mobility": "static", "failures": ()})
    world = initial_world(params, seed)
    if method == "proposed":
        result = Kernel(params, seed).run()
        return result.world.q.copy(), result.world.y.copy()
    if method == "p-median":
        return p_median(world.y, params.L, stream(seed, "clustering", 1)), world.y
    if method == "circle-packing":
        return circle_packing(world.y, params.L)[0], world.y
    raise ValueError(f"unknown method {method!r} (one of {', '.join(METHODS)})")


def evaluate(q: np.ndarray, y: np.ndarray, params: Params) -> dict[str, float | int]:
    """The paper's metrics of a placement: coverage, information penetration, Fiedler value."""
    _, n_users, served = match(y, q, params)
    s = sample(0.0, q, served, n_users, params)
    return {"coverage": s.coverage, "info_penetration": s.info_penetration,
            "fiedler": s.fiedler, "components": s.components}  # fmt: skip


def write_placement(out_dir: Path, method: str, params: Params, seed: int) -> dict[str, Any]:
    """Place, evaluate and write placement.json and placement.png; the JSON's content."""
    q, y = place(method, params, seed)
    data = {"method": method, "L": int(params.L), "seed": seed, **evaluate(q, y, params),
            "maps_m": q.tolist(), "msds_m": y.tolist()}  # fmt: skip
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "placement.json").write_text(json.dumps(data) + "\n", encoding="utf-8")
    draw(out_dir / "placement.png", q, y, params, data)
    return data


def draw(path: Path, q: np.ndarray, y: np.ndarray, params: Params, data: dict[str, Any]) -> None:
    """Top view of one placement into a PNG (`draw_on`)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 6.5), dpi=110)
    FigureCanvasAgg(fig)
    draw_on(fig.subplots(), q, y, params, data)
    fig.tight_layout()
    fig.savefig(path)


def draw_on(ax: Axes, q: np.ndarray, y: np.ndarray, params: Params, data: dict[str, Any]) -> None:
    """Top view: MSDs, MAPs, their coverage discs of radius r and the links a_ij > 0."""
    from matplotlib.collections import LineCollection

    ax.plot(*y.T, ls="", marker=".", ms=1.5, color=hex_color(SERVED_MSD), label="MSD")
    i, j, a = link_pairs(q, np.ones(len(q), dtype=bool), params)
    ax.add_collection(LineCollection(np.stack([q[i], q[j]], axis=1), colors=hex_color(FIGURE_LINK),
                                     linewidths=0.3 + 0.9 * a, alpha=0.7))  # fmt: skip
    for x, yy in q:
        ax.add_patch(_disc(x, yy, params.r))
    ax.scatter(
        *q.T, s=18, c=hex_color(MAP_ALIVE), edgecolors="k", linewidths=0.3, zorder=3, label="MAP"
    )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(
        f"{data['method']} · L = {data['L']}\ncoverage {data['coverage']:.3f} · "
        f"penetration {data['info_penetration']:.3f} · λ2 {data['fiedler']:.4f} · "
        f"{data['components']} component(s)",
        fontsize=9,
    )


def _disc(x: float, y: float, r: float) -> Circle:
    """A MAP's coverage disc of radius r, faint so that overlaps show."""
    from matplotlib.patches import Circle

    alive = hex_color(MAP_ALIVE)
    return Circle((x, y), r, facecolor=alive, alpha=0.06, edgecolor=alive, lw=0.3)
