"""cosim: discrete-event co-simulation of MAVLink UAV access-point swarms over lossy radio.

The library, in a few lines (docs/api.md lists every name):

    import cosim
    run = cosim.run(cosim.scenario("paper", L=40), seed=3)
    run.metrics.plot(x="t_s", y="coverage")

Importing `cosim` is cheap: each public name is imported when first used. Floors, each
importing only those below it (README, "How it is built"): `core` → `mavlink`, `swarm`
→ `vehicles`, `radio`, `scenarios` → `sim` → `live` → `observe` → `app`. The modules
`cosim.params`, `cosim.flocking`, `cosim.matching`, `cosim.metrics`, `cosim.cli` and
`cosim.sweep` are thin re-exports kept for users.
"""

from typing import TYPE_CHECKING, Any

from cosim.core import tree as _tree

_tree.install()  # cosim.radio, cosim.vehicles, cosim.scenarios from a source tree

#: public name → the module that defines it (imported on first use)
_PUBLIC = {
    "scenario": "cosim.app.api",
    "set_threads": "cosim.app.api",
    "run": "cosim.app.api",
    "run_sweep": "cosim.app.api",
    "replay": "cosim.app.api",
    "Run": "cosim.app.api",
    "Sweep": "cosim.app.api",
    "Replay": "cosim.app.api",
    "serve": "cosim.app.serving",
    "Swarm": "cosim.app.serving",
    "Scenario": "cosim.scenarios",
    "ScenarioError": "cosim.core.errors",
}
__all__ = [
    "Replay",
    "Run",
    "Scenario",
    "ScenarioError",
    "Swarm",
    "Sweep",
    "replay",
    "run",
    "run_sweep",
    "scenario",
    "serve",
    "set_threads",
]  # fmt: skip

if TYPE_CHECKING:
    from cosim.app.api import Replay, Run, Sweep, replay, run, run_sweep, scenario, set_threads
    from cosim.app.serving import Swarm, serve
    from cosim.core.errors import ScenarioError
    from cosim.scenarios import Scenario


def __getattr__(name: str) -> Any:
    """A public name, imported from its module the first time it is asked for."""
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'cosim' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_PUBLIC})
