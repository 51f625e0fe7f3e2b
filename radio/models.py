"""D2D loss models: who, of the MAPs that could hear a broadcast, actually gets it.

Each model lists the links of one broadcast round that exist (`Links`: the
transmission counts as sent) and which of them delivered. Range-limited models find
their links with a neighbour grid (`cosim.swarm.grid.candidate_matrix`), so a round
costs O(links), not O(senders × receivers); only the ideal model (unlimited range) is
all-pairs. Models are small objects behind one protocol and chain (jamming wraps any
model). Random draws come only from the generator the medium passes in, one uniform
per listed link and packet, in (sender row, receiver column) order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cosim.core.jit import jit
from cosim.core.params import JammingEvent, Params
from cosim.swarm.grid import candidate_matrix
from cosim.swarm.law import pair_strength


@dataclass
class Links:
    """The links of one round, sorted by (row, col): frame row → receiver column."""

    row: np.ndarray  # intp: index into the round's senders
    col: np.ndarray  # intp: index into the round's receivers
    delivered: np.ndarray  # bool: the channel delivered this copy

    def dense(self, n_rows: int, n_cols: int) -> np.ndarray:
        """delivered as a rows × cols mask (False where no link)."""
        out = np.zeros((n_rows, n_cols), dtype=bool)
        out[self.row[self.delivered], self.col[self.delivered]] = True
        return out


class LossModel(Protocol):
    """Decides reach and delivery of one broadcast round."""

    def links(
        self,
        pos: np.ndarray,
        senders: np.ndarray,
        receivers: np.ndarray,
        t_s: float,
        rng: np.random.Generator,
    ) -> Links: ...


@jit
def _links_within(cand, counts, pos, senders, receivers, r_m):
    """(row, col, dist) of candidates strictly closer than r_m, self-links dropped."""
    total = 0
    for a in range(counts.shape[0]):
        total += counts[a]
    row = np.empty(total, dtype=np.intp)
    col = np.empty(total, dtype=np.intp)
    dist = np.empty(total)
    n = 0
    for a in range(counts.shape[0]):
        s = senders[a]
        for k in range(counts[a]):
            b = cand[a, k]
            dx = pos[s, 0] - pos[receivers[b], 0]
            dy = pos[s, 1] - pos[receivers[b], 1]
            d = math.sqrt(dx * dx + dy * dy)
            if d < r_m and receivers[b] != s:
                row[n], col[n], dist[n] = a, b, d
                n += 1
    return row[:n], col[:n], dist[:n]


def links_within(pos: np.ndarray, senders: np.ndarray, receivers: np.ndarray, r_m: float):
    """Every (sender row, receiver column) pair closer than r_m (grid search, no L² scan),
    sorted by (row, col), with its distance."""
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    senders = np.asarray(senders, dtype=np.intp)
    receivers = np.asarray(receivers, dtype=np.intp)
    cand, counts = candidate_matrix(pos[senders], pos[receivers], float(r_m))
    return _links_within(cand, counts, pos, senders, receivers, float(r_m))


def all_links(senders: np.ndarray, receivers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (sender row, receiver column) pair but self-links, row-major."""
    senders = np.asarray(senders, dtype=np.intp)
    receivers = np.asarray(receivers, dtype=np.intp)
    return np.nonzero(senders[:, None] != receivers[None, :])


class IdealLoss:
    """Lossless and unlimited in range: every alive MAP hears every broadcast (all pairs)."""

    def links(self, pos, senders, receivers, t_s, rng) -> Links:
        row, col = all_links(senders, receivers)
        return Links(row, col, np.ones(len(row), dtype=bool))


class RangeLoss:
    """A hard cutoff: delivered exactly when the distance is below r."""

    def __init__(self, r_m: float) -> None:
        self.r_m = r_m

    def links(self, pos, senders, receivers, t_s, rng) -> Links:
        row, col, _ = links_within(pos, senders, receivers, self.r_m)
        return Links(row, col, np.ones(len(row), dtype=bool))


