"""The PX4 layer of the served vehicles (`cosim serve`), its parts wired together.

`Px4Fleet` is the layer's state (`cosim.vehicles.px4.state`) with its behaviour: each
decoded message from a client goes to its part (offboard setpoints, commands, the
parameter and mission services) and comes back as replies; `step` flies the vehicles
before the horizontal model; `due` and `pack` are the streams. No sockets here: the
UDP edge (`cosim.live.udp`) moves the bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cosim.vehicles.dynamics import Setpoints
from cosim.vehicles.px4.commands import Commands
from cosim.vehicles.px4.flight import step as fly
from cosim.vehicles.px4.mission_transfer import Transfers
from cosim.vehicles.px4.modes import enter_offboard, set_mode
from cosim.vehicles.px4.offboard import on_setpoint
from cosim.vehicles.px4.services import SERVICES
from cosim.vehicles.px4.state import Px4State, Reply
from cosim.vehicles.px4.streams import StreamBatch, Streams
from cosim.vehicles.px4.timesync import NO_WALL

COMMAND_TYPES = ("COMMAND_LONG", "COMMAND_INT")


@dataclass
class Px4Fleet(Px4State):
    """PX4 state of n served vehicles: arming, mode, owner, altitude, heading, streams."""

    def __post_init__(self) -> None:
        """The state at the start, PX4's default streams, the command handlers."""
        super().__post_init__()
        self.streams = Streams(self.params, self.n)
        self.seq = self.streams.seq  # per link kind: the next sequence number per vehicle
        self.commands = Commands(self, self.streams)
        self.transfers = Transfers()  # the mission protocol's transfers
        self.reported_modes = self.custom_modes()  # what CURRENT_MODE last said
        self.time_base = NO_WALL  # `cosim serve` maps the clock to the wall's at its start

    def handle(self, i: int, msg, link: object, t_s: float, q: np.ndarray) -> list[Reply]:
        """One decoded message from a client to vehicle i at time t_s; the replies."""
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            return on_setpoint(self, i, msg, t_s, q)
        if kind in COMMAND_TYPES:
            return self.commands.handle(i, msg, link, t_s, q)
        service = SERVICES.get(kind)
        if service is not None:
            return service(self, i, msg, link)
        self.count(f"ignored {kind}")
        return []

    def set_mode(self, i: int, main: int, sub: int, t_s: float, q: np.ndarray) -> None:
        """Enter a PX4 mode (`cosim.vehicles.px4.modes.set_mode`)."""
        set_mode(self, i, main, sub, t_s, q)

    def enter_offboard(self, i: int, t_s: float, q: np.ndarray) -> int:
        """DO_SET_MODE OFFBOARD's outcome (`cosim.vehicles.px4.modes.enter_offboard`)."""
        return enter_offboard(self, i, t_s, q)

    def step(self, sp: Setpoints, q: np.ndarray, p: np.ndarray, t_s: float, dt_s: float) -> None:
        """Before the horizontal step: failsafes, modes' setpoints, altitude and heading."""
        fly(self, sp, q, t_s, dt_s)

    def due(self, kind: str, t_s: float, active: np.ndarray) -> dict[str, np.ndarray]:
        """name → vehicles whose stream of it is due at t_s on links of this kind."""
        return self.streams.due(kind, t_s, active)

    def pack(self, kind: str, name: str, ids: np.ndarray, q, p, t_s: float) -> StreamBatch:
        """One batch of a streamed message for vehicles ids on links of `kind`."""
        return self.streams.pack(self, kind, name, ids, q, p, t_s)

    def requested(self) -> list[tuple[int, object, str]]:
        """Messages asked for with MAV_CMD_REQUEST_MESSAGE, to send once on the asking link."""
        return self.streams.requested()
