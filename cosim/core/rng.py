"""One seed per run, split into independent per-component generators (determinism)."""

from __future__ import annotations

import numpy as np

#: Fixed stream index per component: adding a component or a MAP never shifts another's draws.
COMPONENTS: tuple[str, ...] = (
    "msds",
    "map_init",
    "mobility",
    "failures",
    "clustering",
    "radio",
    "vehicles",
    "ground",
    "fuzz",
    "consensus",
)


def stream(seed: int, name: str, *index: int) -> np.random.Generator:
    """Generator of component `name` (optionally of its `index`-th member, e.g. one vehicle)."""
    key = (COMPONENTS.index(name), *index)
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def streams(seed: int) -> dict[str, np.random.Generator]:
    """Every component's generator for one run."""
    return {name: stream(seed, name) for name in COMPONENTS}
