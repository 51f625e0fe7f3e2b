"""Compile every hot loop once (setup), or load it from numba's cache (each run).

    python -m cosim.app.warmup      # what scripts/setup.sh runs after installing

A tiny kernel run and a tiny co-simulation pass every compiled loop with the argument
types a real run uses, plus one call of each public law function; numba then either
compiles and caches the machine code (first time, about a minute on a 2-core machine) or
loads it (about 0.4 s). `cosim run` calls `warm_up` before it starts the clock, so a
run's real-time factor counts simulation only and `summary.json` reports `load_s`.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from functools import cache

import numpy as np

from cosim.core import jit, threads
from cosim.core.params import FailureEvent, JammingEvent, Params
from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.messages import LOCAL_POSITION
from cosim.mavlink.tlog import scan_tlog, tlog_records
from cosim.sim.engine import CoSimulation
from cosim.sim.kernel import Kernel
from cosim.swarm import law

log = logging.getLogger(__name__)

#: a world small enough to run in milliseconds, touching every compiled path
TINY = Params(
    M=60,
    L=8,
    duration_s=0.3,
    init_pos_box_m=(-20.0, 20.0),
    msd_means_m=((0.0, 0.0),),
    msd_vars_m2=((50.0, 50.0),),
    group_goals_m=((5.0, 5.0),),
    failures=(FailureEvent(t_s=0.2, fraction=0.25),),
    jamming=(JammingEvent(t_start_s=0.1, t_end_s=0.2),),
    gust_std_mps2=0.1,
    bit_error_rate=1e-4,
)


def _public_law() -> None:
    """One call of each array function users call on their own arrays."""
    x = np.linspace(0.0, 30.0, 4)
    law.sigma_norm(x, TINY.eps)
    law.bump(x / 30.0, TINY.gamma)
    law.phi(x, TINY.a, TINY.b)
    law.pair_force(x, TINY)
    law.load_term(x, TINY)
    law.pair_strength(x, TINY)
    q = np.c_[x, x]
    law.link_strength(q, TINY)
    law.control_input(q, q, x, q[:2], TINY)


def _codec() -> None:
    """A parse of frames of differing lengths (tlog replay, mixed beacons)."""
    pos = LOCAL_POSITION
    pos.parse(FrameBatch.concat([pos.pack({"x": 1.0}, sysid=1), pos.pack({"vz": 1.0}, sysid=2)]))


def _tlog() -> None:
    """A scan of a tlog with a damaged record (`cosim replay`, `read_tlog`)."""
    frames = LOCAL_POSITION.pack({"x": np.arange(3.0)}, sysid=1)
    data = bytearray(tlog_records(0, frames) + tlog_records(1000, frames))
    data[len(data) // 2] ^= 0xFF
    scan_tlog(bytes(data))


def _views() -> None:
    """The recording's per-sample loops (`--rrd`): capped served MSDs, delivery ratios."""
    from cosim.observe.delivery import window_ratio
    from cosim.observe.views import cap_served

    xy = np.zeros((3, 2))
    cap_served(np.ones(3, dtype=bool), np.zeros(3, np.int64), xy, xy[:1], np.ones(1, bool), 1)
    keys = np.array([1, 2], dtype=np.int64)
    pair = np.array([0], dtype=np.int64)
    window_ratio(keys, keys, keys, keys, keys, keys, pair, pair + 1, 2)


@cache
def _exercise(parallel: bool = True) -> None:
    _runs()
    if parallel:  # the parallel copies, on one thread (a busy machine's threads wait)
        with threads.threads_set(1), threads.every_call_parallel():
            _runs()
    _public_law()
    _codec()
    _tlog()
    _views()


def _runs() -> None:
    """Tiny runs of each kind: kernel, co-simulation, consensus, both radio models."""
    Kernel(TINY.model_copy(update={"jamming": ()}), 0).run()  # the kernel has no radio
    CoSimulation(TINY, 0, taps=[lambda *_: None]).run()
    CoSimulation(TINY.model_copy(update={"radio_model": "gilbert-elliott"}), 0).run()
    consensus = TINY.model_copy(update={"jamming": (), "centers": "consensus"})
    Kernel(consensus, 0).run()  # per-MAP centres in the kernel's law
    CoSimulation(consensus, 0).run()  # the consensus fields of the beacons


def warm_up(announce: bool = True) -> float:
    """Compile or load every compiled loop (once per process); the seconds it took.

    If any source changed since the cache was built, the cache is dropped first (a
    compiled caller in one file would keep a stale callee from another). Says so (a
    warning) when it has to compile, unless `announce` is False.
    """
    t0 = time.perf_counter()
    if not _exercise.cache_info().currsize:  # once per process
        if jit.cache_stale():
            dropped = jit.clear_cache()
            if dropped and announce:
                log.warning("sources changed since numba's cache was built: recompiling")
        if announce and not jit.cache_ready():
            log.warning(
                "compiling the simulator's hot loops once (about a minute here; "
                "scripts/setup.sh does this at install); later runs load them from numba's cache"
            )
    # cached: the parallel copies load when first called (only past their thresholds,
    # never in a paper-sized run); compiling: every copy now, so runs find them cached
    _exercise(parallel=not jit.cache_ready())
    jit.stamp_cache()
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    """`python -m cosim.app.warmup`: fill numba's cache, say what it did."""
    ap = argparse.ArgumentParser(
        prog="python -m cosim.app.warmup", description=__doc__.splitlines()[0]
    )
    ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="cosim: %(message)s")
    log.setLevel(logging.INFO)
    ready = jit.cache_ready() and not jit.cache_stale()
    if not ready:
        log.info("compiling the simulator's hot loops into numba's cache (once; about a minute)")
    seconds = warm_up(announce=False)
    missing = [fn.py_func.__qualname__ for fn in jit.declared() if not jit.cache_files(fn)]
    verb = "all cached already, loaded" if ready else "compiled into numba's cache"
    log.info("%d compiled loops: %s in %.1f s", len(jit.declared()), verb, seconds)
    if missing:
        names = ", ".join(missing)
        sys.stderr.write(f"cosim: warning: not cached (compiled at first use): {names}\n")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
