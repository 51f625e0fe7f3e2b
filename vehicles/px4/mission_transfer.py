"""The MAVLink mission protocol of a served vehicle (stub: to be written)."""

from __future__ import annotations

from collections.abc import Callable

#: mission protocol messages → handler (s, i, msg, link) -> replies
MISSION_SERVICES: dict[str, Callable] = {}


def tick(s, t_s: float) -> None:
    """Re-request an item after the retry timeout; give up after the protocol timeout."""
