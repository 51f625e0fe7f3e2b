"""A run's memory and time, estimated before anything is allocated, and the refusal of a
run that cannot fit (one line, unless forced)."""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

from cosim.core import jit
from cosim.core.errors import ScenarioError
from cosim.core.params import Params
from cosim.observe.views import MSD_DISPLAY_MAX

log = logging.getLogger(__name__)

# Bytes per item, read off the arrays the code allocates (see `estimate_resources`).
BASE_BYTES = 200e6  # interpreter, numpy, scipy, numba's loops, simpy, pymavlink (194 MB)
RERUN_BYTES = 90e6  # rerun-sdk and an open recording stream (measured +83 MB)
COMPILE_BYTES = 170e6  # numba compiling every loop when its cache is stale (355 MB peak)
FIGURE_BYTES = 40e6  # matplotlib and the two figures (measured +26 MB import)
MSD_BYTES = 24 + 56 + 56 + 32  # world y, group; two trackers' state; a walk step's temporaries
MSD_LLOYD_BYTES = 24  # per MSD and centre: Lloyd's candidate matrix and its (point, site) pairs
PAIR_SLOT_BYTES = 100  # per MAP and neighbour candidate: Verlet matrix, pair lists, adjacency
#: per MAP and MAP it hears (cosim): knowledge slots (56 B, rows doubled), link counters
#: (40 B and their merge), a round's links and deliveries, the RXCOUNT key log
LINK_BYTES = 2 * 56 + 2 * 40 + 60 + 16
MAP_BYTES = 2000  # per MAP (cosim): its generator, dynamics, endpoint, frames of one tick
SAMPLE_BYTES = 1000  # per kept metrics sample: a Sample object and its boxed numbers
#: the samples a run keeps for its summary (`SummarySamples`): two windows of window_s
SUMMARY_WINDOWS = 2
SAMPLE_FIGURE_BYTES = 600  # per sample, when the figures read metrics.csv back
RRD_MSD_BYTES = 9 + 50  # per MSD and buffered frame: float32 xy + class, and the send copies
RRD_FLUSH_WALL_S = 5.0  # the CLI's recorder sends every simulated second or 5 s of wall time
DELIVERY_BYTES, DELIVERY_CAP_BYTES = 24 * 11, 64e6  # the rrd's delivery window, per link
SNAPSHOT_MSD_BYTES = 6 * 9 * 2 + 40  # figures: six kept snapshots, stacked, and the scatter
# Seconds (measured on this 2-core VM, within ~3×): the time estimate
SETUP_MSD_S, SETUP_MAP_S = 1.2e-6, 6e-5  # k-means of the MSDs; a generator per vehicle (cosim)
STEP_S = {"kernel": 1e-4, "cosim": 1.5e-4}  # one step, apart from what follows
STEP_MSD_S = {"kernel": 5e-8, "cosim": 6e-8}  # the kernel re-matches, re-clusters every step
STEP_LINK_S = {"kernel": 3e-8, "cosim": 3e-8}  # per MAP pair in reach: the law, the radio
RRD_MSD_S, FIGURE_MSD_S, FIGURES_S = 2e-6, 4e-5, 2.0  # per MSD recorded per sample, drawn; figures
RRD_SERVED_S = 4e-8  # per MSD and recorded sample: the served rule over all of them
LONG_RUN_S = 60.0  # a run estimated longer than this is announced with its estimate
MAP_SKIN_M = 6.0  # the MAP pair tracker's Verlet skin (PairTracker)
PAPER_MSD_SPREAD_M2 = 669.0  # Σ √(var_x · var_y) of the paper's three MSD groups
CGROUP = Path("/sys/fs/cgroup")  # v2 files at its root, v1 under memory/
MEMINFO = Path("/proc/meminfo")


@dataclass(frozen=True)
class Estimate:
    """What a run is expected to need: peak memory by part [bytes] and computation [s]."""

    parts: dict[str, float]  # part name → bytes
    drivers: dict[str, tuple[str, ...]]  # part name → the keys that size it
    work_s: float
    steps: int

    @property
    def memory_bytes(self) -> float:
        return float(sum(self.parts.values()))

    def driving_keys(self) -> list[str]:
        """Keys of the parts that make up at least a fifth of the memory."""
        keys: list[str] = []
        for part, size in sorted(self.parts.items(), key=lambda kv: -kv[1]):
            if size >= 0.2 * self.memory_bytes:
                keys += [k for k in self.drivers.get(part, ()) if k not in keys]
        return keys


