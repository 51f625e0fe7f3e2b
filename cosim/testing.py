"""pytest plugin: the `cosim_swarm` fixture, a served swarm for a team's MAVLink tests.

Installing the package registers it (the `cosim` entry point of `pytest11`), so a test is

    from pymavlink import mavutil

    def test_heartbeat(cosim_swarm):
        link = mavutil.mavlink_connection(cosim_swarm.url(0))   # MAP 0's vehicle
        link.mav.heartbeat_send(6, 8, 0, 0, 0)                   # speak first, as a GCS
        assert link.wait_heartbeat(timeout=5).autopilot == 12    # a PX4

The swarm is `cosim serve` in a background thread (`cosim.serve`): by default the
`paper` scenario with 4 MAPs, no GCS link, on free loopback ports, stopped after the
test. A marker chooses another: `@pytest.mark.cosim_swarm("single")` or
`@pytest.mark.cosim_swarm("paper", L=8, speed=2.0, seed=1)` — keywords that are serve
options (`cosim.serve`'s) go to it, the others are scenario keys.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator
from typing import Any

import pytest

#: what the fixture serves without a marker
DEFAULT_SCENARIO = "paper"
DEFAULT_KEYS: dict[str, Any] = {"L": 4, "M": 400}
#: the keywords of a marker that are `cosim.serve` options, not scenario keys
SERVE_OPTIONS = frozenset({
    "seed", "speed", "duration_s", "out", "tlog", "rrd", "force", "gcs", "bind",
    "signing_key", "companions", "vehicles", "vehicle_base_port", "api_base_port",
    "radio_base_port",
})  # fmt: skip
PORT_KINDS = ("vehicle_base_port", "api_base_port", "radio_base_port")
PORT_SCAN = range(20000, 60000, 97)  # candidate base ports, spread out


def pytest_configure(config: pytest.Config) -> None:
    """Declare the marker (pytest --markers lists it; --strict-markers accepts it)."""
    config.addinivalue_line(
        "markers",
        "cosim_swarm(scenario='paper', **keys): the swarm the cosim_swarm fixture serves "
        "(scenario keys, or cosim.serve options such as speed, seed, gcs)",
    )


def free_base_ports(n: int, kinds: int = len(PORT_KINDS), bind: str = "127.0.0.1") -> list[int]:
    """`kinds` base ports P such that P … P + n − 1 are all free UDP ports on `bind`, the
    ranges apart from each other (a scan from a per-process offset)."""
    start = (os.getpid() * 7919) % len(PORT_SCAN)
    found: list[int] = []
    for k in range(len(PORT_SCAN)):
        base = PORT_SCAN[(start + k) % len(PORT_SCAN)]
        taken = any(base < b + n and b < base + n for b in found)
        if base + n <= 65535 and not taken and _all_free(bind, base, n):
            found.append(base)
            if len(found) == kinds:
                return found
    raise RuntimeError(f"no {kinds} free ranges of {n} UDP ports on {bind}")


def _all_free(bind: str, base: int, n: int) -> bool:
    socks = []
    try:
        for port in range(base, base + n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind((bind, port))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


def swarm_arguments(marker: pytest.Mark | None) -> tuple[str, dict[str, Any], dict[str, Any]]:
    """(scenario name, scenario keys, serve options) for a test's marker (or the defaults)."""
    name = DEFAULT_SCENARIO
    keys = dict(DEFAULT_KEYS)
    if marker is not None:
        kwargs = dict(marker.kwargs)
        chosen = marker.args[0] if marker.args else kwargs.pop("scenario", None)
        if chosen is not None:
            name, keys = chosen, {}  # another scenario: its own keys unless the marker sets some
        keys.update(kwargs)
    options = {k: keys.pop(k) for k in list(keys) if k in SERVE_OPTIONS}
    options.setdefault("gcs", None)
    return name, keys, options


@pytest.fixture
def cosim_swarm(request: pytest.FixtureRequest) -> Iterator[Any]:
    """A served swarm (`cosim.Swarm`: endpoint table, `url(i)`, `push_url(i)`), stopped
    after the test; its summary is in `.summary` afterwards."""
    import cosim

    name, keys, options = swarm_arguments(request.node.get_closest_marker("cosim_swarm"))
    scenario = cosim.scenario(name, **keys)
    missing = [k for k in PORT_KINDS if k not in options]
    for kind, port in zip(missing, free_base_ports(scenario.params.L, len(missing)),
                          strict=True):  # fmt: skip
        options[kind] = port
    with cosim.serve(scenario, **options) as swarm:
        yield swarm
