"""Progress of a long run on stderr: a bar on a terminal, a line every 30 s elsewhere."""

from __future__ import annotations

import math
import sys
import time


class Progress:
    """A one-line progress bar on a terminal's stderr; elsewhere (a pipe, a log file)
    one line every `every_s` of wall time, so a long run is never silent."""

    def __init__(self, label: str, enabled: bool, every_s: float = 30.0) -> None:
        self.label = label
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.every_s = every_s
        self.t0 = self._last = time.perf_counter()

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        elapsed = now - self.t0
        if self.tty:
            bar = "#" * int(30 * fraction)
            sys.stderr.write(f"\r{self.label} [{bar:<30}] {100 * fraction:5.1f}% {elapsed:6.1f}s")
        elif now - self._last >= self.every_s:
            self._last = now
            left = elapsed * (1 - fraction) / fraction if fraction > 0 else math.nan
            sys.stderr.write(f"cosim: {self.label}: {100 * fraction:.1f} % after "
                             f"{elapsed:.0f} s, about {left:.0f} s left\n")  # fmt: skip
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\r" + " " * 70 + "\r")
