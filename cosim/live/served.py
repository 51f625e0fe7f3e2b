"""`cosim serve`: the co-simulation paced to the wall clock, each vehicle a PX4-like
autopilot on its own UDP port (cosim/live/udp.py, vehicles/px4).

The simulated swarm inside is the one `cosim run` builds, on a `PacedEnvironment`;
`Served` is an `Edge` of it that adds the PX4 layer to its vehicles and the UDP edge,
and reads the sockets between the paced slices. The wall clock is read only at the
edges and in the paced environment; the simulation itself stays on its own clock.

Outside parts: every MAP has a radio port onto the simulated D2D radio
(`cosim.live.radio_ports`); `--companion` removes the built-in controller of some MAPs,
whose vehicle and radio ports then wait for the user's programs; `--vehicle i=URL`
replaces simulated vehicle i by an outside autopilot (`cosim.live.external`), which its
MAP controller commands and whose reported position the swarm uses. Such runs exist only
here, paced to the wall clock: outside processes cannot run in lockstep with the
simulation, so `cosim run` refuses them.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import math
import select
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.core.clock import US
from cosim.core.errors import ScenarioError
from cosim.core.params import Params
from cosim.core.types import ProgressHook, RunResult, SampleColumns, SampleHook, SampleSink
from cosim.live.clock import LAG_WARN_S, PacedEnvironment
from cosim.live.external import ExternalError, ExternalVehicle
from cosim.live.radio_ports import RadioBridge, RadioPorts
from cosim.live.udp import EdgeError, UdpEdge
from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.messages import MAX_SYSID, network_of, networks_for, sysid_of
from cosim.sim.edges import Edge, Periodic
from cosim.sim.engine import CoSimulation
from cosim.sim.phases import Phase, everyone
from cosim.vehicles.px4 import KINDS, Px4Dynamics, Px4Fleet, mode_name
from cosim.vehicles.px4.timesync import TimeBase

log = logging.getLogger(__name__)

__all__ = ["LAG_WARN_S", "ServeOptions", "Served", "VehicleSpec", "parse_companions",
           "parse_gcs", "parse_vehicles"]  # fmt: skip


def exposure_warning(bind: str, signing_key: bytes | None) -> str | None:
    """The warning for ports reachable from other machines with nothing to check who
    speaks (None on loopback, or with MAVLink 2 signing on)."""
    try:
        loopback = ipaddress.ip_address(bind).is_loopback
    except ValueError:  # a host name: only "localhost" is surely local
        loopback = bind == "localhost"
    if loopback or signing_key is not None:
        return None
    return (
        f"--bind {bind} without --signing-key: anyone who can reach these UDP ports can "
        "command the vehicles (arm, fly, change modes, upload missions); sign with "
        "--signing-key FILE, or bind 127.0.0.1"
    )


@dataclass(frozen=True)
class ServeOptions:
    """The edge's settings (`cosim serve` flags)."""

    speed: float = 1.0
    vehicle_base_port: int = 15540
    api_base_port: int = 14540
    gcs: tuple[str, int] | None = ("127.0.0.1", 14550)
    bind: str = "127.0.0.1"
    signing_key: bytes | None = None
    radio_base_port: int = 16540
    #: MAPs whose companion is the user's program (`--companion`), not the built-in one
    external_companions: frozenset[int] = frozenset()
    #: outside vehicles (`--vehicle`)
    vehicles: tuple[VehicleSpec, ...] = ()


@dataclass(frozen=True)
class VehicleSpec:
    """`--vehicle i=URL[,origin=N,E]`: MAP i's vehicle is the autopilot at URL, its local
    frame's origin at (N, E) m in the swarm frame (None: the MAP's start position)."""

    map: int
    url: str
    origin_m: tuple[float, float] | None = field(default=None)


URL_SCHEMES = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:", "/dev/", "com")


