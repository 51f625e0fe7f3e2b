"""Signals, handled in one place: SIGTERM raised like Ctrl-C (so every `finally` closes
its outputs), and SIGINT/SIGTERM held while a run computes or writes, acted on at safe
points."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so every `finally` closes its outputs."""

    reason = "SIGTERM"


def raise_terminated(_signum: int, _frame: object) -> None:
    """The SIGTERM handler of the command line: raise `Terminated`."""
    raise Terminated()


def exit_code(exc: KeyboardInterrupt) -> int:
    """The exit code of a run stopped by a signal: 143 for SIGTERM, else 130."""
    return EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED


class HeldSignals:
    """SIGINT/SIGTERM only noted while held, acted on at safe points.

    Held while a run computes — a handler that raised wherever the signal landed could
    land inside a callback of compiled (numba) code and turn the interruption into a
    SystemError — and while outputs are written (never half a row). `act`, called in
    plain Python (between samples, after closing), restores the previous handlers and
    hands them a signal caught so far (KeyboardInterrupt, say).
    """

    def __init__(self) -> None:
        self.caught: list[int] = []
        self.previous: dict[int, Any] = {}
        self._installed = False

    def __enter__(self) -> HeldSignals:
        if threading.current_thread() is threading.main_thread():
            self.previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
            for s in self.previous:
                signal.signal(s, lambda signum, _frame: self.caught.append(signum))
            self._installed = True
        return self

    def __exit__(self, *_exc: object) -> None:
        self._restore()

    def _restore(self) -> None:
        if self._installed:
            for s, handler in self.previous.items():
                signal.signal(s, handler)
            self._installed = False

    def act(self) -> None:
        """Deliver a signal caught so far to the handler it was meant for."""
        if not self.caught:
            return
        self._restore()
        signum = self.caught[0]
        handler = self.previous.get(signum)
        if callable(handler):
            handler(signum, None)
        elif handler == signal.SIG_DFL:
            signal.raise_signal(signum)


@contextmanager
def signals_deferred(redeliver: bool = True) -> Iterator[None]:
    """Hold SIGINT/SIGTERM while outputs are closed; re-deliver one afterwards if asked."""
    held = HeldSignals()
    with held:
        yield
    if redeliver:
        held.act()