def _disk_count(params: Params, radius_m: float) -> float:
    """Most MAPs within radius_m of a point: the start box's density or the converged
    swarm's packing (measured: 9, 35, 81, 114 MSD candidates at L = 20, 80, 320, 800)."""
    lo, hi = params.init_pos_box_m
    disk = math.pi * radius_m * radius_m
    start = params.L * min(1.0, disk / max((hi - lo) ** 2, 1e-300))
    # the converged swarm packs like the paper's (L MAPs over its MSD spread) scaled
    # to this world's MSD spread: a world grown with the swarm keeps its density
    spread = sum(math.sqrt(vx * vy) for vx, vy in params.msd_vars_m2)
    crowd = params.L * PAPER_MSD_SPREAD_M2 / max(spread, 1e-300)
    packed = 4.5 * math.sqrt(crowd) * max(1.0, (radius_m / 36.0) ** 2)
    return float(min(params.L, max(2.0, start, packed)))


def estimate_resources(
    params: Params, mode: str, *, recording: bool = False, figures: bool = False
) -> Estimate:
    """Peak memory and computation time of a run, before anything is allocated.

    memory ≈ 200 MB (+ 90 MB rerun, + 40 MB figures, + 170 MB if numba must compile)
           + M · (168 + 24·k)                             MSDs: state, trackers, Lloyd
           + L · W_map · 100                               MAP pair structures
           + cosim: 268 · L · W_radio + 2000 · L           knowledge, links, per-vehicle state
           + rrd: F · min(M, 20 000) · 59 + min(264 · L · W_radio, 64 MB)   frames, delivery
           + figures: 148 · M + 600 · samples              snapshots, scatter, CSV read
           + 1000 · min(samples, 2 · window_s / sample_period_s + 2)   the summary's windows
    W_map is the most MAPs within r + 2 m of a point (`_disk_count`), W_radio within the
    radio's reach r (every MAP with the ideal radio), F
    the frames the recorder buffers (a simulated second's, fewer when samples are slow,
    as `cosim run --rrd` sets it up). Against the peak RSS of real runs
    (benchmarks/bench_memory.py: M up to 1e6, L up to 6000, kernel, cosim, rrd,
    figures) the estimate came out 0.93–1.24×. Work: setup + steps × cost per step
    (+ recording and figures), within ~3× of the measured wall time.
    """
    M, L, k = params.M, params.L, params.k
    w_map = _disk_count(params, params.r + MAP_SKIN_M)
    cosim = mode != "kernel"
    samples = params.duration_s / params.sample_period_s + 1
    kept = min(samples, SUMMARY_WINDOWS * params.window_s / params.sample_period_s + 2)
    steps = params.n_steps
    kind = "kernel" if mode == "kernel" else "cosim"
    w_radio = float(L) if params.radio_model == "ideal" else _disk_count(params, params.r)
    step_s = STEP_S[kind] + STEP_MSD_S[kind] * M + STEP_LINK_S[kind] * L * w_map
    shown = min(M, MSD_DISPLAY_MAX)  # the MSDs a recording draws
    record_s = (RRD_MSD_S * shown + RRD_SERVED_S * M) if recording else 0.0  # per sample
    sample_s = step_s * params.sample_every + record_s  # wall time between two samples
    work_s = SETUP_MSD_S * M + (SETUP_MAP_S * L if cosim else 0.0) + steps * step_s
    work_s += samples * record_s
    compiling = not jit.cache_ready() or jit.cache_stale()  # warm_up will compile
    parts = {
        "runtime": BASE_BYTES + (RERUN_BYTES if recording else 0.0) + compiling * COMPILE_BYTES,
        "MSDs": M * (MSD_BYTES + MSD_LLOYD_BYTES * k),
        "MAP pairs": L * w_map * PAIR_SLOT_BYTES,
        "MAP tables": (LINK_BYTES * L * w_radio + MAP_BYTES * L) if cosim else 0.0,
        "samples": SAMPLE_BYTES * kept,  # streamed: bounded whatever the duration
    }
    lloyd = MSD_LLOYD_BYTES * k > 0.5 * parts["MSDs"] / max(M, 1)  # many centres
    drivers = {"MSDs": ("M", "k") if lloyd else ("M",), "MAP pairs": ("L", "r")}
    drivers["MAP tables"] = ("L", "r")
    drivers["samples"] = ("window_s", "sample_period_s")
    if recording:
        per_second = max(1.0, round(1.0 / params.sample_period_s))
        frames = min(per_second, max(1.0, RRD_FLUSH_WALL_S / max(sample_s, 1e-9)))
        window = DELIVERY_BYTES * L * w_radio if cosim else 0.0
        parts["recording"] = RRD_MSD_BYTES * shown * frames + min(window, DELIVERY_CAP_BYTES)
        drivers["recording"] = ("M", "L")
    if figures:
        parts["figures"] = FIGURE_BYTES + SNAPSHOT_MSD_BYTES * M + SAMPLE_FIGURE_BYTES * samples
        msd_share = SAMPLE_FIGURE_BYTES * samples <= SNAPSHOT_MSD_BYTES * M
        drivers["figures"] = ("M",) if msd_share else ("duration_s", "sample_period_s")
        work_s += FIGURES_S + FIGURE_MSD_S * M
    return Estimate(parts, drivers, work_s, steps)