class BumpLoss:
    """method.md §11: delivery probability a_ij, the bump function of the σ-distance."""

    def __init__(self, params: Params) -> None:
        self.params = params

    def probability(self, dist_m: np.ndarray) -> np.ndarray:
        """a_ij of each distance (`cosim.swarm.law`: the link strength is the PDR)."""
        return pair_strength(np.asarray(dist_m, dtype=np.float64), self.params)

    def reach(self, pos, senders, receivers):
        """(row, col, dist, a_ij) of the links with a_ij > 0 (all closer than r)."""
        row, col, dist = links_within(pos, senders, receivers, self.params.r)
        prob = self.probability(dist)
        keep = prob > 0
        if not keep.all():
            row, col, dist, prob = row[keep], col[keep], dist[keep], prob[keep]
        return row, col, dist, prob

    def links(self, pos, senders, receivers, t_s, rng) -> Links:
        row, col, _, prob = self.reach(pos, senders, receivers)
        return Links(row, col, rng.random(len(prob)) < prob)


class GilbertElliottLoss:
    """Bursty loss: each link is a two-state Markov chain stepped once per packet;
    delivery probability a_ij in the good state and `bad_pdr` in the bad one.

    Only links in the bad state are stored (sorted keys sender · n + receiver); a link
    absent is good. A link of the round's senders × receivers out of reach is reset to
    good, as the chain restarts when the link reappears.
    """

    def __init__(self, params: Params, n_maps: int) -> None:
        self.bump = BumpLoss(params)
        self.n_maps = n_maps
        self.p_gb, self.p_bg, self.bad_pdr = (
            params.ge_p_good_bad,
            params.ge_p_bad_good,
            params.ge_bad_pdr,
        )
        self.bad_keys = np.empty(0, dtype=np.int64)

    def is_bad(self, keys: np.ndarray) -> np.ndarray:
        """Whether each link key is in the bad state."""
        at = np.searchsorted(self.bad_keys, keys)
        at = np.minimum(at, max(len(self.bad_keys) - 1, 0))
        return self.bad_keys[at] == keys if len(self.bad_keys) else np.zeros(len(keys), bool)

    def _store(self, senders, receivers, keys, state) -> None:
        """Replace the states of this round's senders × receivers by `state` of `keys`."""
        old_s, old_r = np.divmod(self.bad_keys, self.n_maps)
        in_round = np.zeros((2, self.n_maps), dtype=bool)
        in_round[0, senders], in_round[1, receivers] = True, True
        kept = self.bad_keys[~(in_round[0, old_s] & in_round[1, old_r])]
        self.bad_keys = np.sort(np.concatenate([kept, keys[state]]))

    def links(self, pos, senders, receivers, t_s, rng) -> Links:
        senders = np.asarray(senders, dtype=np.intp)
        receivers = np.asarray(receivers, dtype=np.intp)
        row, col, _, prob = self.bump.reach(pos, senders, receivers)
        keys = senders[row].astype(np.int64) * self.n_maps + receivers[col]
        flip = rng.random(len(keys))
        state = np.where(self.is_bad(keys), flip >= self.p_bg, flip < self.p_gb)
        self._store(senders, receivers, keys, state)
        prob = np.where(state, np.minimum(prob, self.bad_pdr), prob)
        return Links(row, col, rng.random(len(prob)) < prob)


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

    def links(self, pos, senders, receivers, t_s, rng) -> Links:
        out = self.inner.links(pos, senders, receivers, t_s, rng)
        inside = self.jammed(pos, t_s)
        if inside.any():
            out.delivered &= ~(inside[senders[out.row]] | inside[receivers[out.col]])
        return out


def make_loss_model(params: Params) -> LossModel:
    """The loss model the params name, wrapped in jamming when the scenario has any."""
    models: dict[str, LossModel] = {
        "ideal": IdealLoss(),
        "range": RangeLoss(params.r),
        "bump": BumpLoss(params),
    }
    model = models.get(params.radio_model) or GilbertElliottLoss(params, params.L)
    return Jamming(model, params.jamming) if params.jamming else model
