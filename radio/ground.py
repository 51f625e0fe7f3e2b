"""The ground link: the ground station's broadcast of cluster centres to the MAPs.

Its models follow one dense protocol (`GroundModel`): one broadcast round in,
(reach, delivered) masks out, draws only from the generator passed in. The
ground station is the only sender (`senders` is its one row); distances are unused,
a satellite or long-range link covers the whole area.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from cosim.core.params import Params


class GroundModel(Protocol):
    """Decides reach and delivery of one ground broadcast (senders × receivers masks)."""

    def deliver(
        self,
        dist_m: np.ndarray | None,
        senders: np.ndarray,
        receivers: np.ndarray,
        pos: np.ndarray | None,
        t_s: float,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray]: ...


class IdealGround:
    """Every alive MAP gets every broadcast (no draw)."""

    def deliver(self, dist_m, senders, receivers, pos, t_s, rng):
        reach = np.ones((len(senders), len(receivers)), dtype=bool)
        return reach, reach.copy()


class LossyGround:
    """Each receiver gets each broadcast with probability `pdr`, independently."""

    def __init__(self, pdr: float) -> None:
        self.pdr = pdr

    def deliver(self, dist_m, senders, receivers, pos, t_s, rng):
        reach = np.ones((len(senders), len(receivers)), dtype=bool)
        return reach, rng.random(reach.shape) < self.pdr


def make_ground_model(params: Params) -> GroundModel:
    """The ground-link model the params name (`ground_link`, `ground_pdr`)."""
    if params.ground_link == "lossy":
        return LossyGround(params.ground_pdr)
    return IdealGround()
