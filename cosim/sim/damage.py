"""Where a co-simulation damages frames on purpose (`fuzz_fraction`): one fuzzer in front
of each receiver, each on its own random stream, so every other stream draws what it
drew without fuzzing."""

from __future__ import annotations

import numpy as np

from cosim.core.params import Params
from cosim.core.rng import stream
from cosim.vehicles.transport import Fuzzer

#: the receivers frames are damaged on the way into (`fuzz_fraction`), as stats name them
RECEIVERS = ("vehicle", "controller", "ground", "radio")


def fuzz_stream(seed: int, receiver: str) -> np.random.Generator:
    """The generator of the fuzzer in front of `receiver` (one of RECEIVERS)."""
    return stream(seed, "fuzz", RECEIVERS.index(receiver))


def make_fuzzers(params: Params, seed: int) -> dict[str, Fuzzer]:
    """One fuzzer per receiver, or none when `fuzz_fraction` is 0 (nothing is drawn)."""
    if params.fuzz_fraction <= 0:
        return {}
    return {r: Fuzzer(params.fuzz_fraction, fuzz_stream(seed, r)) for r in RECEIVERS}
