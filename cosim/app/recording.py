"""The rerun observer a run asks for (`--rrd`, `--spawn`), built one way for the CLI and
the library."""

from __future__ import annotations

import math
from pathlib import Path

from cosim.core.errors import ScenarioError
from cosim.scenarios import Scenario


def rerun_observer(
    rrd: Path | None,
    scenario: Scenario,
    seed: int,
    mode: str,
    *,
    spawn: bool = False,
    rings: bool = False,
    msds: int | None = None,
    period_s: float | str | None = None,
) -> list:
    """[the rerun observer writing `rrd` and/or showing it (`spawn`)], or [] for neither.

    `period_s` (`--rrd-period-s`): the simulated seconds between recorded samples, the
    MSD layer at every 10th of them (`cosim.observe.observer.MSD_EVERY`); None: every
    sample, the MSDs at each."""
    period_s = rrd_period_s(period_s)
    if rrd is None and not spawn:
        return []
    if rrd is not None and rrd.is_dir():
        raise ScenarioError(f"--rrd {rrd}: is a directory; give a file name")
    from cosim.observe.observer import RerunObserver  # rerun only when asked for
    from cosim.observe.recorder import RecordingError
    from cosim.observe.views import MSD_DISPLAY_MAX

    title = f"{scenario.name} · seed {seed} · {mode}"
    msds = MSD_DISPLAY_MAX if msds is None else msds
    if msds < 0:
        raise ScenarioError(f"--rrd-msds {msds}: must be 0 (no MSDs) or more")
    recorded_s = max(period_s or 0.0, scenario.params.sample_period_s)
    per_second = max(1, round(1.0 / recorded_s))  # a kill loses ≤ 1 s (or one period)
    try:
        return [
            RerunObserver(
                rrd, scenario.params, spawn=spawn, cosim=mode != "kernel", rings=rings,
                title=title, flush_every=per_second, msd_display_max=msds, period_s=period_s,
            )
        ]  # fmt: skip
    except RecordingError as exc:
        raise ScenarioError(str(exc)) from None


def rrd_period_s(value: float | str | None) -> float | None:
    """`--rrd-period-s` as seconds: a finite number > 0 (None: not given); anything else
    is a `ScenarioError` in one line."""
    if value is None:
        return None
    try:
        period_s = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(f"--rrd-period-s {value}: not a number of seconds") from None
    if not math.isfinite(period_s) or period_s <= 0:
        raise ScenarioError(f"--rrd-period-s {value}: must be a number of seconds > 0")
    return period_s
