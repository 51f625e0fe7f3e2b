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

from dataclasses import dataclass, field

import numpy as np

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
    m = mass.reshape(mass.shape[0], -1, STATS)
    count = m[:, :, 2:3]
    ok = count > MIN_COUNT
    return np.where(ok, m[:, :, :2] / np.where(ok, count, 1.0), previous)


@dataclass
class RunningSums:
    """Per link (receiver, sender): the last running total the receiver got from the
    sender. Keys are receiver · n + sender, kept sorted; values (links, width)."""

    n: int
    width: int
    keys: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    values: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.values = np.zeros((0, self.width))

    def exchange(self, receivers: np.ndarray, senders: np.ndarray, totals: np.ndarray):
        """Record the running totals delivered on these links (each link at most once);
        return what each delivery adds to its receiver: total − the last one received."""
        keys = receivers.astype(np.int64) * self.n + senders
        new = np.setdiff1d(keys, self.keys, assume_unique=False)
        if new.size:
            merged = np.concatenate([self.keys, new])
            order = np.argsort(merged, kind="stable")
            values = np.concatenate([self.values, np.zeros((new.size, self.width))])
            self.keys, self.values = merged[order], values[order]
        pos = np.searchsorted(self.keys, keys)
        delta = totals - self.values[pos]
        self.values[pos] = totals
        return delta

    def in_flight(self, sent: np.ndarray) -> np.ndarray:
        """Mass pushed on the known links but not received yet, per sender (for the
        conservation check): Σ over links of (sender's total − receiver's last)."""
        senders = self.keys % self.n
        pending = np.zeros((self.n, self.width))
        np.add.at(pending, senders, sent[senders] - self.values)
        return pending


@dataclass
class PushSum:
    """Ratio consensus with running sums over a broadcast medium (the module docstring).

    `mass` (n, width) each node's current mass; `sent` (n, width) its running total of
    pushed shares (what it broadcasts); `links` the receivers' last totals."""

    n: int
    width: int
    mass: np.ndarray = field(init=False)
    sent: np.ndarray = field(init=False)
    links: RunningSums = field(init=False)

    def __post_init__(self) -> None:
        self.restart(np.zeros((self.n, self.width)))

    def restart(self, mass: np.ndarray) -> None:
        """A new epoch: masses from fresh data, nothing pushed, no link history."""
        self.mass = np.array(mass, dtype=np.float64, copy=True)
        self.sent = np.zeros_like(self.mass)
        self.links = RunningSums(self.n, self.width)

    def push(self, out_degree: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
        """Each (alive) node keeps 1 / (d + 1) of its mass and adds the same share to its
        running total; returns the totals to broadcast (n, width)."""
        share = self.mass / (np.asarray(out_degree, dtype=np.float64) + 1.0)[:, None]
        if alive is not None:  # a failed node neither sends nor keeps anything
            share = np.where(alive[:, None], share, 0.0)
            self.mass = np.where(alive[:, None], share, 0.0)
        else:
            self.mass = share
        self.sent += share
        return self.sent

    def deliver(self, receivers: np.ndarray, senders: np.ndarray, totals: np.ndarray) -> None:
        """The running totals that arrived (totals[k] from senders[k] to receivers[k];
        each link at most once per call): each receiver adds what is new on its link."""
        if len(receivers):
            delta = self.links.exchange(receivers, senders, totals)
            np.add.at(self.mass, receivers, delta)

    def expect(self, receivers: np.ndarray, senders: np.ndarray) -> None:
        """Register links before anything got through them (their last total 0), so
        `total` counts what is in flight on them too."""
        self.links.exchange(receivers, senders, np.zeros((len(receivers), self.width)))

    def round(self, senders, receivers, out_degree, delivered=None, alive=None) -> None:
        """One synchronous round on links senders → receivers (delivered: a mask of the
        links that got through; default all; nothing reaches or leaves a failed node)."""
        totals = self.push(out_degree, alive)
        keep = np.ones(len(senders), dtype=bool) if delivered is None else delivered
        if alive is not None:
            keep = keep & alive[senders] & alive[receivers]
        self.deliver(receivers[keep], senders[keep], totals[senders[keep]])

    def total(self) -> np.ndarray:
        """The mass held plus the mass in flight: constant between restarts (no node
        failing)."""
        return self.mass.sum(axis=0) + self.links.in_flight(self.sent).sum(axis=0)


def shared_start(k: int, area_m: float, seed: int) -> np.ndarray:
    """(k, 2) centres every MAP can compute alike — no MSD seen — so their labels agree:
    k points drawn from the scenario's seed, uniform in the square [0, area_m]²."""
    return np.random.default_rng([seed, 0xC0]).uniform(0.0, area_m, size=(k, 2))


@dataclass
class DistributedKMeans:
    """Per MAP its estimate of the k centres, agreed by push-sum on the MAP graph.

    Call `round` once per consensus round with who can hear whom; every
    `rounds_per_epoch` rounds the estimates become the epoch's ratios and the masses
    restart from the MAPs' fresh local statistics."""

    n: int
    k: int
    start: np.ndarray  # (k, 2): the shared start
    rounds_per_epoch: int
    estimates: np.ndarray = field(init=False)  # (n, k, 2)
    consensus: PushSum = field(init=False)
    rounds: int = 0

    def __post_init__(self) -> None:
        self.estimates = np.broadcast_to(self.start, (self.n, self.k, 2)).copy()
        self.consensus = PushSum(self.n, self.k * STATS)

    def round(self, y, server, senders, receivers, out_degree, delivered=None, alive=None):
        """One round: at an epoch's start, agree (estimates := ratios) and restart from
        the local statistics of what each MAP serves; then one push-sum round (a failed
        MAP's mass, fresh statistics included, leaves with it at its push)."""
        if self.rounds % self.rounds_per_epoch == 0:
            if self.rounds:
                self.estimates = ratios(self.consensus.mass, self.estimates)
            self.consensus.restart(local_statistics(y, server, self.estimates))
        self.consensus.round(senders, receivers, out_degree, delivered, alive)
        self.rounds += 1

    def current(self) -> np.ndarray:
        """(n, k, 2) each MAP's running ratio now (the estimates until the epoch ends)."""
        return ratios(self.consensus.mass, self.estimates)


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
