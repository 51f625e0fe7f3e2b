"""The co-simulation: one simpy clock couples vehicles, radio, controllers and ground.

The engine only wires processes; physics lives in `vehicles/`, links (D2D and the
ground link) in `radio/`, the math in `cosim/swarm/`. Simulated time is an integer count
of microseconds, so periods never drift and runs are bit-for-bit repeatable; same-instant
events run in a fixed phase order (`cosim.sim.phases`). What the live floor adds (a PX4
layer, radio ports, outside vehicles, a paced environment) comes in through the
constructor as `Edge`s and `env` (`cosim.sim.edges`), never patched in afterwards.

With `fuzz_fraction` > 0 every receiver gets that fraction of its frames damaged on the
way in (`cosim.vehicles.transport.Fuzzer`, one generator per receiver outside the run's other
streams): the vehicles (downlink), the controllers' vehicle links (uplink), the ground
link's and the radio's copies. What the receivers refuse is in `stats["rejected"]`, what
was damaged in `stats["fuzz_injected"]`.
"""

from __future__ import annotations

import dataclasses
import heapq
import logging
import time
from collections.abc import Callable, Generator, Sequence

import numpy as np
import simpy

from cosim.core.clock import US, us
from cosim.core.errors import ScenarioError
from cosim.core.params import Params
from cosim.core.rng import stream
from cosim.core.types import (
    ProgressHook,
    RunResult,
    SampleColumns,
    SampleHook,
    SampleSink,
    Snapshot,
)
from cosim.mavlink.codec import FrameBatch, ParsedBatch
from cosim.mavlink.messages import (
    DEBUG_ARRAY,
    GCS_COMPID,
    GCS_SYSID,
    MAX_CENTERS,
)
from cosim.radio.ground import make_ground_model
from cosim.radio.medium import Medium
from cosim.radio.models import make_loss_model
from cosim.sim.agreement import center_columns, consensus_bank, statistics_of
from cosim.sim.controller import ControllerBank, centers_fields
from cosim.sim.damage import RECEIVERS, make_fuzzers
from cosim.sim.edges import Edge
from cosim.sim.kernel import local_assignment, served_count
from cosim.sim.phases import FrameTap, Phase, everyone, wake
from cosim.sim.world import choose_failures, failure_steps, initial_world, world_mobility
from cosim.swarm.clustering import LloydTracker
from cosim.swarm.matching import CoverageTracker
from cosim.swarm.metrics import sample
from cosim.vehicles.dynamics import make_dynamics
from cosim.vehicles.endpoint import FleetEndpoint
from cosim.vehicles.transport import MemoryTransport, refusal_reasons

log = logging.getLogger(__name__)

RX_REPORT_S = 1.0  # period of the RXCOUNT reports in the tlog

__all__ = ["RECEIVERS", "CoSimulation", "Edge", "FrameTap", "Phase", "everyone", "wake"]


