"""The rerun observer a run asks for (`--rrd`, `--spawn`), built one way for the CLI and
the library."""

from __future__ import annotations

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
) -> list:
    """[the rerun observer writing `rrd` and/or showing it (`spawn`)], or [] for neither."""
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
    per_second = max(1, round(1.0 / scenario.params.sample_period_s))  # a kill loses ≤ 1 s
    try:
        return [
            RerunObserver(
                rrd, scenario.params, spawn=spawn, cosim=mode != "kernel", rings=rings,
                title=title, flush_every=per_second, msd_display_max=msds,
            )
        ]  # fmt: skip
    except RecordingError as exc:
        raise ScenarioError(str(exc)) from None
