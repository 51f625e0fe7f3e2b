"""How MAVLink bytes travel between a vehicle and its companion computer.

A transport carries a batch of frames, each on its own point-to-point link (`link[k]`
is the vehicle whose link frame k travels on). Inside the simulation the bytes are
handed to the other end at once (`MemoryTransport`); the live UDP edge plugs in
behind the same protocol. Observers (the tlog) see every batch that is sent.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from cosim.mavlink.codec import FrameBatch

#: The far end: receives (frames, link of each frame).
Receiver = Callable[[FrameBatch, np.ndarray], None]
#: Sees every batch put on the transport.
Observer = Callable[[FrameBatch], None]


class Transport(Protocol):
    """Carries frame batches to the other end of each link."""

    def send(self, batch: FrameBatch, link: np.ndarray) -> None: ...


class MemoryTransport:
    """In-memory links: the other end gets the same bytes in the same instant."""

    def __init__(self, receiver: Receiver, observers: Sequence[Observer] = ()) -> None:
        self.receiver = receiver
        self.observers = list(observers)
        self.frames = 0

    def send(self, batch: FrameBatch, link: np.ndarray) -> None:
        """Record the batch with every observer, then deliver it."""
        if len(batch) == 0:
            return
        self.frames += len(batch)
        for observe in self.observers:
            observe(batch)
        self.receiver(batch, link)
