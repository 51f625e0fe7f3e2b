"""A live swarm from Python: `cosim.serve(...)` starts `cosim serve` in a background
thread and yields its endpoint table; leaving the `with` block stops it.

    with cosim.serve("paper", L=4, gcs=None) as swarm:
        link = mavutil.mavlink_connection(swarm.url(0))   # pymavlink to MAP 0's vehicle
        ...

The served run is the one `cosim serve` makes (the CLI calls `serve_options`,
`open_ended` and `serve_resources` from here too): the co-simulation on a paced clock,
every vehicle a PX4-like autopilot on its UDP ports, outputs only where asked.
"""

from __future__ import annotations

import json
import logging
import tempfile
import threading
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cosim.app.recording import rrd_period_s as checked_period_s
from cosim.app.resources import Estimate, check_resources
from cosim.core.errors import ScenarioError
from cosim.scenarios import Scenario, load

log = logging.getLogger(__name__)

SERVE_MAX_DURATION_S = 1.0e6  # "until stopped": the longest run the parameters allow
SERVE_MEMORY_HORIZON_S = 86400.0  # an open-ended serve's samples are counted for a day
READY_TIMEOUT_S = 120.0  # longest wait for the swarm's sockets (compiling may come first)


def open_ended(scenario: Scenario, duration_s: float | None) -> Scenario:
    """The scenario with the served run's duration: `duration_s`, or as long as the
    parameters allow (until stopped)."""
    duration = duration_s if duration_s is not None else min(
        SERVE_MAX_DURATION_S, 1e8 * scenario.params.ts)  # fmt: skip
    if not duration > 0:
        raise ScenarioError(f"--duration-s {duration_s}: must be > 0")
    return load(scenario.source, scenario.override_texts(), {"duration_s": float(duration)},
                caller=f"--duration-s {duration}")  # fmt: skip


def serve_resources(
    scenario: Scenario, open_end: bool, *, recording: bool, figures: bool, force: bool
) -> Estimate:
    """The memory check of a served run (paced: no time estimate); an open-ended one
    counts its first day (the figures read that much of metrics.csv back; the samples
    themselves are streamed, a bounded few kept)."""
    params = scenario.params
    if open_end:
        horizon = min(params.duration_s, SERVE_MEMORY_HORIZON_S)
        params = params.model_copy(update={"duration_s": horizon})
    return check_resources(params, "serve", recording=recording, figures=figures, force=force,
                           paced=True)  # fmt: skip


def serve_options(
    n_maps: int,
    *,
    speed: float = 1.0,
    vehicle_base_port: int = 15540,
    api_base_port: int = 14540,
    radio_base_port: int = 16540,
    gcs: str | None = "127.0.0.1:14550",
    bind: str = "127.0.0.1",
    signing_key: bytes | None = None,
    companions: Sequence[str] = (),
    vehicles: Sequence[str] = (),
):
    """The edge's settings, checked (`ServeOptions`): every port range valid, the GCS link,
    `--companion` and `--vehicle` texts parsed."""
    from cosim.live.served import ServeOptions, parse_companions, parse_gcs, parse_vehicles

    last = n_maps - 1
    for flag, port in (("--vehicle-base-port", vehicle_base_port),
                       ("--api-base-port", api_base_port),
                       ("--radio-base-port", radio_base_port)):  # fmt: skip
        if not (port > 0 and port + last <= 65535):
            raise ScenarioError(f"{flag} {port}: ports {port}…{port + last} are not all valid")
    return ServeOptions(
        speed=speed, vehicle_base_port=vehicle_base_port, api_base_port=api_base_port,
        gcs=parse_gcs(gcs or "none"), bind=bind, signing_key=signing_key,
        radio_base_port=radio_base_port,
        external_companions=parse_companions(list(companions), n_maps),
        vehicles=parse_vehicles(list(vehicles), n_maps),
    )  # fmt: skip


@dataclass
class Swarm:
    """A swarm being served: its endpoint table (a row per vehicle: map, network, sysid,
    vehicle_port, push_port, radio_port, companion, vehicle), and after it stopped the
    summary that summary.json holds."""

    scenario: Scenario
    seed: int
    bind: str
    endpoints: list[dict[str, Any]]
    summary: dict[str, Any] | None = None
    out: Path | None = None
    _stop: Any = field(default=None, repr=False)

    def url(self, map_id: int) -> str:
        """A pymavlink connection string to MAP `map_id`'s vehicle port (it answers the
        client that speaks to it first, as PX4 SITL does)."""
        return f"udpout:{self.bind}:{self.endpoints[map_id]['vehicle_port']}"

    def push_url(self, map_id: int) -> str:
        """A pymavlink connection string listening on the vehicle's push port (where MAVSDK
        and PX4's offboard examples listen)."""
        return f"udpin:{self.bind}:{self.endpoints[map_id]['push_port']}"

    def stop(self) -> None:
        """Stop the served run (the `with` block does this on exit)."""
        if self._stop is not None:
            self._stop()


