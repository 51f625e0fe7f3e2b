"""The one way code is compiled here: numba, cached on disk, no fast-math.

Every compiled loop in the package is declared with `@jit`. Compiled machine code is
cached beside the source (`__pycache__/*.nbi|*.nbc`); `scripts/setup.sh` fills that
cache once (`python -m cosim.app.warmup`), so runs only load it.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numba as nb
import numpy as np

_DECLARED: list[Callable] = []  # every dispatcher made by `jit`, in import order


def jit(fn: Callable, parallel: bool = False) -> Callable:
    """`numba.njit(cache=True, nogil=True)`, remembered so `cache_ready` can check it;
    `parallel`: with numba's `prange` across threads (`cosim.core.threads.parallel_jit`)."""
    dispatcher = nb.njit(cache=True, nogil=True, parallel=parallel)(fn)
    _DECLARED.append(dispatcher)
    return dispatcher


def _dtype_of(value: object) -> type:
    if isinstance(value, bool | np.bool_):
        return np.bool_
    return np.int64 if isinstance(value, int | np.integer) else np.float64


def record(values: NamedTuple) -> np.ndarray:
    """A NamedTuple as a read-only one-row structured array with the same field names.

    Compiled entry points take named constants this way and read `rec[0].name`: numba
    types an array argument in ~0.3 µs, a NamedTuple in ~1.2 µs (measured here), and
    some of these calls run every 10 ms tick.
    """
    kinds = [_dtype_of(v) for v in values]
    dtype = np.dtype(list(zip(values._fields, kinds, strict=True)))
    rec = np.array([tuple(values)], dtype=dtype)
    rec.setflags(write=False)
    return rec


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


_ROOT = Path(__file__).resolve().parents[2]
PACKAGE_DIRS = tuple(_ROOT / name for name in ("cosim", "vehicles", "radio"))
STAMP = PACKAGE_DIRS[0] / "__pycache__" / "numba-sources.stamp"


def sources_stamp() -> str:
    """A digest of the path, size and mtime of every source file that compiles code
    (`@jit` in it): what numba's cached machine code depends on."""
    digest = hashlib.sha256()
    for pkg in PACKAGE_DIRS:
        for path in sorted(pkg.rglob("*.py")):
            if "@jit" not in path.read_text(encoding="utf-8"):
                continue
            st = path.stat()
            line = f"{path.relative_to(pkg.parent)}:{st.st_size}:{st.st_mtime_ns}\n"
            digest.update(line.encode())
    return digest.hexdigest()


def cache_stale() -> bool:
    """Whether any source changed since the cache was last stamped (or it never was)."""
    try:
        return STAMP.read_text(encoding="utf-8").strip() != sources_stamp()
    except OSError:
        return True


def clear_cache() -> int:
    """Delete numba's cached machine code of every compiled package; files removed."""
    removed = 0
    for pkg in PACKAGE_DIRS:
        for f in [*pkg.rglob("*.nbi"), *pkg.rglob("*.nbc")]:
            f.unlink(missing_ok=True)
            removed += 1
    return removed


def stamp_cache() -> None:
    """Record the sources the cache now matches."""
    STAMP.parent.mkdir(exist_ok=True)
    STAMP.write_text(sources_stamp() + "\n", encoding="utf-8")
