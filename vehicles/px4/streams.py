"""What each served vehicle streams on each kind of link, when, and its packing.

Every link kind ("api", "gcs", "peer") has its own rate per message and vehicle (PX4's
defaults, the GCS link capped at 10 Hz as PX4 caps it), changed by
SET_MESSAGE_INTERVAL, and its own sequence numbers. `due` says which vehicles' streams
are due at a tick; `pack` packs one message for them in one batch. Messages asked for
once (REQUEST_MESSAGE) wait in `requested`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mav
from pymavlink.dialects.v20 import development

from cosim.core.params import Params
from cosim.mavlink.codec import BatchCodec, FrameBatch
from cosim.vehicles.px4.state import ACK, Px4State
from cosim.vehicles.px4.telemetry import FIELDS


def message_class(name: str) -> type[mav.MAVLink_message]:
    """pymavlink's class of a message: common's, else the development dialect's (standard
    modes: AVAILABLE_MODES, CURRENT_MODE, AVAILABLE_MODES_MONITOR)."""
    cls = getattr(mav, f"MAVLink_{name}_message", None)
    return cls if cls is not None else getattr(development, f"MAVLink_{name}_message")


STREAMED = {name: BatchCodec(message_class(name)) for name in FIELDS}
MSG_ID = {name: codec.msg_id for name, codec in STREAMED.items()}
#: default stream rates [Hz] per link kind (None: the scenario's telemetry rate)
DEFAULT_HZ = {
    "heartbeat": 1.0,
    "sys_status": 1.0,
    "extended_sys_state": 1.0,
    "local_position_ned": None,
    "attitude": None,
    "global_position_int": 10.0,
    "gps_raw_int": 1.0,
    "home_position": 0.5,
    "battery_status": 0.5,
    "system_time": 1.0,  # PX4: onboard links only (not in its GCS link's Normal mode)
    "current_mode": 0.5,  # and at once on a mode change (standard_modes.track_changes)
    "mission_current": 1.0,
}
#: streams a link kind does not send until SET_MESSAGE_INTERVAL asks: PX4's GCS link
#: (its "normal" mode) sends no SYSTEM_TIME; its onboard link (api) does, at 1 Hz
OFF_BY_DEFAULT = {"gcs": ("system_time",)}
GCS_MAX_HZ = 10.0  # the GCS link never exceeds PX4's 10 Hz
KINDS = ("api", "gcs", "peer")
STREAM_OFF = -1  # SET_MESSAGE_INTERVAL's interval for "stop"
DUE_SLACK_S = 1e-9  # a stream due within this of the tick is due at it


@dataclass
class StreamBatch:
    """Frames of one message, one per vehicle in `vehicles`, for links of one kind."""

    kind: str
    vehicles: np.ndarray
    frames: FrameBatch


def stream_name(msgid: int) -> str | None:
    """The streamed message of a message id (None: not one this vehicle streams)."""
    return next((k for k, v in MSG_ID.items() if v == msgid), None)


class Streams:
    """Per link kind, message and vehicle: the stream interval, when it is next due, and
    the link kind's sequence numbers; the messages asked for once."""

    def __init__(self, params: Params, n: int) -> None:
        """PX4's default rates on every link kind (the GCS link's capped)."""
        self.params = params
        self.interval_s: dict[str, dict[str, np.ndarray]] = {}
        self.next_s: dict[str, dict[str, np.ndarray]] = {}
        self.seq = {kind: np.zeros(n, dtype=np.int64) for kind in KINDS}
        self._pending: list[tuple[int, object, str]] = []  # (vehicle, link, message) asked for
        for kind in KINDS:
            rates = {k: (params.telemetry_hz if hz is None else hz) for k, hz in DEFAULT_HZ.items()}
            if kind == "gcs":
                rates = {k: min(hz, GCS_MAX_HZ) for k, hz in rates.items()}
            rates |= {k: 0.0 for k in OFF_BY_DEFAULT.get(kind, ())}  # 1 / 0 Hz: never due
            self.interval_s[kind] = {
                k: np.full(n, 1.0 / hz if hz > 0 else math.inf) for k, hz in rates.items()
            }
            self.next_s[kind] = {
                k: np.where(np.isfinite(self.interval_s[kind][k]), 0.0, math.inf) for k in rates
            }

    def set_interval(self, i: int, msgid: int, interval_us: float, kind: str) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL of vehicle i on links of `kind`: −1 off, 0 (or not
        finite) the default rate, else that interval; the ACK's result code."""
        name = stream_name(msgid)
        if name is None:
            return mav.MAV_RESULT_UNSUPPORTED
        if interval_us == STREAM_OFF:
            seconds = math.inf  # off
        elif interval_us == 0 or not math.isfinite(interval_us):
            seconds = 1.0 / (DEFAULT_HZ[name] or self.params.telemetry_hz)
        else:
            seconds = interval_us * 1e-6
        if kind == "gcs":
            seconds = max(seconds, 1.0 / GCS_MAX_HZ)
        self.interval_s[kind][name][i] = seconds
        if math.isfinite(seconds):  # a stream turned back on starts at the next tick
            self.next_s[kind][name][i] = 0.0
        return ACK

    def request(self, i: int, msgid: int, link: object) -> int | None:
        """MAV_CMD_REQUEST_MESSAGE of a streamed message: sent once on the asking link
        (None: queued), UNSUPPORTED for any other message."""
        name = stream_name(msgid)
        if name is None:
            return mav.MAV_RESULT_UNSUPPORTED
        self._pending.append((i, link, name))
        return None

    def requested(self) -> list[tuple[int, object, str]]:
        """Messages asked for with MAV_CMD_REQUEST_MESSAGE, to send once on the asking link."""
        out, self._pending = self._pending, []
        return out

    def due(self, kind: str, t_s: float, active: np.ndarray) -> dict[str, np.ndarray]:
        """name → vehicles whose stream of it is due at t_s on links of this kind."""
        out = {}
        for name, nxt in self.next_s[kind].items():
            ids = np.flatnonzero(active & (nxt <= t_s + DUE_SLACK_S))
            if len(ids):
                step = self.interval_s[kind][name][ids]
                nxt[ids] = np.where(np.isfinite(step), np.maximum(nxt[ids] + step, t_s), math.inf)
                out[name] = ids
        return out

    def pack(
        self, s: Px4State, kind: str, name: str, ids: np.ndarray, q, p, t_s: float
    ) -> StreamBatch:
        """One batch of a streamed message for vehicles ids on links of `kind`."""
        seq = self.seq[kind][ids] & 0xFF
        self.seq[kind][ids] += 1
        fields = FIELDS[name](s, ids, q, p, t_s)
        frames = STREAMED[name].pack(fields, sysid=s.sysids[ids], compid=1, seq=seq)
        return StreamBatch(kind, ids, frames)