class CoSimulation:
    """Builds the simpy world of one scenario and seed and runs it."""

    extra_columns = ("pdr", "beacons_delivered_per_s", "setpoints_refused", "frames_corrupted")

    def __init__(
        self,
        params: Params,
        seed: int,
        taps: list[FrameTap] | None = None,
        *,
        env: simpy.Environment | None = None,
        builtin: np.ndarray | None = None,
        edges: Sequence[Edge] = (),
    ) -> None:
        """`env`: the simpy environment to run on (the live floor's paced one; default a
        plain one, as fast as the CPU allows); `builtin`: the MAPs whose companion is the
        built-in controller (default all); `edges`: the parts outside the swarm."""
        if params.k > MAX_CENTERS:
            raise ScenarioError(
                f"key 'k': value {params.k} is not allowed: at most {MAX_CENTERS} in cosim"
            )
        self.params, self.seed = params, seed
        self.env = simpy.Environment() if env is None else env
        self.world = initial_world(params, seed)
        self.mobility = world_mobility(params, self.world, seed)
        self.tracker = CoverageTracker(params)
        self.lloyd = LloydTracker()
        self._alive_idx: np.ndarray | None = None
        self.n_users = np.zeros(params.L, dtype=np.int64)
        gusts = [stream(seed, "vehicles", i) for i in range(params.L)]
        self.dynamics = make_dynamics(params, params.L, gusts)
        self.endpoint = FleetEndpoint(params.L, params.h)
        self.controllers = ControllerBank(params, params.L)
        #: centers = "consensus": no ground station; the MAPs agree (`cosim.sim.agreement`)
        self.consensus = consensus_bank(params, seed) if params.centers == "consensus" else None
        if self.consensus is not None:
            self.world.centers = self.consensus.estimates[0].copy()  # the truth's start
        #: the ground station and its link died (`ground_outage`); always with consensus
        self.ground_dead = self.consensus is not None
        self._bytes_at_sample = 0
        self.fuzzers = make_fuzzers(params, seed)
        self.medium = Medium(
            params, make_loss_model(params), DEBUG_ARRAY, stream(seed, "radio"), self.schedule_rx,
            fuzzer=self.fuzzers.get("radio"), classify=refusal_reasons,
        )  # fmt: skip
        self.ground_link = make_ground_model(params)
        self.ground_rng = stream(seed, "ground")
        self.failure_rng = stream(seed, "failures")
        self.taps: list[FrameTap] = list(taps or [])
        # the vehicle links, both ways: vehicle → companion and companion → vehicle; the
        # taps see their frames in `_on_link` (the link index is the owner)
        #: MAPs whose companion is the built-in controller (`cosim serve --companion`
        #: clears some): the others get no telemetry into the bank, so they never beacon
        #: or act, and send no companion heartbeat; their knowledge rows stay unused
        self.builtin = np.ones(params.L, dtype=bool) if builtin is None else builtin.copy()
        if self.consensus is not None:  # an outside companion's centres are its own
            self.controllers.use_consensus(self.consensus, self.builtin)
        self.uplink = MemoryTransport(self._to_controllers, (), self.fuzzers.get("controller"))
        self.downlink = MemoryTransport(
            lambda batch, link: self.endpoint.receive(batch, link, self.t_s),
            (),
            self.fuzzers.get("vehicle"),
        )
        self.events: list[dict] = []
        self.frames: dict[str, int] = {}
        self._window = {"sent": 0, "delivered": 0, "refused": 0, "corrupted": 0}
        self._matched_at = -1
        self.edges = tuple(edges)
        #: instants of the radio deliveries to come (a heap), kept only with edges: a
        #: paced loop stops the clock at each (`next_radio_us`)
        self._radio_due_us: list[int] | None = [] if self.edges else None
        added = (c for e in self.edges for c in e.added_columns)
        self.extra_columns = (*CoSimulation.extra_columns, *added)
        for edge in self.edges:
            edge.built(self)
        for edge in self.edges:
            self.dynamics = edge.dynamics(self.dynamics)
        self.taken_over = self._taken_over if self.edges else None

    # ------------------------------------------------------------------ plumbing

    def tap(self, link: str, batch: FrameBatch, owner: np.ndarray) -> None:
        """Hand a batch and its frames' owners (`FrameTap`) to every tap (tlog); count it."""
        self.frames[link] = self.frames.get(link, 0) + len(batch)
        for tap in self.taps:
            tap(self.env.now, link, batch, owner)

    def _on_link(self, transport: MemoryTransport, batch: FrameBatch, idx: np.ndarray) -> None:
        """Send a batch on the vehicle links `idx` (frame k on MAP idx[k]'s), seen by the
        taps first, as the transport's observers would."""
        if len(batch):
            self.tap("vehicle", batch, idx)
        transport.send(batch, idx)

    def schedule_rx(self, delay_us: int, callback: Callable[[], None]) -> None:
        """Run a radio delivery's callback after delay_us (the medium's scheduler)."""
        if self._radio_due_us is not None:
            self.note_radio_due(int(self.env.now) + int(delay_us))
        wake(self.env, delay_us, Phase.RADIO_RX).callbacks.append(lambda _ev: callback())

    def note_radio_due(self, t_us: int) -> None:
        """A radio event at t_us that the medium did not schedule (a port's ingress)."""
        due = self._radio_due_us
        if due is not None:
            while due and due[0] < self.env.now:  # past ones: the heap holds what is to come
                heapq.heappop(due)
            heapq.heappush(due, int(t_us))

    def next_radio_us(self) -> int | None:
        """The next radio event's instant not yet run, if any (with edges only)."""
        due, now = self._radio_due_us, int(self.env.now)
        while due and due[0] < now:
            heapq.heappop(due)
        return due[0] if due else None

    def _taken_over(self) -> np.ndarray:
        """MAPs some edge's client flies now."""
        out = np.zeros(self.params.L, dtype=bool)
        for edge in self.edges:
            mask = edge.taken_over()
            if mask is not None:
                out |= mask
        return out

    def _every(
        self,
        period_s: float,
        phase: Phase,
        action: Callable[[], None],
        start_s: float = 0.0,
        at_end: bool = False,
    ) -> Generator[simpy.Event, None, None]:
        """Process: run `action` every period from start until the end of the run, and
        once more exactly at the end if `at_end` and the period does not land on it."""
        period, end = us(period_s), us(self.params.duration_s)
        t = us(start_s)
        yield wake(self.env, t, phase)
        while True:
            action()
            if t == end:
                return
            step = period if t + period <= end or not at_end else end - t
            t += step
            if t > end:
                return
            yield wake(self.env, step, phase)

    def _once(self, at_s: float, phase: Phase, action: Callable[[], None]):
        """Process: run `action` once at a given time."""
        yield wake(self.env, us(at_s), phase)
        action()

    @property
    def alive(self) -> np.ndarray:
        """Indices of the alive MAPs (cached; refreshed when MAPs fail). Do not modify."""
        if self._alive_idx is None:
            self._alive_idx = self.world.alive_idx
        return self._alive_idx

    @property
    def t_s(self) -> float:
        return self.env.now / US

    # ------------------------------------------------------------------ processes

    def _fail(self, event) -> Callable[[], None]:
        def act() -> None:
            w = self.world
            victims = choose_failures(event, w.q, w.alive, self.params.r, self.failure_rng)
            w.alive[victims] = False
            self._alive_idx = None
            w.p[victims] = 0.0
            w.fail_time_s[victims] = self.t_s
            self.tracker.reset()
            self._matched_at = -1
            self.events.append({"t_s": self.t_s, "kind": "failure", "maps": victims.tolist()})
            log.info("t=%.2f s: %d MAPs failed", self.t_s, len(victims))

        return act

    def _note(self, info: dict) -> Callable[[], None]:
        """An action that records an event (e.g. jamming starts) at the current time."""

        def act() -> None:
            self.events.append({"t_s": self.t_s, **info})

        return act

    def _to_controllers(self, batch: FrameBatch, link: np.ndarray) -> None:
        """Vehicle frames into the built-in controllers: only those of MAPs that have one."""
        if not self.builtin.all():
            keep = self.builtin[link]
            batch, link = batch.select(np.flatnonzero(keep)), link[keep]
        if len(batch):
            self.controllers.receive(batch, link)

    def set_alive(self, ids: np.ndarray, alive: bool, info: dict) -> None:
        """Fail or revive MAPs ids now (an external vehicle whose link was lost or came
        back): as a failure does, or undoes; an event records it (`info` names why)."""
        ids = np.asarray(ids, dtype=np.intp)
        w = self.world
        w.alive[ids] = alive
        self._alive_idx = None
        w.fail_time_s[ids] = np.nan if alive else self.t_s
        if not alive:
            w.p[ids] = 0.0
        self.tracker.reset()
        self._matched_at = -1
        kind = "revived" if alive else "failure"
        self.events.append({"t_s": self.t_s, "kind": kind, "maps": ids.tolist(), **info})
        log.info("t=%.2f s: MAP(s) %s %s (%s)", self.t_s, ids.tolist(), kind, info)

    def _move_msds(self) -> None:
        self.world.y = self.mobility.step(self.world.y)

    def _move_and_step(self) -> None:
        """Phases MSD_MOVE then VEHICLE_STEP of one integration step."""
        self._move_msds()
        self._step_vehicles()

    def _step_vehicles(self) -> None:
        w, ts = self.world, self.params.ts
        self.dynamics.step(w.q, w.p, self.endpoint.setpoints, self.alive, self.t_s - ts, ts)

    def _match(self) -> None:
        """Ground-truth user counts of the alive MAPs, once per instant and only when
        needed (beacons and samples): nothing else reads them, and the tracker is exact
        whatever the call pattern."""
        if self._matched_at == self.env.now:
            return
        self._matched_at = self.env.now
        idx = self.alive
        counts = self.tracker.n_users(self.world.y, self.world.q[idx])
        self.n_users[:] = 0
        self.n_users[idx] = counts
        self.controllers.own_users[:] = self.n_users

    def _telemetry(self) -> None:
        idx = self.alive
        batch = self.endpoint.telemetry(self.world.q, self.world.p, idx, self.env.now // 1000)
        self._on_link(self.uplink, batch, idx)

    def _heartbeat(self) -> None:
        """1 Hz HEARTBEATs both ways on every vehicle link (autopilot and companion)."""
        idx = self.alive
        self._on_link(self.uplink, self.endpoint.heartbeat(idx), idx)
        own = idx[self.builtin[idx]]
        self._on_link(self.downlink, self.controllers.heartbeat(own), own)

    def _beacons(self) -> None:
        self._match()
        idx = self.alive
        senders = idx[self.controllers.has_telemetry[idx]]
        consensus = self._consensus_round(senders) if self.consensus is not None else None
        batch = self.controllers.beacons(senders, self.env.now, consensus)
        self.tap("radio", batch, senders)  # frame k is MAP senders[k]'s beacon
        self.medium.broadcast(self.t_s, batch, senders, idx, self.world.q, self._beacons_delivered)

    def _consensus_round(self, senders: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The beaconing MAPs push (a new epoch: they agree and restart from the MSDs
        they serve now) and fly to their estimates; returns what their beacons carry."""
        stats = statistics_of(self.world.y, self.served_by)
        out = self.consensus.round(senders, self.env.now, stats)
        self.controllers.hold_estimates(senders)
        return out

    def served_by(self) -> np.ndarray:
        """Each MSD's serving MAP now (MAP ids; −1: unserved): the matching over the alive
        MAPs, what each MAP's access point knows of the MSDs it serves (consensus)."""
        w, idx = self.world, self.alive
        local = local_assignment(lambda: self.tracker.candidates(w.y, w.q[idx]), self.params)()
        return np.where(local >= 0, idx[np.maximum(local, 0)], -1)

    def _beacons_delivered(self, parsed: ParsedBatch, senders, frame, receiver) -> None:
        """Built-in beacon copies the medium delivered: into the MAPs, then to the edges."""
        self.deliver_beacons(parsed, senders, frame, receiver)
        for edge in self.edges:
            edge.beacons_delivered(parsed, senders, frame, receiver)

    def deliver_beacons(self, parsed: ParsedBatch, senders, frame, receiver) -> None:
        """Delivered beacon copies (pairs frame[n] → MAP receiver[n]) into the live MAPs."""
        alive = self.world.alive[receiver]
        if not alive.all():
            frame, receiver = frame[alive], receiver[alive]
        self.controllers.on_beacons(parsed, frame, receiver, self.env.now)

    def _rx_reports(self) -> None:
        """Once a second each MAP logs whose beacons it heard (for tlog replay only)."""
        batch, owner = self.controllers.rx_reports(self.alive, self.env.now)
        if len(batch):
            self.tap("radio-report", batch, owner)

    def _ground(self) -> None:
        w, prm = self.world, self.params
        w.centers = self.lloyd.step(w.y, w.centers, prm.kmeans_iters)  # also the truth
        if self.ground_dead:
            return
        batch = DEBUG_ARRAY.pack(
            centers_fields(w.centers, self.env.now), sysid=GCS_SYSID, compid=GCS_COMPID
        )
        self.tap("ground", batch, everyone(len(batch)))  # on every network's channel
        idx = self.alive
        gcs = np.array([-1])  # the ground station: not a MAP
        _, got = self.ground_link.deliver(None, gcs, idx, w.q, self.t_s, self.ground_rng)
        idx = idx[got[0]]

        def deliver(_ev: simpy.Event) -> None:
            reached = idx[self.world.alive[idx]]
            self._deliver_centers(batch, reached)
            for edge in self.edges:
                edge.centers_delivered(batch, reached)

        wake(self.env, 0, Phase.GROUND_RX).callbacks.append(deliver)

    def _ground_outage(self) -> None:
        """The ground station and its link die: no CENTERS from now on (the MAPs keep
        the last ones they heard); the truth goes on for the metrics."""
        self.ground_dead = True
        self.events.append({"t_s": self.t_s, "kind": "ground_outage"})
        log.info("t=%.2f s: the ground station is lost", self.t_s)

    def _deliver_centers(self, batch: FrameBatch, receivers: np.ndarray) -> None:
        """The CENTERS frame into the MAPs it reached; with fuzzing, some of them get a
        damaged copy instead."""
        fuzzer = self.fuzzers.get("ground")
        if fuzzer is None:
            self.controllers.receive_centers(batch, receivers)
            return
        hit = fuzzer.hit_copies(len(receivers))
        self.controllers.receive_centers(batch, receivers[~hit])
        if hit.any():
            copies = fuzzer.damage(batch, np.zeros(int(hit.sum()), dtype=np.intp))
            self.controllers.receive_center_copies(copies, receivers[hit])

    def _control(self) -> None:
        ids = self.controllers.ready(self.alive)
        if len(ids) == 0:
            return
        u = self.controllers.control(ids, self.env.now)
        self._on_link(self.downlink, self.controllers.setpoints(ids, u, self.env.now), ids)
        if self.endpoint.refusals:
            self.events.extend(self.endpoint.refusals)
            self.endpoint.refusals.clear()

    def _sample(self, hook: SampleHook | None, progress: ProgressHook | None, out: SampleSink):
        def act() -> None:
            self._match()
            prm, w = self.params, self.world
            idx = self.alive
            q, n_users = w.q[idx], self.n_users[idx]

            def candidates():
                return self.tracker.candidates(w.y, q)

            served = served_count(n_users, candidates, prm)
            s = sample(round(self.t_s, 9), q, served, n_users, prm)
            s = dataclasses.replace(s, **self._center_columns(idx))
            out.append(s)
            if hook is not None:
                snap = Snapshot(s.t_s, w, idx, n_users, s, local_assignment(candidates, prm),
                                self._window_stats(), tuple(self.events), self._link_counts,
                                self._aspirations, self.taken_over, self._centers_all)  # fmt: skip
                hook(snap)
            if progress is not None:
                progress(self.t_s / prm.duration_s)

        return act

    def _aspirations(self) -> np.ndarray:
        return self.tracker.nearest

    def _center_columns(self, idx: np.ndarray) -> dict:
        """The sample's centre columns (`center_columns`): the alive MAPs that hold centres
        against the truth; the consensus bytes their beacons carried since the last one."""
        bank, bytes_now = self.consensus, 0
        if bank is not None:
            bytes_now = bank.bytes_sent
        sent, self._bytes_at_sample = bytes_now - self._bytes_at_sample, bytes_now
        return center_columns(
            self.centers_held(idx), self.world.centers, sent, self.params.sample_period_s
        )

    def _centers_all(self) -> np.ndarray:
        """(L, k, 2) every MAP's centres now, NaN where it holds none (`Snapshot`)."""
        c = self.controllers
        out = c.centers.view(np.float64).reshape(self.params.L, self.params.k, 2).copy()
        out[~c.has_centers] = np.nan
        return out

    def centers_held(self, ids: np.ndarray | None = None) -> np.ndarray:
        """(n, k, 2) the centres MAPs ids (default: every MAP) fly to now, of those that
        hold some (the built-in controllers' estimates or the ground's last centres)."""
        c = self.controllers
        ids = np.arange(self.params.L) if ids is None else ids
        ids = ids[c.has_centers[ids]]
        return c.centers[ids].view(np.float64).reshape(len(ids), self.params.k, 2)

    def _link_counts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(sorted keys sender · L + receiver, sent, delivered) of every link used."""
        keys, counts = self.medium.counters.keyed()
        return keys, counts[:, 0].copy(), counts[:, 1].copy()

    def _window_stats(self) -> dict[str, float]:
        """Radio and MAVLink columns over the window since the previous sample."""
        totals = self.medium.counters.totals()
        refused = self.endpoint.counters["setpoints_refused"]
        now = {
            "sent": totals["sent"],
            "delivered": totals["delivered"],
            "refused": refused,
            "corrupted": totals["corrupted"],
        }
        d = {k: now[k] - self._window[k] for k in now}
        self._window = now
        window_s = self.params.sample_period_s
        out = {
            "pdr": d["delivered"] / d["sent"] if d["sent"] else float("nan"),
            "beacons_delivered_per_s": d["delivered"] / window_s,
            "setpoints_refused": d["refused"],
            "frames_corrupted": d["corrupted"],
        }
        for edge in self.edges:
            out.update(edge.columns())
        return out

    # ------------------------------------------------------------------ run

    def start(self, hook: SampleHook | None, progress: ProgressHook | None, out: SampleSink):
        """Start every process; the sampler's process (it ends at duration_s)."""
        return self._start(hook, progress, out)

    def _start(self, hook: SampleHook | None, progress: ProgressHook | None, out: SampleSink):
        prm, env = self.params, self.env
        for edge in self.edges:  # first: the edges' processes were the first started
            for period_s, phase, action in edge.periodic():
                env.process(self._every(period_s, phase, action))
        for step, event in failure_steps(prm):
            env.process(self._once(step * prm.ts, Phase.FAIL, self._fail(event)))
        for e in prm.jamming:
            for at_s, kind in ((e.t_start_s, "jamming_start"), (e.t_end_s, "jamming_end")):
                info = {"kind": kind, "center_m": e.center_m, "radius_m": e.radius_m}
                env.process(self._once(at_s, Phase.FAIL, self._note(info)))
        # MSD_MOVE and VEHICLE_STEP share their instants and nothing runs between them:
        # one process does both, in phase order (one simpy event per step, not two)
        env.process(self._every(prm.ts, Phase.MSD_MOVE, self._move_and_step, prm.ts))
        env.process(self._every(1.0 / prm.telemetry_hz, Phase.TELEMETRY, self._telemetry))
        env.process(self._every(1.0, Phase.TELEMETRY, self._heartbeat))
        if prm.companions:  # the MAP controllers: beacons, centres, control
            env.process(self._every(prm.beacon_period_s, Phase.RADIO_TX, self._beacons))
            env.process(self._every(prm.centroid_period_s, Phase.GROUND_TX, self._ground))
            if prm.ground_outage is not None and self.consensus is None:
                env.process(self._once(prm.ground_outage, Phase.FAIL, self._ground_outage))
            if self.taps:  # only a tlog reads them
                env.process(self._every(RX_REPORT_S, Phase.SAMPLE, self._rx_reports, RX_REPORT_S))
            env.process(self._every(prm.control_s, Phase.CONTROL, self._control))
        sampler = self._sample(hook, progress, out)
        return env.process(self._every(prm.sample_period_s, Phase.SAMPLE, sampler, at_end=True))

    def run(
        self,
        on_sample: SampleHook | None = None,
        progress: ProgressHook | None = None,
        keep: SampleSink | None = None,
    ) -> RunResult:
        """Run the whole scenario as fast as the CPU allows; the samples go to `keep`
        (None: every one, as compact columns), the result's `samples`."""
        samples = SampleColumns() if keep is None else keep
        sampler = self._start(on_sample, progress, samples)
        t0 = time.perf_counter()
        self.env.run(until=sampler)  # its last sample is at duration_s exactly
        wall = time.perf_counter() - t0
        return RunResult(samples, self.world, wall, self.params.n_steps, self._stats(), self.events)

    def stats_so_far(self) -> dict:
        """The run's counters up to now (an interrupted run's summary keeps them)."""
        return self._stats()

    def _stats(self) -> dict:
        c = self.endpoint.counters
        radio = self.medium.counters.totals()
        stats = {
            "mavlink_frames": dict(sorted(self.frames.items())),
            "vehicle": dict(sorted(c.items())),
            "radio": radio,
            "radio_pdr": radio["delivered"] / radio["sent"] if radio["sent"] else None,
            "heartbeats_received": int(self.controllers.heartbeats.sum()),
            "matching_rebuilds": self.tracker.rebuilds,
            "rejected": self._rejected(),
        }
        if self.consensus is not None:
            stats["consensus"] = {"bytes_sent": self.consensus.bytes_sent}
        if self.fuzzers:
            stats["fuzz_injected"] = {
                r: dict(sorted(f.injected.items())) for r, f in self.fuzzers.items()
            }
        return stats

    def _rejected(self) -> dict[str, dict[str, int]]:
        """Frames (broadcasts: copies) each receiver refused, by reason."""
        bank = self.controllers.rejected
        counts = {
            "vehicle": self.endpoint.rejected,
            "controller": bank["controller"],
            "ground": bank["ground"],
            "radio": self.medium.rejected + bank["radio"],
        }
        return {r: dict(sorted(c.items())) for r, c in counts.items()}
