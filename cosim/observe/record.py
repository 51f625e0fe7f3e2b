"""The rerun recording of a run, as the app floor asks for it (`cosim run --rrd/--spawn`).

The names the command line imports, from the modules that hold them: the live observer
(`cosim.observe.observer`), the sink and its error (`cosim.observe.recorder`) and the
MSDs a recording draws at most (`cosim.observe.views`). The entity layout is the
recorder's; the colours are `cosim.observe.palette`'s; the viewer layout is
`cosim.observe.blueprint`'s.
"""

from __future__ import annotations

from cosim.observe.observer import RerunObserver
from cosim.observe.recorder import RecordingError
from cosim.observe.views import MSD_DISPLAY_MAX

__all__ = ["MSD_DISPLAY_MAX", "RecordingError", "RerunObserver"]