def parse_companions(values: list[str], n_maps: int) -> frozenset[int]:
    """`--companion external` (every MAP) or `--companion i,j,k=external`; repeatable."""
    out: set[int] = set()
    for text in values:
        ids, sep, what = text.strip().rpartition("=")
        if not sep:
            ids, what = "", text.strip()
        if what != "external":
            raise ScenarioError(
                f"--companion {text!r}: expected external or IDS=external (e.g. 0,3,5=external)"
            )
        out |= set(range(n_maps)) if not ids else _map_ids(ids, n_maps, f"--companion {text!r}")
    return frozenset(out)


def _map_ids(text: str, n_maps: int, flag: str) -> set[int]:
    ids = set()
    for part in text.split(","):
        part = part.strip()
        if not part.isdigit() or not int(part) < n_maps:
            raise ScenarioError(f"{flag}: {part!r} is not a MAP id (0 … {n_maps - 1})")
        ids.add(int(part))
    return ids


def parse_vehicles(values: list[str], n_maps: int) -> tuple[VehicleSpec, ...]:
    """`--vehicle i=URL[,origin=N,E]` (repeatable): one line for anything malformed."""
    specs: dict[int, VehicleSpec] = {}
    for text in values:
        flag = f"--vehicle {text!r}"
        head, sep, rest = text.partition("=")
        if not sep or not rest:
            raise ScenarioError(f"{flag}: expected I=URL[,origin=N,E] (e.g. "
                                "3=udpin:127.0.0.1:14560,origin=10,-5)")  # fmt: skip
        ids = _map_ids(head, n_maps, flag)
        if len(ids) != 1:
            raise ScenarioError(f"{flag}: one MAP id per --vehicle")
        (i,) = ids
        url, _, origin_text = rest.partition(",origin=")
        origin = None
        if origin_text:
            try:
                n, e = (float(v) for v in origin_text.split(","))
            except ValueError:
                raise ScenarioError(f"{flag}: origin={origin_text}: expected N,E in metres "
                                    "(two numbers)") from None  # fmt: skip
            if not (math.isfinite(n) and math.isfinite(e)):
                raise ScenarioError(f"{flag}: origin={origin_text}: must be finite")
            origin = (n, e)
        if not url.lower().startswith(URL_SCHEMES):  # (a serial device may have ",BAUD")
            raise ScenarioError(
                f"{flag}: {url!r} is not a pymavlink connection string "
                "(udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, /dev/…)"
            )
        if i in specs:
            raise ScenarioError(f"{flag}: MAP {i} already has a vehicle ({specs[i].url})")
        specs[i] = VehicleSpec(i, url, origin)
    return tuple(specs[i] for i in sorted(specs))


def parse_gcs(text: str) -> tuple[str, int] | None:
    """`HOST:PORT` or `none` (no GCS link)."""
    if text.strip().lower() == "none":
        return None
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ScenarioError(f"--gcs {text!r}: expected HOST:PORT (e.g. 127.0.0.1:14550) or none")
    return host, int(port)


