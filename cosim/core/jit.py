"""The one way code is compiled here: numba, cached on disk, no fast-math.

Every compiled loop in the package is declared with `@jit`. Compiled machine code is
cached beside the source (`__pycache__/*.nbi|*.nbc`); `scripts/setup.sh` fills that
cache once (`python -m cosim.app.warmup`), so runs only load it.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numba as nb

_DECLARED: list[Callable] = []  # every dispatcher made by `jit`, in import order


def jit(fn: Callable) -> Callable:
    """`numba.njit(cache=True, nogil=True)`, remembered so `cache_ready` can check it."""
    dispatcher = nb.njit(cache=True, nogil=True)(fn)
    _DECLARED.append(dispatcher)
    return dispatcher


def cache_files(fn: Callable) -> list[Path]:
    """numba's on-disk cache index files of one compiled function (empty before compiling)."""
    source = Path(sys.modules[fn.py_func.__module__].__file__)
    pattern = f"{source.stem}.{fn.py_func.__name__}-*.nbi"
    return sorted((source.parent / "__pycache__").glob(pattern))


def declared() -> tuple[Callable, ...]:
    """Every compiled function of the modules imported so far."""
    return tuple(_DECLARED)


def cache_ready() -> bool:
    """Whether every compiled function imported so far has machine code cached on disk."""
    return all(cache_files(fn) for fn in _DECLARED)
