"""COMMAND_LONG and COMMAND_INT to a served vehicle, each answered by exactly one COMMAND_ACK.

Arming and disarming, DO_SET_MODE, takeoff, land, reposition, return to launch, and
the stream commands (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE), as PX4's commander
answers them: the ACK's result first, then whatever the command sends back
(AUTOPILOT_VERSION). Any other command is acknowledged UNSUPPORTED.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.px4modes import MAIN_AUTO, SUB_LAND, SUB_LOITER, SUB_RTL, SUB_TAKEOFF
from cosim.vehicles.px4.geo import local_xy
from cosim.vehicles.px4.mission_flight import MISSION_COMMANDS
from cosim.vehicles.px4.modes import do_set_mode, set_mode
from cosim.vehicles.px4.parameters import FORCE_DISARM
from cosim.vehicles.px4.rally import return_target
from cosim.vehicles.px4.standard_modes import MODE_COMMANDS, MODE_REQUESTS
from cosim.vehicles.px4.state import ACK, Command, Px4State, Reply
from cosim.vehicles.px4.streams import Streams

#: what AUTOPILOT_VERSION says the vehicle supports: PX4's bits for what it has (missions
#: in both forms, fence and rally; not PARAM_ENCODE_BYTEWISE, FTP, attitude targets)
CAPABILITIES = (
    mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
FLIGHT_SW_VERSION = 0x010F0000  # what AUTOPILOT_VERSION reports: PX4 1.15
VENDOR_ID, PRODUCT_ID = 0x26AC, 0x0011  # PX4's board ids
UID_BASE = 0x5155_4100_0000  # AUTOPILOT_VERSION.uid: this base + the system id
#: a command's outcome: a MAV_RESULT for its ACK, or ACCEPTED with these replies after it
Outcome = int | list[Reply]


class Commands:
    """The command handlers of a fleet's PX4 state and streams."""

    def __init__(self, s: Px4State, streams: Streams) -> None:
        self.s, self.streams = s, streams
        self._by_id: dict[int, Callable[[Command], Outcome]] = {
            mav.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            mav.MAV_CMD_DO_SET_MODE: self._set_mode,
            mav.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            mav.MAV_CMD_NAV_LAND: self._land,
            mav.MAV_CMD_DO_REPOSITION: self._reposition,
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._return,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: self._interval,
            mav.MAV_CMD_REQUEST_MESSAGE: self._request,
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._capabilities,
        }
        for table in (MODE_COMMANDS, MISSION_COMMANDS):  # handlers of their own modules
            self._by_id.update({cmd: partial(fn, s) for cmd, fn in table.items()})

    def handle(self, i: int, msg, link: object, t_s: float, q: np.ndarray) -> list[Reply]:
        """A command to vehicle i (ignored if for another): its ACK, then its replies."""
        if not self.s.for_me(i, msg):
            return []
        p = [float(getattr(msg, f"param{k}")) for k in range(1, 5)]
        p7 = float(msg.param7 if hasattr(msg, "param7") else msg.z)
        handler = self._by_id.get(int(msg.command))
        outcome = mav.MAV_RESULT_UNSUPPORTED
        if handler is not None:
            outcome = handler(Command(i, msg, p, p7, link, t_s, q))
        replies = outcome if isinstance(outcome, list) else []
        code = outcome if isinstance(outcome, int) else ACK
        ack = mav.MAVLink_command_ack_message(
            int(msg.command), code, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self.s.count(f"command {int(msg.command)} result {code}")
        return [Reply(i, link, ack), *replies]

    # ------------------------------------------------------------------ flight

    def _arm_disarm(self, c: Command) -> Outcome:
        """param1 1 arms (home is here), 0 disarms: refused in flight unless forced."""
        s, i = self.s, c.i
        if c.p[0] not in (0.0, 1.0):  # NaN or another value: neither arm nor disarm
            return mav.MAV_RESULT_DENIED
        if c.p[0] == 1.0:
            if not s.armed[i]:
                s.armed[i] = True
                s.home_xy[i] = c.q[i]
                s.event(c.t_s, "armed", i)
            return ACK
        if s.in_air[i] and c.p[1] != FORCE_DISARM:
            return mav.MAV_RESULT_DENIED  # PX4 refuses to disarm in flight
        if s.armed[i]:
            s.armed[i] = False
            s.event(c.t_s, "disarmed", i)
        return ACK

    def _set_mode(self, c: Command) -> Outcome:
        """DO_SET_MODE (`cosim.vehicles.px4.modes.do_set_mode`)."""
        return do_set_mode(self.s, c.i, c.p, c.t_s, c.q)

    def _takeoff(self, c: Command) -> Outcome:
        """Climb to param7, an altitude AMSL (QGroundControl sends home + height); NaN or
        not above home: MIS_TAKEOFF_ALT."""
        s, i = self.s, c.i
        if not s.armed[i]:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        height = c.p7 - s.params.home_alt_m if math.isfinite(c.p7) else math.nan
        alt = height if height > 0 else s.param_values[i]["MIS_TAKEOFF_ALT"]
        set_mode(s, i, MAIN_AUTO, SUB_TAKEOFF, c.t_s, c.q)
        s.z_target_m[i] = -alt
        return ACK

    def _land(self, c: Command) -> Outcome:
        """NAV_LAND: land where it is (AUTO.LAND)."""
        set_mode(self.s, c.i, MAIN_AUTO, SUB_LAND, c.t_s, c.q)
        return ACK

    def _reposition(self, c: Command) -> Outcome:
        """DO_REPOSITION (MAVSDK's goto_location): hold at a latitude, longitude, altitude
        AMSL (NaN: keep that coordinate); COMMAND_INT carries degE7 in x and y."""
        s, i, msg, q = self.s, c.i, c.msg, c.q
        if not s.armed[i] or not s.in_air[i]:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        if msg.get_type() == "COMMAND_INT":
            lat, lon, alt = msg.x * 1e-7, msg.y * 1e-7, float(msg.z)
        else:
            lat, lon, alt = float(msg.param5), float(msg.param6), float(msg.param7)
        x, y = local_xy(s.params, lat, lon)
        set_mode(s, i, MAIN_AUTO, SUB_LOITER, c.t_s, q)
        s.hold_xy[i] = [x if math.isfinite(x) else q[i, 0], y if math.isfinite(y) else q[i, 1]]
        if math.isfinite(alt):
            s.z_target_m[i] = -(alt - s.params.home_alt_m)
        return ACK

    def _return(self, c: Command) -> Outcome:
        """RTL: climb to RTL_RETURN_ALT (if lower), fly home or to the nearest rally point,
        land there."""
        s, i = self.s, c.i
        set_mode(s, i, MAIN_AUTO, SUB_RTL, c.t_s, c.q)
        s.hold_xy[i], s.z_target_m[i] = return_target(s, i, c.q)
        return ACK

    # ------------------------------------------------------------------ streams

    def _interval(self, c: Command) -> Outcome:
        """param1 a message id, param2 its interval [µs] on the asking link's kind."""
        if not math.isfinite(c.p[0]):
            return mav.MAV_RESULT_DENIED
        kind = getattr(c.link, "kind", "peer")
        return self.streams.set_interval(c.i, int(c.p[0]), c.p[1], kind)

    def _request(self, c: Command) -> Outcome:
        """param1 a message id: AUTOPILOT_VERSION at once, a streamed one at the next tick."""
        if not math.isfinite(c.p[0]):
            return mav.MAV_RESULT_DENIED
        msgid = int(c.p[0])
        if msgid == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [Reply(c.i, c.link, self._autopilot_version(c.i))]
        if msgid in MODE_REQUESTS:  # AVAILABLE_MODES, CURRENT_MODE, PROTOCOL_VERSION
            return MODE_REQUESTS[msgid](self.s, c)
        result = self.streams.request(c.i, msgid, c.link)
        return [] if result is None else result

    def _capabilities(self, c: Command) -> Outcome:
        """REQUEST_AUTOPILOT_CAPABILITIES (520, what QGroundControl 4.x sends): the
        AUTOPILOT_VERSION, as REQUEST_MESSAGE 148."""
        return [Reply(c.i, c.link, self._autopilot_version(c.i))]

    def _autopilot_version(self, i: int) -> mav.MAVLink_message:
        """AUTOPILOT_VERSION of vehicle i: PX4's capabilities, a uid of its system id."""
        uid = UID_BASE + int(self.s.sysids[i])
        no_hash = [0] * 8
        return mav.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, no_hash, no_hash, no_hash,
            VENDOR_ID, PRODUCT_ID, uid, [0] * 18,
        )  # fmt: skip
