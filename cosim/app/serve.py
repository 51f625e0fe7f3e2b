"""`cosim serve`: the co-simulation paced to the wall clock, each vehicle a PX4-like
autopilot on its own UDP port (vehicles/udp.py, vehicles/px4.py).

The simulated swarm inside is the one `cosim run` builds; this mode adds the PX4 layer
to its vehicles, the UDP edge, and a loop that advances the simpy clock to
speed × wall time, reading sockets between slices. The wall clock is read only here,
at the edge; the simulation itself stays on its own clock.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.core.clock import US
from cosim.core.errors import ScenarioError
from cosim.core.params import Params
from cosim.core.types import ProgressHook, RunResult, SampleHook
from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.messages import MAX_SYSID, network_of, networks_for
from cosim.sim.engine import CoSimulation, Phase, everyone
from vehicles.px4 import KINDS, Px4Dynamics, Px4Fleet, mode_name
from vehicles.udp import EdgeError, UdpEdge

log = logging.getLogger(__name__)

LAG_WARN_S = 0.25  # simulated seconds behind the wall clock before the one warning
MAX_POLL_S = 0.02  # longest wait for datagrams between two simulation slices


@dataclass(frozen=True)
class ServeOptions:
    """The edge's settings (`cosim serve` flags)."""

    speed: float = 1.0
    vehicle_base_port: int = 15540
    api_base_port: int = 14540
    gcs: tuple[str, int] | None = ("127.0.0.1", 14550)
    bind: str = "127.0.0.1"
    signing_key: bytes | None = None


def parse_gcs(text: str) -> tuple[str, int] | None:
    """`HOST:PORT` or `none` (no GCS link)."""
    if text.strip().lower() == "none":
        return None
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ScenarioError(f"--gcs {text!r}: expected HOST:PORT (e.g. 127.0.0.1:14550) or none")
    return host, int(port)


