"""The paper's bare synchronous loop (method.md §4–10): no events, no MAVLink, no radio.

Every MAP sees every neighbour exactly. This is the reference the co-simulation must
reproduce in ideal mode, and the speed floor. Order within step k (t = k·T_s):
failures due (and a ground outage) → matching → a consensus round (`centers =
"consensus"`, at each beacon period) → centres (Lloyd) → metrics sample → control → ZOH
→ MSDs move.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable

import numpy as np

from cosim.core.clock import us
from cosim.core.params import Params
from cosim.core.rng import stream
from cosim.core.types import (
    ProgressHook,
    RunResult,
    Sample,
    SampleColumns,
    SampleHook,
    SampleSink,
    Snapshot,
)
from cosim.sim.agreement import (
    center_columns,
    consensus_bank,
    statistics_of,
    to_wire,
    within_range,
)
from cosim.sim.world import choose_failures, failure_steps, initial_world, world_mobility
from cosim.swarm.clustering import LloydTracker
from cosim.swarm.grid import PairTracker
from cosim.swarm.law import control_mated, control_mated_each, zoh_step
from cosim.swarm.matching import Candidates, CoverageTracker, assign
from cosim.swarm.metrics import sample

log = logging.getLogger(__name__)


def f32(x: np.ndarray) -> np.ndarray:
    """Round to float32 and back: what a MAVLink float field does to a value."""
    return np.asarray(x, dtype=np.float32).astype(np.float64)


class Kernel:
    """Synchronous reference loop for one scenario and seed."""

    def __init__(self, params: Params, seed: int) -> None:
        self.params = params
        self.seed = seed
        self.world = initial_world(params, seed)
        self.mobility = world_mobility(params, self.world, seed)
        self.failure_rng = stream(seed, "failures")
        self.tracker = CoverageTracker(params)
        self.pair_tracker = PairTracker(params.r)
        self.lloyd = LloydTracker()
        self.events: list[dict] = []
        #: centres = "consensus": every MAP's estimates; the truth starts where they do
        self.consensus = consensus_bank(params, seed) if params.centers == "consensus" else None
        if self.consensus is not None:
            self.world.centers = self.consensus.estimates[0].copy()
        #: centres = "ground": what the MAPs hold (frozen at a ground outage)
        self.held: np.ndarray | None = None
        self._bytes_at_sample = 0
        if params.jamming:
            log.warning("the kernel has no radio: the scenario's jamming events are ignored")

    def _apply_failures(self, k: int, due: list) -> None:
        """Fail the MAPs of every event due at step k."""
        w = self.world
        while due and due[0][0] <= k:
            _, event = due.pop(0)
            victims = choose_failures(event, w.q, w.alive, self.params.r, self.failure_rng)
            w.alive[victims] = False
            w.p[victims] = 0.0
            w.fail_time_s[victims] = k * self.params.ts
            self.tracker.reset()
            self.events.append(
                {"t_s": k * self.params.ts, "kind": "failure", "maps": victims.tolist()}
            )

    def _control(self, idx: np.ndarray, n_users: np.ndarray) -> np.ndarray:
        """u (L_alive×2) of the alive MAPs, with wire rounding when the params ask for it."""
        w, prm = self.world, self.params
        q, p = w.q[idx], w.p[idx]
        if prm.wire_float32:
            q, p = f32(q), f32(p)
        i, j = self.pair_tracker.candidates(q)
        mate = self.pair_tracker.mates(len(q))
        if self.consensus is not None:  # each MAP its own estimates (not sent: no rounding)
            centers = self.consensus.targets[idx]
            u = control_mated_each(q, p, n_users, centers, i, j, mate, prm.law_record)
        else:
            centers = self._held_centers()
            u = control_mated(q, p, n_users, centers, i, j, mate, prm.law_record)
        return f32(u) if prm.wire_float32 else u

    def _held_centers(self) -> np.ndarray:
        """The centres the MAPs hold (ground mode): the ground's, rounded as the wire does,
        until a ground outage; then the last ones they heard."""
        if self.held is None:
            return f32(self.world.centers) if self.params.wire_float32 else self.world.centers
        return self.held

    def _ground_outage(self, t_s: float) -> None:
        """The ground station and its link die at `ground_outage`: the centres freeze."""
        out = self.params.ground_outage
        if self.held is None and out is not None and self.consensus is None and t_s >= out:
            self.held = self._held_centers().copy()
            self.events.append({"t_s": t_s, "kind": "ground_outage"})

    def _consensus_round(self, k: int, idx: np.ndarray) -> None:
        """One synchronous consensus round on the ideal MAP graph (the pairs within r),
        when a beacon period starts at step k: every alive MAP pushes, every neighbour
        receives, as the co-simulation's ideal radio delivers it."""
        prm, w, bank = self.params, self.world, self.consensus
        t_us, period_us = us(k * prm.ts), us(prm.beacon_period_s)
        if k and t_us // period_us == us((k - 1) * prm.ts) // period_us:
            return
        q = f32(w.q[idx]) if prm.wire_float32 else w.q[idx]

        def server() -> np.ndarray:
            local = assign(self.tracker.candidates(w.y, w.q[idx]), prm)[0]
            return np.where(local >= 0, idx[np.maximum(local, 0)], -1)

        epochs, totals = bank.round(idx, t_us, statistics_of(w.y, server))
        if prm.wire_float32:
            totals = to_wire(totals)
        i, j = self.pair_tracker.candidates(q)  # receiver i hears sender j
        near = within_range(q[i], q[j], prm.r)
        i, j = i[near], j[near]
        bank.receive(idx[i], idx[j], epochs[j], totals[j], np.full(len(i), t_us))

    def run(
        self,
        on_sample: SampleHook | None = None,
        progress: ProgressHook | None = None,
        keep: SampleSink | None = None,
    ) -> RunResult:
        """Integrate the whole run; return samples taken every `sample_period_s` (into
        `keep`; None: every one, as compact columns)."""
        prm, w = self.params, self.world
        n_steps, every = prm.n_steps, prm.sample_every
        due = failure_steps(prm)
        samples = SampleColumns() if keep is None else keep
        progress_every = max(1, n_steps // 100)
        t0 = time.perf_counter()
        for k in range(n_steps + 1):
            t_s = round(k * prm.ts, 9)
            self._apply_failures(k, due)
            self._ground_outage(t_s)
            idx = w.alive_idx
            n_users = self.tracker.n_users(w.y, w.q[idx])
            if self.consensus is not None:
                self._consensus_round(k, idx)
            # the co-simulation's order: radio, the centres (the truth), then a sample
            w.centers = self.lloyd.step(w.y, w.centers, prm.kmeans_iters)
            if k % every == 0 or k == n_steps:
                samples.append(self._sample(t_s, idx, n_users, on_sample))
            if k == n_steps:
                break
            u = self._control(idx, n_users)
            w.q[idx], w.p[idx] = zoh_step(w.q[idx], w.p[idx], u, prm.ts)
            w.y = self.mobility.step(w.y)
            done = k + 1  # steps completed
            if progress is not None and (done % progress_every == 0 or done == n_steps):
                progress(done / n_steps)
        wall_s = time.perf_counter() - t0
        stats = {
            "matching_rebuilds": self.tracker.rebuilds,
            "matching_evaluations": self.tracker.evaluations,
            "pair_rebuilds": self.pair_tracker.rebuilds,
        }
        return RunResult(samples, w, wall_s, n_steps, stats, self.events)

    def _aspirations(self) -> np.ndarray:
        return self.tracker.nearest

    def _center_columns(self, idx: np.ndarray) -> dict:
        """The sample's centre columns (`center_columns`) for the alive MAPs."""
        bank = self.consensus
        if bank is not None:
            held = bank.targets[idx]
            sent, self._bytes_at_sample = bank.bytes_sent - self._bytes_at_sample, bank.bytes_sent
        else:
            held, sent = np.broadcast_to(self._held_centers(), (len(idx), self.params.k, 2)), 0
        return center_columns(held, self.world.centers, sent, self.params.sample_period_s)

    def centers_held(self) -> np.ndarray:
        """(L, k, 2) the centres each MAP holds now (its consensus estimates, or the ground's)."""
        if self.consensus is not None:
            return self.consensus.targets.copy()
        return np.broadcast_to(self._held_centers(), (self.params.L, self.params.k, 2)).copy()

    def _sample(
        self, t_s: float, idx: np.ndarray, n_users: np.ndarray, hook: SampleHook | None
    ) -> Sample:
        """Metrics of the current state; also hands a snapshot to the observer hook."""
        prm, w = self.params, self.world
        q = w.q[idx]

        def candidates() -> Candidates:
            return self.tracker.candidates(w.y, q)

        served = served_count(n_users, candidates, prm)
        i, j, _ = self.pair_tracker.pairs(q)
        s = sample(t_s, q, served, n_users, prm, pairs=(i, j))
        s = dataclasses.replace(s, **self._center_columns(idx))
        if hook is not None:
            events = tuple(self.events)
            hook(
                Snapshot(
                    t_s,
                    w,
                    idx,
                    n_users,
                    s,
                    local_assignment(candidates, prm),
                    events=events,
                    aspirations=self._aspirations,
                    centers_held=self.centers_held,
                )
            )
        return s


def served_count(n_users: np.ndarray, candidates: Callable[[], Candidates], params: Params) -> int:
    """Served MSDs: Σ min(N_u^j, N_max) for nearest matching, else the capacitated result."""
    if params.matching == "nearest":
        return int(np.minimum(n_users, params.n_max).sum())
    return assign(candidates(), params)[2]


def local_assignment(candidates: Callable[[], Candidates], params: Params):
    """A snapshot's assignment: computed from the tracker's candidates when asked for."""
    return lambda: assign(candidates(), params)[0]
