"""Cluster centres agreed by the MAPs themselves: distributed k-means by ratio consensus.

The seed paper's future work (method.md §4 names the ground station as the one
centralised piece). Each MAP sees only the MSDs it serves. Per cluster c it holds the
sufficient statistics of a Lloyd step — the sum of its MSDs' positions assigned to c and
their count — and the MAPs average these over the D2D radio; every MAP's ratio
sum / count then tends to the mean of all served MSDs of cluster c, the centre a
centralised Lloyd step would give.

The averaging is **push-sum** (ratio consensus; Kempe, Dobra, Gehrke, FOCS 2003): each
round a node keeps 1 / (d + 1) of its mass and broadcasts the same share to each of its
d out-neighbours; sums and counts travel together, so their ratio converges to the
global ratio on any strongly connected *directed* graph — lossy beacons make the MAP
graph directed (a link may work one way only) and time-varying, where symmetric
(Metropolis) averaging loses its fixed point. Losses are handled by **running sums**
(Hadjicostis, Domínguez-García, Vaidya, "Robust distributed average consensus via
exchange of running sums", IEEE TAC 2016): a node broadcasts the running total σ of all
it has ever pushed; a receiver adds the difference from the last total it got from that
sender, so a lost packet's mass arrives with the next one that gets through and no mass
is lost or created. Each strongly connected component converges to its own ratio (the
paper's "clusters split").

**Epochs** make it track moving MSDs and forget failed MAPs: every `rounds_per_epoch`
rounds (a shared clock, so all MAPs restart together) the masses restart from fresh
local statistics, assigned with the centres the last epoch agreed on; a failed MAP's
mass thus lingers for at most one epoch, and a mobile MSD counts where it now is. The
labels of the k clusters stay aligned across MAPs because every MAP starts from the same
deterministic centres (`shared_start`) and applies the same rule to the same agreed
values (Forero, Cano, Giannakis, "Consensus-based distributed clustering", JSTSP 2011,
for the k-means side; Oliva, Setola, Hadjicostis, arXiv 1312.4176).

Masses are (L, 3k) arrays: per cluster (Σx, Σy, count). All of it is vectorised over
MAPs and deliveries (numpy; no per-MAP loop).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from cosim.core.rng import stream

STATS = 3  # per cluster: Σx, Σy, count
MIN_COUNT = 1e-9  # a ratio needs at least this much count mass; else the old centre stays


def local_statistics(y: np.ndarray, server: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """(L, 3k) per-MAP sufficient statistics of a Lloyd step: each MSD served by MAP i
    (`server[m] == i`; −1: unserved) assigned to MAP i's nearest centre estimate
    (`centers` (L, k, 2); ties: lowest label), summed as (Σx, Σy, count) per cluster."""
    n_maps, k = centers.shape[0], centers.shape[1]
    out = np.zeros((n_maps, k, STATS))
    served = np.flatnonzero(server >= 0)
    if served.size:
        own = server[served]
        d2 = ((y[served, None, :] - centers[own]) ** 2).sum(axis=2)  # (served, k)
        label = np.argmin(d2, axis=1)
        np.add.at(out, (own, label, 0), y[served, 0])
        np.add.at(out, (own, label, 1), y[served, 1])
        np.add.at(out, (own, label, 2), 1.0)
    return out.reshape(n_maps, k * STATS)


def ratios(mass: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """(L, k, 2) centres Σx / count, Σy / count of each node's mass; a cluster whose count
    mass is below MIN_COUNT keeps its `previous` centre."""
    m = mass.reshape(mass.shape[0], previous.shape[1], STATS)
    count = m[:, :, 2:3]
    ok = count > MIN_COUNT
    return np.where(ok, m[:, :, :2] / np.where(ok, count, 1.0), previous)


def _last_per_key(keys: np.ndarray, order_key: np.ndarray) -> np.ndarray:
    """Indices of the entry with the largest `order_key` per distinct key, by key."""
    order = np.lexsort((order_key, keys))
    k = keys[order]
    last = np.ones(len(k), dtype=bool)
    last[:-1] = k[1:] != k[:-1]
    return order[last]


@dataclass
class Links:
    """Per link (receiver, sender): the last running total the receiver accepted, the
    epoch it belongs to, and when the link last carried anything (for the out-degree).
    Keys are receiver · n + sender, kept sorted; links are never dropped."""

    n: int
    width: int
    keys: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    last: np.ndarray = field(init=False)
    epoch: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    heard_us: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        self.last = np.zeros((0, self.width))

    def slots(self, keys: np.ndarray) -> np.ndarray:
        """The slot of each key (new links inserted: nothing received, never heard)."""
        new = np.setdiff1d(keys, self.keys)
        if new.size:
            merged = np.concatenate([self.keys, new])
            order = np.argsort(merged, kind="stable")
            grow = new.size
            self.keys = merged[order]
            self.last = np.concatenate([self.last, np.zeros((grow, self.width))])[order]
            self.epoch = np.concatenate([self.epoch, np.full(grow, -1, np.int64)])[order]
            self.heard_us = np.concatenate([self.heard_us, np.full(grow, NEVER_US)])[order]
        return np.searchsorted(self.keys, keys)

    def exchange(
        self, pos: np.ndarray, epochs: np.ndarray, totals: np.ndarray, kept: np.ndarray
    ) -> np.ndarray:
        """Accept running totals on the links at `pos` (each at most once); return what
        each adds to its receiver: the total minus the last one of the same epoch (a total
        of a new epoch counts whole) on a link `kept` (one that carried a total this epoch,
        or was heard within the window). A link new to its receiver adds nothing and only
        records the total: what the sender pushed before was for the neighbours it
        counted then, not for this receiver (taking it made mass — at 80 MAPs forming on
        a lossless radio, ×900 in one epoch)."""
        same = (self.epoch[pos] == epochs)[:, None]
        delta = totals - np.where(same, self.last[pos], 0.0)
        self.last[pos], self.epoch[pos] = totals, epochs
        return np.where(kept[:, None], delta, 0.0)

    def in_degree(self, since_us: int) -> np.ndarray:
        """Per node, the senders it heard at or after since_us."""
        recent = self.keys[self.heard_us >= since_us] // self.n
        return np.bincount(recent, minlength=self.n)


NEVER_US = np.iinfo(np.int64).min // 2


def consensus_bytes(epoch_no: np.ndarray, totals: np.ndarray) -> int:
    """Bytes the consensus fields take in beacons (epoch number, then the float32
    totals), past MAVLink 2's truncation of trailing zero bytes."""
    if not len(totals):
        return 0
    fields = np.column_stack([epoch_no, totals]).astype("<f4")
    raw = fields.view(np.uint8).reshape(len(fields), -1)
    nonzero = raw != 0
    last = raw.shape[1] - np.argmax(nonzero[:, ::-1], axis=1)
    return int(np.where(nonzero.any(axis=1), last, 0).sum())


