"""D2D loss models: who, of the MAPs that could hear a broadcast, actually gets it.

Each model maps (sender, receiver) distances to two masks: `reach` (the link exists:
the transmission counts as sent) and `delivered`. Models are small objects behind
one protocol and chain (jamming wraps any model). Random draws come only from the
generator the medium passes in, one uniform per (sender, receiver) and packet.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from cosim.core.params import JammingEvent, Params
from cosim.swarm.law import pair_strength, strength_matrix


class LossModel(Protocol):
    """Decides reach and delivery of one broadcast round."""

    def deliver(
        self,
        dist_m: np.ndarray,
        senders: np.ndarray,
        receivers: np.ndarray,
        pos: np.ndarray,
        t_s: float,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray]: ...


class IdealLoss:
    """Lossless and unlimited in range: every alive MAP hears every broadcast."""

    def deliver(self, dist_m, senders, receivers, pos, t_s, rng):
        reach = senders[:, None] != receivers[None, :]
        return reach, reach.copy()


class RangeLoss:
    """A hard cutoff: delivered exactly when the distance is below r."""

    def __init__(self, r_m: float) -> None:
        self.r_m = r_m

    def deliver(self, dist_m, senders, receivers, pos, t_s, rng):
        reach = (dist_m < self.r_m) & (senders[:, None] != receivers[None, :])
        return reach, reach.copy()


class BumpLoss:
    """SPEC §11: delivery probability a_ij, the bump function of the σ-distance."""

    def __init__(self, params: Params) -> None:
        self.params = params

    def probability(self, dist_m: np.ndarray) -> np.ndarray:
        """a_ij of each distance (`cosim.swarm.law`: the link strength is the PDR)."""
        dist_m = np.asarray(dist_m, dtype=np.float64)
        if dist_m.ndim != 2:
            return pair_strength(dist_m, self.params)
        return strength_matrix(np.ascontiguousarray(dist_m), self.params.law_record)

    def deliver(self, dist_m, senders, receivers, pos, t_s, rng):
        prob = self.probability(dist_m)
        prob[senders[:, None] == receivers[None, :]] = 0.0
        reach = prob > 0
        return reach, rng.random(prob.shape) < prob


class GilbertElliottLoss:
    """Bursty loss: each link is a two-state Markov chain stepped once per packet;
    delivery probability a_ij in the good state and `bad_pdr` in the bad one."""

    def __init__(self, params: Params, n_maps: int) -> None:
        self.bump = BumpLoss(params)
        self.p_gb, self.p_bg, self.bad_pdr = (
            params.ge_p_good_bad,
            params.ge_p_bad_good,
            params.ge_bad_pdr,
        )
        self.bad = np.zeros((n_maps, n_maps), dtype=bool)

    def deliver(self, dist_m, senders, receivers, pos, t_s, rng):
        prob = self.bump.probability(dist_m)
        prob[senders[:, None] == receivers[None, :]] = 0.0
        reach = prob > 0
        state = self.bad[np.ix_(senders, receivers)]
        flip = rng.random(prob.shape)
        state = np.where(state, flip >= self.p_bg, flip < self.p_gb) & reach
        self.bad[np.ix_(senders, receivers)] = state
        prob = np.where(state, np.minimum(prob, self.bad_pdr), prob)
        return reach, rng.random(prob.shape) < prob


class Jamming:
    """Wraps a model: every delivery from or to a MAP inside an active jamming disk fails."""

    def __init__(self, inner: LossModel, events: tuple[JammingEvent, ...]) -> None:
        self.inner = inner
        self.events = events

    def jammed(self, pos: np.ndarray, t_s: float) -> np.ndarray:
        """Which of the MAPs at pos are inside an active jamming disk at t_s."""
        inside = np.zeros(len(pos), dtype=bool)
        for e in self.events:
            if e.t_start_s <= t_s < e.t_end_s:
                d = pos - np.asarray(e.center_m)
                inside |= d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] <= e.radius_m * e.radius_m
        return inside

    def deliver(self, dist_m, senders, receivers, pos, t_s, rng):
        reach, delivered = self.inner.deliver(dist_m, senders, receivers, pos, t_s, rng)
        inside = self.jammed(pos, t_s)
        if inside.any():
            delivered &= ~(inside[senders][:, None] | inside[receivers][None, :])
        return reach, delivered


def make_loss_model(params: Params) -> LossModel:
    """The loss model the params name, wrapped in jamming when the scenario has any."""
    models: dict[str, LossModel] = {
        "ideal": IdealLoss(),
        "range": RangeLoss(params.r),
        "bump": BumpLoss(params),
    }
    model = models.get(params.radio_model) or GilbertElliottLoss(params, params.L)
    return Jamming(model, params.jamming) if params.jamming else model