def available_memory() -> tuple[float | None, str]:
    """(bytes a new run may use, where that figure comes from), None when unknown.

    /proc/meminfo's MemAvailable, lowered to a cgroup's remaining limit (containers);
    elsewhere the free physical pages (sysconf), else the total physical memory.
    """
    found: list[tuple[float, str]] = []
    try:
        for line in MEMINFO.read_text(encoding="ascii").splitlines():
            if line.startswith("MemAvailable:"):
                found.append((float(line.split()[1]) * 1024, "MemAvailable"))
    except (OSError, ValueError, IndexError):
        pass
    cgroup = _cgroup_room()
    if cgroup is not None:
        found.append((cgroup, "cgroup memory limit"))
    for name, source in (("SC_AVPHYS_PAGES", "free physical memory"),
                         ("SC_PHYS_PAGES", "physical memory")):  # fmt: skip
        if found:
            break
        try:
            found.append((float(os.sysconf(name) * os.sysconf("SC_PAGE_SIZE")), source))
        except (ValueError, OSError, AttributeError):
            continue
    return min(found) if found else (None, "unknown")


def _cgroup_room() -> float | None:
    """Bytes left under this process's cgroup memory limit (v2 or v1), None without one."""
    for limit_file, usage_file in (
        ("memory.max", "memory.current"),
        ("memory/memory.limit_in_bytes", "memory/memory.usage_in_bytes"),
    ):
        try:
            limit = (CGROUP / limit_file).read_text(encoding="ascii").strip()
            usage = float((CGROUP / usage_file).read_text(encoding="ascii").strip())
        except (OSError, ValueError):
            continue
        if limit != "max" and float(limit) < 2**60:
            return max(0.0, float(limit) - usage)
    return None


