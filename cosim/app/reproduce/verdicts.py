"""The verdict rules: pure functions from measured numbers to reproduced / partly / not.

Each claim of the paper is judged by one of these; their thresholds are named here and
REPRODUCTION.md states every rule beside its verdict.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

# Thresholds of the rules (stated in REPRODUCTION.md).
FULL_COVERAGE = 0.95
HIGH_PENETRATION = 0.8
RESTORED = 0.98  # coverage recovery ratio counted as "restored"
PENETRATION_OK = 0.94  # "~97 %": within 3 points of it, or above
CONNECTED_OK, CONNECTED_NOT = 0.8, 0.5  # fraction of seeds connected at the end
SPIKE_T, SPIKE_OK, SPIKE_PARTLY = 4.8, 1.0, 2.5  # the λ₂ peak time and its tolerances, in s


def smallest_l_reaching(Ls: Sequence[int], means: Sequence[float], threshold: float) -> int | None:
    """The smallest L whose mean is ≥ threshold (None if none in the grid)."""
    for L, m in zip(Ls, means, strict=True):
        if m >= threshold:
            return L
    return None


def smallest_l_connected_from(Ls: Sequence[int], connected: Sequence[float]) -> int | None:
    """The smallest L from which every L' ≥ L has all its runs connected (None if the
    largest L has not)."""
    best = None
    for L, c in reversed(list(zip(Ls, connected, strict=True))):
        if c < 1.0:
            break
        best = L
    return best


def verdict_near(value: float | None, target: float, ok: float, partly: float) -> str:
    """reproduced if |value − target| ≤ ok, partly if ≤ partly, else not (None: not)."""
    if value is None or math.isnan(value):
        return "not"
    d = abs(value - target)
    return "reproduced" if d <= ok else "partly" if d <= partly else "not"


def verdict_above(value: float | None, bound: float, partly: float) -> str:
    """Claim "more than `bound`": None (never within the grid) counts as above it."""
    v = math.inf if value is None else value
    return "reproduced" if v > bound else "partly" if v >= partly else "not"


def verdict_never(fraction: float) -> str:
    """Claim "never": reproduced at 0, partly up to 25 % of the runs, else not."""
    return "reproduced" if fraction == 0 else "partly" if fraction <= 0.25 else "not"


def verdict_share(share: float | None) -> str:
    """Claim "A above B": reproduced if it holds at ≥ 80 % of the compared L, partly ≥ 50 %."""
    if share is None or math.isnan(share):
        return "not"
    return "reproduced" if share >= 0.8 else "partly" if share >= 0.5 else "not"


def verdict_fewer(own: int | None, others: Sequence[int | None], near: int = 30) -> str:
    """Claim "ours reaches it with ~20 MAPs, the others need more": both parts → reproduced,
    one → partly. None = never within the grid (counts as more than any L)."""
    o = math.inf if own is None else own
    small = o <= near
    fewer = all(o < (math.inf if x is None else x) for x in others)
    return "reproduced" if small and fewer else "partly" if small or fewer else "not"


def verdict_except_last(values: dict[float, float], ok: float, bad: float) -> str:
    """Claim "holds at 10–30 % but not at 40 %": values by failure fraction; ≥ ok counts as
    holding, < bad as not. Both parts → reproduced; one of them → partly."""
    low = [values[f] for f in sorted(values) if 0 < f < 0.4 - 1e-9]
    last = values.get(0.4, math.nan)
    holds = bool(low) and all(v >= ok for v in low)
    fails = not math.isnan(last) and last < bad
    return "reproduced" if holds and fails else "partly" if holds or fails else "not"


def verdict_except_last_ci(bands: dict[float, tuple[float, float]], threshold: float) -> str:
    """The same claim judged on 95 % intervals (low, high) by failure fraction: it holds
    at f if low ≥ threshold, fails at 40 % if high < threshold; an interval across the
    threshold decides neither. Both parts → reproduced; one of them → partly."""
    low = [bands[f] for f in sorted(bands) if 0 < f < 0.4 - 1e-9]
    last = bands.get(0.4, (math.nan, math.nan))
    holds = bool(low) and all(lo >= threshold for lo, _ in low)
    fails = not math.isnan(last[1]) and last[1] < threshold
    return "reproduced" if holds and fails else "partly" if holds or fails else "not"


def verdict_all_at_least(values: Sequence[float], ok: float) -> str:
    """All ≥ ok → reproduced, some → partly, none → not."""
    hit = [v >= ok for v in values if not math.isnan(v)]
    return "reproduced" if hit and all(hit) else "partly" if any(hit) else "not"
