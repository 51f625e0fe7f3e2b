"""The geofence of a served vehicle (stub: to be written)."""

from __future__ import annotations


def check(s, q, t_s: float) -> None:
    """Breaches of each vehicle's geofence and their action."""