class Served(Edge):
    """A co-simulation whose vehicles are served on UDP, run paced to the wall clock: the
    engine is built with this edge (PX4 layer, vehicle ports, outside vehicles) and the
    radio ports' bridge, on a `PacedEnvironment`."""

    added_columns = ("maps_taken_over",)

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
        if (warning := exposure_warning(options.bind, options.signing_key)) is not None:
            log.warning(warning)
        self.env = PacedEnvironment(options.speed)
        self.external: dict[int, ExternalVehicle] = {}
        self.edge: UdpEdge | None = None
        try:
            self.radio = RadioPorts(params.L, options.bind, options.radio_base_port,
                                    *self._radio_signing(options))  # fmt: skip
        except EdgeError as exc:
            raise ScenarioError(str(exc)) from None
        self.bridge = RadioBridge(self.radio, self.env.sim_us)
        self.companion_external = np.zeros(params.L, dtype=bool)
        self.companion_external[sorted(options.external_companions)] = True
        try:
            self.sim = CoSimulation(
                params,
                seed,
                taps,
                env=self.env,
                builtin=~self.companion_external,
                edges=(self.bridge, self),
            )
        except BaseException:  # fmt: skip
            self.close()
            raise
        if taps:
            self.edge.taps.append(self._tlog_tap())

    @property
    def extra_columns(self) -> tuple[str, ...]:
        """metrics.csv's columns after the core ones: the engine's, then this edge's."""
        return self.sim.extra_columns

    # ------------------------------------------------------------------ the edge's hooks

    def built(self, sim: CoSimulation) -> None:
        """The PX4 layer on the engine's vehicles, their UDP ports, the outside vehicles."""
        params, options = self.params, self.options
        self.sim = sim
        self.px4 = Px4Fleet(
            params,
            params.L,
            sim.endpoint.sysids,
            airborne=params.vehicle_start == "offboard",
            companions=params.companions,
            events=sim.events,
        )
        self.px4.home_xy[:] = sim.world.q  # PX4 sets home where it arms: here, the start
        sim.endpoint.blocked[:] = self.px4.blocked()
        self.edge = self._open_edge(sim.endpoint.sysids, options)
        self._open_external(options.vehicles)

    def dynamics(self, inner):
        """The PX4 layer's dynamics around the engine's; outside vehicles report their own."""
        px4 = Px4Dynamics(inner, self.px4)
        if not self.external:
            return px4
        return ExternalDynamics(px4, self.vehicle_external, self.external)

    def periodic(self) -> list[Periodic]:
        return [(self.params.ts, Phase.TELEMETRY, self._streams)]

    def columns(self) -> dict[str, float]:
        return {"maps_taken_over": int(self.px4.taken_over().sum())}

    def taken_over(self) -> np.ndarray:
        return self.px4.taken_over()

    # ------------------------------------------------------------------ building

    @staticmethod
    def _radio_signing(options: ServeOptions) -> tuple:
        """(signer, verifier) of the radio ports with a signing key (link id 1: their own
        streams beside the vehicle ports'), else (None, None)."""
        if options.signing_key is None:
            return None, None
        from cosim.mavlink.signing import Signer, Verifier

        signer = Signer(options.signing_key, link_id=1)
        return signer, Verifier(options.signing_key, signer=signer)

    @staticmethod
    def _open_edge(sysids: np.ndarray, options: ServeOptions) -> UdpEdge:
        """The vehicles' UDP ports (signed with the options' key, if any)."""
        signer = verifier = None
        if options.signing_key is not None:
            from cosim.mavlink.signing import Signer, Verifier

            signer = Signer(options.signing_key)
            verifier = Verifier(options.signing_key, signer=signer)
        try:
            return UdpEdge(sysids, options.bind, options.vehicle_base_port,
                           options.api_base_port, options.gcs, signer, verifier)  # fmt: skip
        except EdgeError as exc:
            raise ScenarioError(str(exc)) from None

    def _open_external(self, specs: tuple[VehicleSpec, ...]) -> None:
        """The outside vehicles' links; their MAPs wait, not alive, for a first HEARTBEAT."""
        sim = self.sim
        self.link_down: set[int] = set()
        self.vehicle_external = np.zeros(self.params.L, dtype=bool)
        self.forwarded_s = np.full(self.params.L, -math.inf)  # last setpoint time sent on
        try:
            for spec in specs:
                origin = sim.world.q[spec.map] if spec.origin_m is None else spec.origin_m
                self.external[spec.map] = ExternalVehicle(
                    spec.url, np.array(origin, dtype=float), float(self.params.h),
                    int(sysid_of(spec.map)), commanded=not self.companion_external[spec.map],
                )  # fmt: skip
        except ExternalError as exc:
            raise ScenarioError(str(exc)) from None
        if not self.external:
            return
        ids = np.array(sorted(self.external))
        self.vehicle_external[ids] = True
        sim.world.alive[ids] = False  # until its link is up
        self.link_down = set(ids.tolist())  # MAPs down because their link is (not yet) up
        sim.endpoint.blocked[ids] = False

    def close(self) -> None:
        """Every socket and link (safe to call twice, and on a half-built serve)."""
        if self.edge is not None:
            self.edge.close()
        self.radio.close()
        for ext in self.external.values():
            ext.close()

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
                "radio_port": self.radio.ports[i],
                "companion": "external" if self.companion_external[i] else "builtin",
                "vehicle": self.external[i].url if i in self.external else "simulated",
            }
            for i in range(e.n)
        ]

    def endpoint_table(self) -> str:
        o = self.options
        gcs = "none" if o.gcs is None else f"{o.gcs[0]}:{o.gcs[1]}"
        lines = [
            f"cosim serve: {self.params.L} vehicle(s) on {o.bind}, speed {o.speed:g}x; "
            f"GCS link {gcs}; signing {'on' if o.signing_key else 'off'}",
            f"{'MAP':>4} {'net':>3} {'sysid':>5} {'vehicle port':>12} {'push port':>9} "
            f"{'radio port':>10} {'companion':>9}  vehicle",
        ]
        lines += [
            f"{r['map']:>4} {r['network']:>3} {r['sysid']:>5} {r['vehicle_port']:>12} "
            f"{r['push_port']:>9} {r['radio_port']:>10} {r['companion']:>9}  {r['vehicle']}"
            for r in self.endpoints()
        ]
        return "\n".join(lines)

    def write_endpoints_json(self, path: Path) -> None:
        o = self.options
        data = {
            "bind": o.bind,
            "gcs": None if o.gcs is None else f"{o.gcs[0]}:{o.gcs[1]}",
            "speed": o.speed,
            "radio_base_port": o.radio_base_port,
            "vehicles": self.endpoints(),
        }
        path.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")

    # ------------------------------------------------------------------ traffic

    def _streams(self) -> None:
        """Every tick: the streams due on each link kind, the replies asked for, texts."""
        sim, px4, edge = self.sim, self.px4, self.edge
        t_s = sim.env.now / US
        q, p, alive = sim.world.q, sim.world.p, sim.world.alive
        self._forward_setpoints(t_s)
        for kind in KINDS:
            if kind == "gcs" and edge.gcs is None:
                continue
            active = alive & ~self.vehicle_external  # an outside vehicle speaks for itself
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
        self._send_replies(px4.outbox())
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
        ready = [edge.selector, self.radio]
        if timeout_s > 0:  # one wait for the vehicle ports and the radio ports
            ready = select.select(ready, [], [], timeout_s)[0]
        if self.radio in ready:
            self.bridge.poll()
        if self.external:
            self._external_links()
        arrived = edge.poll(0.0) if edge.selector in ready else []
        if not arrived:
            return
        for i, peer, msg in arrived:
            if self.vehicle_external[i]:  # its simulated stand-in is not served
                edge.counters[i]["dropped: vehicle is external"] += 1
                continue
            if not sim.world.alive[i]:  # a failed MAP neither sends nor receives
                continue
            try:
                replies = px4.handle(i, msg, peer, t_s, sim.world.q)
            except (ValueError, TypeError, OverflowError, AttributeError) as exc:
                edge.counters[i][f"dropped: {msg.get_type()} not handled"] += 1
                log.debug("vehicle %d: %s not handled: %s", i, msg.get_type(), exc)
                continue
            self._send_replies(replies)
        # only messages move a vehicle to or from its controller (a lost stream goes to hold:
        # blocked either way)
        sim.endpoint.blocked[:] = px4.blocked() & ~self.vehicle_external

    def _send_replies(self, replies: list) -> None:
        """Each reply on the link it answers, numbered in that link kind's sequence."""
        px4, edge = self.px4, self.edge
        for reply in replies:
            i, kind = reply.vehicle, getattr(reply.link, "kind", "peer")
            frame = edge.pack(i, reply.msg, int(px4.seq[kind][i]))
            px4.seq[kind][i] += 1
            edge.send_frames(i, [reply.link], [frame])

    def _external_links(self) -> None:
        """Read the outside vehicles; a lost HEARTBEAT fails its MAP, its return revives it."""
        now = time.monotonic()
        world = self.sim.world
        for i, ext in self.external.items():
            if ext.poll(now) == "lost" and world.alive[i]:
                self.sim.set_alive([i], False, {"reason": "heartbeat lost", "vehicle": ext.url})
                self.link_down.add(i)
            elif i in self.link_down and ext.ready():  # first heard, or back
                world.q[i] = ext.pos_m
                self.link_down.discard(i)
                self.sim.set_alive([i], True, {"reason": "heartbeat", "vehicle": ext.url})
            ext.tick(now)

    def _forward_setpoints(self, t_s: float) -> None:
        """The built-in controllers' newest setpoints on to the outside vehicles they fly."""
        sp = self.sim.endpoint.setpoints
        now = time.monotonic()
        for i, ext in self.external.items():
            fresh = sp.t_target_s[i] > self.forwarded_s[i] and sp.use_pos[i].all()
            if ext.commanded and self.sim.world.alive[i] and fresh:
                t_ms = round(sp.t_target_s[i] * 1e3)
                if ext.send_setpoint(sp.pos[i], sp.vel[i], sp.acc[i], t_ms, now):
                    self.forwarded_s[i] = sp.t_target_s[i]

    # ------------------------------------------------------------------ the loop

    def run(
        self,
        on_sample: SampleHook | None,
        progress: ProgressHook | None,
        keep: SampleSink | None = None,
    ) -> RunResult:
        """Run paced to the wall clock until the scenario's end (or an interruption); the
        samples go to `keep` (None: every one, as compact columns)."""
        sim = self.sim
        samples = SampleColumns() if keep is None else keep
        sampler = sim.start(on_sample, progress, samples)
        slice_us = max(1, round(self.params.ts * US))  # the simulation advances in steps of ts
        self.px4.time_base = TimeBase(time.time(), self.env.speed, lambda: self.env.now / US)
        try:
            self.env.run_paced(sampler, slice_us, self._inbound, self._next_stop)
        finally:
            self.close()
        return RunResult(samples, sim.world, self.env.elapsed_s(), self.params.n_steps,
                         self.stats_so_far(), sim.events)  # fmt: skip

    @property
    def max_lag_s(self) -> float:
        """Most simulated seconds behind speed × wall time, over the run so far."""
        return self.env.max_lag_s

    def _next_stop(self, next_us: int) -> int:
        """Where the loop next stops the clock: the slice's end, or, while radio ports are
        in use, the next event before it (a delivery leaves its port at its own instant)."""
        due = self.sim.next_radio_us() if self.radio.in_use else None
        return next_us if due is None or due >= next_us else due + 1

    def stats_so_far(self) -> dict:
        """The co-simulation's counters plus the edge's and the PX4 layer's, up to now."""
        return {
            **self.sim.stats_so_far(),
            "udp": self.udp_counters(),
            "px4": dict(self.px4.counters),
            "modes": self.modes(),
            "radio_ports": self.bridge.stats(),
            "external_vehicles": {str(i): e.stats() for i, e in self.external.items()},
        }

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


class ExternalDynamics:
    """The served dynamics but for the outside vehicles, whose state is what they report
    (`ExternalVehicle.pos_m`, `vel_mps`: the swarm frame)."""

    def __init__(self, inner, external_mask: np.ndarray, links: dict[int, ExternalVehicle]):
        self.inner, self.mask, self.links = inner, external_mask, links

    def step(self, q, p, sp, idx: np.ndarray, t_s: float, dt_s: float) -> None:
        idx = np.asarray(idx)
        outside = self.mask[idx]
        self.inner.step(q, p, sp, idx[~outside] if outside.any() else idx, t_s, dt_s)
        for i in idx[outside].tolist():
            link = self.links[i]
            if link.pos_m is not None:
                q[i], p[i] = link.pos_m, link.vel_mps
