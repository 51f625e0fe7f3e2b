"""How MAVLink bytes travel between a vehicle and its companion computer.

A transport carries a batch of frames, each on its own point-to-point link (`link[k]`
is the vehicle whose link frame k travels on). Inside the simulation the bytes are
handed to the other end at once (`MemoryTransport`); the live UDP edge plugs in
behind the same protocol. Observers (the tlog) see every batch that is sent; a
`Fuzzer` (`cosim.mavlink.damage`) damages some frames after them, on their way into
the receiver, so the tlog keeps what was sent. What a receiver calls a refused frame
is `cosim.mavlink.checks`'; its names are importable from here too, as the fuzzer is.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from cosim.mavlink.checks import (
    BAD_CRC,
    BAD_FLAGS,
    BAD_LENGTH,
    BAD_MAGIC,
    FRAMING_REASONS,
    TRUNCATED,
    UNKNOWN_MSGID,
    WRONG_TARGET,
    count_reasons,
    refusal_reasons,
)
from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.damage import FUZZ_KINDS, Fuzzer

__all__ = [
    "BAD_CRC",
    "BAD_FLAGS",
    "BAD_LENGTH",
    "BAD_MAGIC",
    "FRAMING_REASONS",
    "FUZZ_KINDS",
    "TRUNCATED",
    "UNKNOWN_MSGID",
    "WRONG_TARGET",
    "Fuzzer",
    "MemoryTransport",
    "Observer",
    "Receiver",
    "Transport",
    "count_reasons",
    "refusal_reasons",
]

#: The far end: receives (frames, link of each frame).
Receiver = Callable[[FrameBatch, np.ndarray], None]
#: Sees every batch put on the transport.
Observer = Callable[[FrameBatch], None]


# ----------------------------------------------------------------------------- transports


class Transport(Protocol):
    """Carries frame batches to the other end of each link."""

    def send(self, batch: FrameBatch, link: np.ndarray) -> None:
        """Carry frame k of `batch` on the link of vehicle link[k]."""


class MemoryTransport:
    """In-memory links: the other end gets the same bytes in the same instant (or, with a
    `fuzzer`, some of them damaged on the way in; observers see what was sent)."""

    def __init__(
        self, receiver: Receiver, observers: Sequence[Observer] = (), fuzzer: Fuzzer | None = None
    ) -> None:
        self.receiver = receiver
        self.observers = list(observers)
        self.fuzzer = fuzzer
        self.frames = 0

    def send(self, batch: FrameBatch, link: np.ndarray) -> None:
        """Record the batch with every observer, then deliver it."""
        if len(batch) == 0:
            return
        self.frames += len(batch)
        for observe in self.observers:
            observe(batch)
        if self.fuzzer is not None:
            batch = self.fuzzer.apply(batch)
        self.receiver(batch, link)