class _Server(threading.Thread):
    """Runs the served scenario; reports its endpoints, or the error that prevented them."""

    def __init__(self, scenario: Scenario, seed: int, options, out: Path, tlog: Path | None,
                 rrd: Path | None, resources: Estimate,
                 rrd_period_s: float | None = None) -> None:  # fmt: skip
        super().__init__(name="cosim-serve", daemon=True)
        self.args = (scenario, seed, options, out, tlog, rrd, resources)
        self.rrd_period_s = rrd_period_s
        self.ready = threading.Event()
        self.served = None
        self.error: BaseException | None = None

    def run(self) -> None:
        from cosim.app.recording import rerun_observer
        from cosim.app.runner import run_scenario
        from cosim.live.clock import Stopped
        from cosim.live.served import Served

        scenario, seed, options, out, tlog, rrd, resources = self.args
        # as `cosim serve --rrd [--rrd-period-s]`
        observers = rerun_observer(rrd, scenario, seed, "serve", period_s=self.rrd_period_s)

        def factory(params, seed_, taps):
            self.served = Served(params, seed_, taps, options)
            self.ready.set()
            return self.served

        try:
            run_scenario(scenario, seed, out, "serve", observers=observers, tlog=tlog,
                         figures=False, factory=factory, resources=resources,
                         rrd=rrd)  # fmt: skip
        except Stopped:
            pass
        except BaseException as exc:  # handed to the caller's thread
            self.error = exc
        finally:
            for o in observers:
                o.close()
            self.ready.set()


@contextmanager
def serve(
    scenario: str | Path | Scenario,
    *,
    seed: int | None = None,
    speed: float = 1.0,
    duration_s: float | None = None,
    out: str | Path | None = None,
    tlog: str | Path | None = None,
    rrd: str | Path | None = None,
    rrd_period_s: float | None = None,
    force: bool = False,
    threads: int | None = None,
    **edge: Any,
) -> Iterator[Swarm]:
    """Serve a scenario live in a background thread, as `cosim serve` does, and yield its
    `Swarm`; on leaving the block the run stops and `Swarm.summary` holds its summary.

    `edge`: the serve flags as keywords — `vehicle_base_port`, `api_base_port`,
    `radio_base_port`, `gcs` ("HOST:PORT" or None), `bind`, `signing_key` (bytes),
    `companions`, `vehicles` (the `--companion`/`--vehicle` texts). Files only where
    asked (`out`: summary.json, metrics.csv; `tlog`; `rrd`, one sample every
    `rrd_period_s` if given: `--rrd-period-s`). Ports that cannot be bound,
    bad values or a swarm too big for memory raise `ScenarioError` here. `threads`: as
    `cosim.set_threads` (None: the process's setting)."""
    from cosim.app.api import _as_scenario, _seed, _set_threads

    scn = _as_scenario(scenario)
    seed = _seed(seed, scn)
    _set_threads(threads)
    scn = open_ended(scn, duration_s)
    rrd_period_s = checked_period_s(rrd_period_s)
    options = serve_options(scn.params.L, speed=speed, **edge)
    paths = [None if p is None else Path(p) for p in (out, tlog, rrd)]
    resources = serve_resources(scn, duration_s is None, recording=paths[2] is not None,
                                figures=False, force=force)  # fmt: skip
    with ExitStack() as stack:
        out_dir = paths[0] or Path(stack.enter_context(tempfile.TemporaryDirectory(
            prefix="cosim-serve-")))  # fmt: skip
        server = _Server(scn, seed, options, out_dir, paths[1], paths[2], resources,
                         rrd_period_s)  # fmt: skip
        server.start()
        if not server.ready.wait(READY_TIMEOUT_S) or server.served is None:
            _join(server)
            raise server.error or ScenarioError("cosim.serve: the swarm did not start")
        swarm = Swarm(scn, seed, options.bind, server.served.endpoints(), out=paths[0],
                      _stop=server.served.env.stop)  # fmt: skip
        try:
            yield swarm
        finally:
            swarm.stop()
            _join(server)
            summary_path = out_dir / "summary.json"
            if summary_path.is_file():
                swarm.summary = json.loads(summary_path.read_text(encoding="utf-8"))
        if server.error is not None:
            raise server.error


def _join(server: _Server) -> None:
    """Wait for the server thread to close its outputs (it stops within a slice)."""
    server.join(timeout=30.0)
    if server.is_alive():
        log.warning("cosim.serve: the served run did not stop within 30 s")