class ConsensusBank:
    """Every MAP's consensus on the k centres (the module docstring), vectorised over MAPs.

    A MAP pushes in `round` — once per beacon, the totals to carry — and accepts what it
    heard in `receive` (applied at its next round, in link order, so the sums do not
    depend on the order of delivery). Epochs follow one shared clock (t // epoch_us): at
    a MAP's first round of a new epoch its estimates become its ratios and its mass
    restarts from fresh local statistics. The out-degree is the number of MAPs it heard
    within `window_us` (a symmetric-link estimate of who hears it; a MAP that heard no one
    pushes nothing, so a silent start creates no mass)."""

    def __init__(self, n: int, k: int, start: np.ndarray, epoch_us: int, window_us: int) -> None:
        self.n, self.k, self.width = n, k, k * STATS
        self.epoch_us, self.window_us = int(epoch_us), int(window_us)
        self.estimates = np.broadcast_to(np.asarray(start, dtype=np.float64), (n, k, 2)).copy()
        self.mass = np.zeros((n, self.width))
        self.sent = np.zeros((n, self.width))
        self.epoch = np.full(n, -1, dtype=np.int64)  # the epoch of each MAP's mass
        #: the centres each MAP flies to (`round`): its estimates once it has agreed on
        #: some; until then (its first epoch, from an arbitrary start) its running ratio
        self.targets = self.estimates.copy()
        self.agreed = np.zeros(n, dtype=bool)
        self.links = Links(n, self.width)
        self.bytes_sent = 0
        self._inbox: list[tuple[np.ndarray, ...]] = []

    def receive(self, receivers, senders, epochs, totals, sent_us) -> None:
        """Totals that reached MAPs: copy c carries senders[c]'s running total of epoch
        epochs[c], sent at sent_us[c], to receivers[c] (a neighbour)."""
        if len(receivers):
            self._inbox.append((
                np.asarray(receivers, dtype=np.int64), np.asarray(senders, dtype=np.int64),
                np.asarray(epochs, dtype=np.int64), np.asarray(totals, dtype=np.float64),
                np.asarray(sent_us, dtype=np.int64),
            ))  # fmt: skip

    def expect(self, receivers, senders, heard_us: int) -> None:
        """Links known to work before anything was received on them (heard at heard_us,
        nothing accepted): their first total then counts whole. For a graph given in
        advance (the tests' fixed graphs); a radio learns its links by hearing them."""
        keys = np.asarray(receivers, dtype=np.int64) * self.n + np.asarray(senders)
        pos = self.links.slots(np.unique(keys))
        self.links.heard_us[pos] = np.maximum(self.links.heard_us[pos], int(heard_us))

    def settle(self) -> None:
        """Apply what arrived: per link its latest total, if of its receiver's epoch."""
        if not self._inbox:
            return
        r, s, e, tot, t = (np.concatenate(c) for c in zip(*self._inbox, strict=True))
        self._inbox.clear()
        keys = r * self.n + s
        pick = _last_per_key(keys, t)
        pos = self.links.slots(keys[pick])
        # a link carries on if it already carried a total this epoch, or was heard within
        # the window (a new epoch's first total); else it is new to its receiver
        kept = (self.links.epoch[pos] == e[pick]) | (
            self.links.heard_us[pos] >= t[pick] - self.window_us
        )
        self.links.heard_us[pos] = np.maximum(self.links.heard_us[pos], t[pick])
        ok = e[pick] == self.epoch[r[pick]]
        pick, pos, kept = pick[ok], pos[ok], kept[ok]
        delta = self.links.exchange(pos, e[pick], tot[pick], kept)
        np.add.at(self.mass, r[pick], delta)

    def round(
        self,
        ids: np.ndarray,
        t_us: int,
        statistics: Callable[[np.ndarray, np.ndarray], np.ndarray],
        out_degree: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """MAPs `ids` push at t_us; returns (epoch, running totals (len(ids), 3k)) to send.
        `statistics(rows, estimates)` gives fresh local statistics of MAPs `rows`, asked
        only at an epoch's start; `out_degree` overrides the heard-neighbour estimate."""
        self.settle()
        ids = np.asarray(ids, dtype=np.int64)
        e = int(t_us) // self.epoch_us
        roll = ids[self.epoch[ids] != e]
        if roll.size:
            old = roll[self.epoch[roll] >= 0]
            self.estimates[old] = ratios(self.mass[old], self.estimates[old])
            self.agreed[old] = True
            self.mass[roll] = statistics(roll, self.estimates)
            self.sent[roll] = 0.0
            self.epoch[roll] = e
        if out_degree is None:
            out_degree = self.links.in_degree(int(t_us) - self.window_us)[ids]
        d = np.asarray(out_degree, dtype=np.float64)[:, None]
        share = self.mass[ids] / (d + 1.0)
        push = d > 0
        self.mass[ids] = np.where(push, share, self.mass[ids])
        self.sent[ids] += np.where(push, share, 0.0)
        running = ratios(self.mass[ids], self.estimates[ids])
        self.targets[ids] = np.where(self.agreed[ids, None, None], self.estimates[ids], running)
        epochs = np.full(len(ids), e, dtype=np.int64)
        totals = self.sent[ids]
        self.bytes_sent += consensus_bytes(epochs + 1.0, totals)
        return epochs, totals

    def current(self) -> np.ndarray:
        """(n, k, 2) each MAP's running ratio now (its estimates until the epoch ends)."""
        return ratios(self.mass, self.estimates)

    def total(self, ids: np.ndarray | None = None) -> np.ndarray:
        """Mass held by MAPs `ids` (default all) plus what they pushed that their links'
        receivers have not accepted yet (the conservation check; one epoch, no failure)."""
        ids = np.arange(self.n) if ids is None else np.asarray(ids)
        links = self.links
        senders, receivers = links.keys % self.n, links.keys // self.n
        mine = np.isin(senders, ids) & np.isin(receivers, ids)
        current = links.epoch[mine] == self.epoch[senders[mine]]
        accepted = np.where(current[:, None], links.last[mine], 0.0)
        pending = self.sent[senders[mine]] - accepted
        return self.mass[ids].sum(axis=0) + pending.sum(axis=0)


def center_error_m(
    estimates: np.ndarray, truth: np.ndarray, alive: np.ndarray
) -> tuple[float, float]:
    """(mean, max) over alive MAPs of the mean distance [m] between a MAP's k centres and
    the true ones, matched by label (labels are aligned by the shared start); NaN, NaN
    with no MAP alive."""
    if not alive.any():
        return float("nan"), float("nan")
    per_map = np.hypot(*(estimates[alive] - truth[None]).transpose(2, 0, 1)).mean(axis=1)
    return float(per_map.mean()), float(per_map.max())


def center_disagreement_m(estimates: np.ndarray, alive: np.ndarray) -> float:
    """The spread of the alive MAPs' estimates [m]: the mean distance of a MAP's centre to
    the alive MAPs' mean of that centre, over MAPs and labels (0: all agree)."""
    if not alive.any():
        return float("nan")
    est = estimates[alive]
    return float(np.hypot(*(est - est.mean(axis=0)).transpose(2, 0, 1)).mean())


def shared_start(k: int, box_m: tuple[float, float], seed: int) -> np.ndarray:
    """(k, 2) centres every MAP computes alike from the scenario's seed — no MSD seen — so
    their labels agree: k points uniform on the square box_m × box_m (the MAPs' area)."""
    lo, hi = box_m
    return stream(seed, "consensus").uniform(lo, hi, size=(k, 2))