class Served:
    """A co-simulation whose vehicles are served on UDP, run paced to the wall clock."""

    def __init__(self, params: Params, seed: int, taps: list, options: ServeOptions) -> None:
        if params.L > MAX_SYSID:
            raise ScenarioError(
                f"cosim serve: L = {params.L} vehicles would need {networks_for(params.L)} "
                f"MAVLink networks; it serves one (at most {MAX_SYSID} vehicles, system ids "
                "1–254, one GCS link); co-simulate more with cosim run (one tlog per network)"
            )
        if not options.speed > 0 or not math.isfinite(options.speed):
            raise ScenarioError(f"--speed {options.speed}: must be a positive number")
        self.params, self.options = params, options
        self.sim = sim = CoSimulation(params, seed, taps)
        self.px4 = Px4Fleet(
            params,
            params.L,
            sim.endpoint.sysids,
            airborne=params.vehicle_start == "offboard",
            companions=params.companions,
            events=sim.events,
        )
        self.px4.home_xy[:] = sim.world.q  # PX4 sets home where it arms: here, the start
        sim.dynamics = Px4Dynamics(sim.dynamics, self.px4)
        sim.endpoint.blocked[:] = self.px4.blocked()
        signer = verifier = None
        if options.signing_key is not None:
            from cosim.mavlink.signing import Signer, Verifier

            signer = Signer(options.signing_key)
            verifier = Verifier(options.signing_key, signer=signer)
        try:
            self.edge = UdpEdge(
                sim.endpoint.sysids,
                options.bind,
                options.vehicle_base_port,
                options.api_base_port,
                options.gcs,
                signer,
                verifier,
            )
        except EdgeError as exc:
            raise ScenarioError(str(exc)) from None
        if taps:
            self.edge.taps.append(self._tlog_tap())
        sim.every(params.ts, Phase.TELEMETRY, self._streams)
        sim.taken_over = self.px4.taken_over
        sim.column_hooks.append(lambda: {"maps_taken_over": int(self.px4.taken_over().sum())})
        self.extra_columns = (*CoSimulation.extra_columns, "maps_taken_over")
        self.lag_warned = False
        self.max_lag_s = 0.0  # most simulated seconds behind speed × wall time, over the run

    def _tlog_tap(self):
        """The edge's datagrams (either way) to the co-simulation's taps, on link "udp"."""

        def tap(frames: list[bytes]) -> None:
            batch = FrameBatch.from_frames(frames)
            owner = everyone(len(batch))  # the one network served (L ≤ MAX_SYSID)
            for t in self.sim.taps:  # the taps as the co-simulation calls them
                t(self.sim.env.now, "udp", batch, owner)

        return tap

    # ------------------------------------------------------------------ endpoints

    def endpoints(self) -> list[dict]:
        """One row per vehicle: MAP id, its MAVLink network and system id, vehicle port,
        push port ((network, sysid) is how the MAP is named in tlogs and replays)."""
        e = self.edge
        return [
            {
                "map": i,
                "network": int(network_of(i)),
                "sysid": int(e.sysids[i]),
                "vehicle_port": e.ports[i],
                "push_port": e.api[i].addr[1],
            }
            for i in range(e.n)
        ]

    def endpoint_table(self) -> str:
        o = self.options
        gcs = "none" if o.gcs is None else f"{o.gcs[0]}:{o.gcs[1]}"
        lines = [
            f"cosim serve: {self.params.L} vehicle(s) on {o.bind}, speed {o.speed:g}x; "
            f"GCS link {gcs}; signing {'on' if o.signing_key else 'off'}",
            f"{'MAP':>4} {'net':>3} {'sysid':>5} {'vehicle port':>12} {'push port':>9}",
        ]
        lines += [
            f"{r['map']:>4} {r['network']:>3} {r['sysid']:>5} {r['vehicle_port']:>12} "
            f"{r['push_port']:>9}"
            for r in self.endpoints()
        ]
        return "\n".join(lines)

    def write_endpoints_json(self, path: Path) -> None:
        o = self.options
        data = {
            "bind": o.bind,
            "gcs": None if o.gcs is None else f"{o.gcs[0]}:{o.gcs[1]}",
            "speed": o.speed,
            "vehicles": self.endpoints(),
        }
        path.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")

    # ------------------------------------------------------------------ traffic

    def _streams(self) -> None:
        """Every tick: the streams due on each link kind, the replies asked for, texts."""
        sim, px4, edge = self.sim, self.px4, self.edge
        t_s = sim.env.now / US
        q, p, alive = sim.world.q, sim.world.p, sim.world.alive
        for kind in KINDS:
            if kind == "gcs" and edge.gcs is None:
                continue
            active = alive.copy()
            if kind == "peer":
                active &= edge.has_peer
            queued: dict[int, list[bytes]] = {}
            for name, ids in px4.due(kind, t_s, active).items():
                batch = px4.pack(kind, name, ids, q, p, t_s)
                for row, frame in zip(ids.tolist(), batch.frames.frames(), strict=True):
                    queued.setdefault(row, []).append(frame)
            for row, frames in queued.items():  # one datagram per vehicle and link, as PX4
                edge.send_frames(row, edge.peers(row, kind), frames, joined=True)
        for i, peer, name in px4.requested():
            batch = px4.pack(peer.kind, name, np.array([i]), q, p, t_s)
            edge.send_frames(i, [peer], batch.frames.frames())
        texts = px4.texts()
        if texts:  # STATUSTEXT to every link of the vehicle, through the Transport protocol
            frames = [edge.pack(i, msg, int(px4.seq["api"][i])) for i, msg in texts]
            for i, _ in texts:
                px4.seq["api"][i] += 1
            edge.send(FrameBatch.from_frames(frames), np.array([i for i, _ in texts]))

    def _inbound(self, timeout_s: float) -> None:
        """Datagrams that arrived: handled by the PX4 layer at the current time, answered."""
        sim, px4, edge = self.sim, self.px4, self.edge
        t_s = sim.env.now / US
        arrived = edge.poll(timeout_s)
        if not arrived:
            return
        for i, peer, msg in arrived:
            if not sim.world.alive[i]:  # a failed MAP neither sends nor receives
                continue
            try:
                replies = px4.handle(i, msg, peer, t_s, sim.world.q)
            except (ValueError, TypeError, OverflowError, AttributeError) as exc:
                edge.counters[i][f"dropped: {msg.get_type()} not handled"] += 1
                log.debug("vehicle %d: %s not handled: %s", i, msg.get_type(), exc)
                continue
            for reply in replies:
                frame = edge.pack(i, reply.msg, int(px4.seq[peer.kind][i]))
                px4.seq[peer.kind][i] += 1
                edge.send_frames(i, [reply.link], [frame])
        # only messages move a vehicle to or from its controller (a lost stream goes to hold:
        # blocked either way)
        sim.endpoint.blocked[:] = px4.blocked()

    # ------------------------------------------------------------------ the loop

    def run(self, on_sample: SampleHook | None, progress: ProgressHook | None) -> RunResult:
        """Run paced to the wall clock until the scenario's end (or an interruption)."""
        sim, env = self.sim, self.sim.env
        samples: list = []
        sampler = sim.start(on_sample, progress, samples)
        speed = self.options.speed
        slice_us = max(1, round(self.params.ts * US))  # the simulation advances in steps of ts
        wall0 = time.monotonic()
        next_us = slice_us
        try:
            while not sampler.triggered:
                due_s = wall0 + next_us / US / speed
                self._inbound(min(max(due_s - time.monotonic(), 0.0), MAX_POLL_S))
                if time.monotonic() < due_s:
                    continue  # keep listening until the slice is due
                env.run(until=next_us)
                next_us += slice_us
                self._check_lag(wall0, speed)
        finally:
            self.edge.close()
        wall = time.monotonic() - wall0
        return RunResult(samples, sim.world, wall, self.params.n_steps, self.stats_so_far(),
                         sim.events)  # fmt: skip

    def stats_so_far(self) -> dict:
        """The co-simulation's counters plus the edge's and the PX4 layer's, up to now."""
        return {
            **self.sim.stats_so_far(),
            "udp": self.udp_counters(),
            "px4": dict(self.px4.counters),
            "modes": self.modes(),
        }

    def _check_lag(self, wall0: float, speed: float) -> None:
        behind_s = (time.monotonic() - wall0) * speed - self.sim.env.now / US
        self.max_lag_s = max(self.max_lag_s, behind_s)
        if behind_s > LAG_WARN_S * max(speed, 1.0) and not self.lag_warned:
            self.lag_warned = True
            log.warning(
                "falling behind the wall clock: %.2f s of simulated time late at %gx; "
                "continuing as fast as the CPU allows (try a lower --speed)",
                behind_s,
                speed,
            )

    def udp_counters(self) -> dict[str, int]:
        total: dict[str, int] = {}
        for c in self.edge.counters:
            for k, v in c.items():
                total[k] = total.get(k, 0) + v
        return dict(sorted(total.items()))

    def modes(self) -> dict[str, int]:
        names = [
            mode_name(int(m), int(s)) for m, s in zip(self.px4.main, self.px4.sub, strict=True)
        ]
        return {name: names.count(name) for name in sorted(set(names))}
