"""The ways of running a scenario, looked up by name: the bare kernel or the co-simulation.

Modes are small classes with one `run(on_sample, progress, keep)` method, so adding a mode
never threads a flag through the code.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:  # the engines are imported when a mode is built: the CLI starts fast
    from cosim.core.params import Params
    from cosim.core.types import ProgressHook, RunResult, SampleHook, SampleSink


class Mode(Protocol):
    """A way of running a scenario: the bare kernel or the co-simulation."""

    def run(
        self,
        on_sample: SampleHook | None,
        progress: ProgressHook | None,
        keep: SampleSink | None = None,
    ) -> RunResult:
        """Run; the samples go to `keep` (None: every one, as `SampleColumns`), which
        the result's `samples` is."""
        ...


#: what every entry point runs unless told otherwise (cosim run, sweeps, sweep files)
DEFAULT_MODE = "cosim"

#: (params, seed, frame taps) → a runnable mode; taps see every MAVLink frame batch.
ModeFactory = Callable[["Params", int, list], Mode]


def _kernel(params: Params, seed: int, taps: list) -> Mode:
    from cosim.sim.kernel import Kernel  # imported late: numba's loads only when run

    return Kernel(params, seed)  # no MAVLink frames: nothing for taps to see


def _cosim(params: Params, seed: int, taps: list) -> Mode:
    from cosim.sim.engine import CoSimulation  # imported late: simpy and MAVLink only here

    return CoSimulation(params, seed, taps)


MODES: dict[str, ModeFactory] = {"kernel": _kernel, "cosim": _cosim}
