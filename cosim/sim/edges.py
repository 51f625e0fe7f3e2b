"""Edges: what a co-simulation is built with beyond its simulated swarm.

The live floor's PX4 layer, radio ports and outside vehicles each add to the engine:
a dynamics wrapper, receivers of delivered beacons and ground broadcasts, periodic
actions, per-sample columns, the MAPs a client flies. `CoSimulation` takes its edges
in its constructor and asks each of them, while it builds itself, for what it adds —
no attribute of a built engine is replaced from outside. Every hook has a no-op
default, so an edge implements only what it adds.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from cosim.mavlink.codec import FrameBatch, ParsedBatch
from cosim.sim.phases import Phase

#: (period_s, phase, action): an action the engine runs every period from t = 0
Periodic = tuple[float, Phase, Callable[[], None]]


class Edge:
    """A part outside the simulated swarm; the engine calls these hooks in this order."""

    #: the per-sample columns `columns` adds to metrics.csv (after the engine's own)
    added_columns: tuple[str, ...] = ()

    def built(self, sim: Any) -> None:
        """The engine's own parts exist (world, endpoint, medium, …; `sim` is the
        `CoSimulation` being built): make yours from them."""

    def dynamics(self, inner: Any) -> Any:
        """The vehicle dynamics to use, given the engine's (e.g. wrapped by a PX4 layer)."""
        return inner

    def periodic(self) -> Iterable[Periodic]:
        """Actions to run every period from t = 0, started with the run."""
        return ()

    def beacons_delivered(
        self, parsed: ParsedBatch, senders: np.ndarray, frame: np.ndarray, receiver: np.ndarray
    ) -> None:
        """Built-in beacon copies the radio delivered (pairs frame[n] → MAP receiver[n])."""

    def centers_delivered(self, batch: FrameBatch, reached: np.ndarray) -> None:
        """The ground station's CENTERS frame reached the alive MAPs `reached`."""

    def columns(self) -> dict[str, float]:
        """More per-sample columns (name → value over the sample window)."""
        return {}

    def taken_over(self) -> np.ndarray | None:
        """Which MAPs a client flies now (observers colour them), or None."""
        return None
