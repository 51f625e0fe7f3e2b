"""Simulated time: an integer count of microseconds, so periods never drift."""

from __future__ import annotations

US = 1_000_000  # microseconds per second


def us(seconds: float) -> int:
    """Seconds to whole simulated microseconds."""
    return round(seconds * US)