def human_bytes(n: float) -> str:
    """1.5 GB, 420 MB, … (decimal units; past exabytes in powers of ten)."""
    if n >= 1e21:
        return f"{number(n)} B"
    for unit, size in (("EB", 1e18), ("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6),
                       ("kB", 1e3)):  # fmt: skip
        if abs(n) >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def number(v: float) -> str:
    """A key's value in a message: 2000, 24.5, 1e12, 1.5e8."""
    if float(v).is_integer() and abs(v) < 1e6:
        return str(int(v))
    mantissa, _, exponent = f"{v:.3g}".partition("e")
    return f"{mantissa}e{int(exponent)}" if exponent else mantissa


def human_seconds(s: float) -> str:
    """45 s, 12 min, 3.2 h, 4.1 days, 6e3 years."""
    for unit, size in (("years", 3.156e7), ("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if s >= size:
            return f"{number(float(f'{s / size:.2g}'))} {unit}"
    return f"{s:.0f} s"


def _key_values(params: Params, keys: list[str]) -> str:
    return ", ".join(f"{k}={number(getattr(params, k))}" for k in keys)


def check_resources(
    params: Params,
    mode: str,
    *,
    recording: bool = False,
    figures: bool = False,
    force: bool = False,
    paced: bool = False,
) -> Estimate:
    """Refuse (ScenarioError, one line) a run whose memory estimate exceeds the memory
    available, unless forced; announce a long one with its time estimate (not `paced`
    runs such as `cosim serve`, which follow the wall clock). Returns the estimate."""
    est = estimate_resources(params, mode, recording=recording, figures=figures)
    have, source = available_memory()
    need = est.memory_bytes
    if have is not None and need > have:
        keys = est.driving_keys() or ["M", "L"]
        text = (f"{_key_values(params, keys)}: the run needs about {human_bytes(need)} of "
                f"memory ({_largest_parts(est)}), more than the {human_bytes(have)} "
                f"available ({source}); lower {' or '.join(keys)}, or pass --force to run "
                "anyway")  # fmt: skip
        _refuse_unless_forced(text, force)
    if not paced and est.work_s > LONG_RUN_S:
        keys = ["duration_s", "M", "L"]
        log.warning(
            "this run needs about %s of computation (estimated for %s: %d steps)",
            human_seconds(est.work_s), _key_values(params, keys), est.steps,
        )  # fmt: skip
    return est


def _largest_parts(est: Estimate) -> str:
    """The estimate's three largest memory parts, as a refusal names them."""
    big = sorted(((v, p) for p, v in est.parts.items() if v > 0), reverse=True)[:3]
    return ", ".join(f"{p} {human_bytes(v)}" for v, p in big)


def _refuse_unless_forced(text: str, force: bool) -> None:
    """Refuse (ScenarioError, `text`) unless forced; forced, warn with its first half."""
    if not force:
        raise ScenarioError(text)
    log.warning("--force: %s", text.split("; lower")[0])


def check_sweep_resources(
    runs: list[tuple[Params, str, int]], workers: int, *, force: bool = False,
    what: str = "sweep", threads: int | None = None,
) -> list[Estimate]:  # fmt: skip
    """`check_resources` for a sweep. `runs`: (parameters, mode, how many runs: seeds)
    of each distinct run. Each is estimated as a sweep's worker runs it (no recording,
    no figures); the largest per run × the runs at once (min(workers, runs)) is the
    memory, refused the same way (ScenarioError, one line, naming --workers too) unless
    forced; the runs' computation summed over the workers is announced when it exceeds
    LONG_RUN_S. `threads` per run × the workers above the CPUs is refused the same way
    (`threads_per_run`). Returns the estimates, one per entry of `runs`."""
    from cosim.app.run_threads import threads_per_run

    threads_per_run(workers, threads, force=force)
    ests = [estimate_resources(p, m) for p, m, _ in runs]
    total = sum(n for _, _, n in runs)
    if not total:
        return ests
    at_once = max(1, min(workers, total))
    big = max(range(len(runs)), key=lambda i: ests[i].memory_bytes)
    params, est = runs[big][0], ests[big]
    have, source = available_memory()
    need = est.memory_bytes * at_once
    if have is not None and need > have:
        keys = est.driving_keys() or ["M", "L"]
        text = (f"{_key_values(params, keys)}: the {what} needs about {human_bytes(need)} of "
                f"memory ({at_once} workers × {human_bytes(est.memory_bytes)} per run: "
                f"{_largest_parts(est)}), more than the {human_bytes(have)} available "
                f"({source}); lower {' or '.join([*keys, '--workers'])}, or pass --force to "
                "run anyway")  # fmt: skip
        _refuse_unless_forced(text, force)
    work_s = sum(e.work_s * n for e, (_, _, n) in zip(ests, runs, strict=True)) / at_once
    if work_s > LONG_RUN_S:
        slow = max(range(len(runs)), key=lambda i: ests[i].work_s)
        log.warning(
            "this %s needs about %s of computation (%d runs on %d workers; the longest "
            "estimated for %s: %d steps)", what, human_seconds(work_s), total, at_once,
            _key_values(runs[slow][0], ["duration_s", "M", "L"]), ests[slow].steps,
        )  # fmt: skip
    return ests
