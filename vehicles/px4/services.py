"""A served vehicle's request–reply services other than commands: parameters, the
mission protocol, time sync, and MAVFTP refused.

What MAVProxy, QGroundControl and MAVSDK ask for on connecting: the parameter list
(PARAM_REQUEST_LIST / READ, PARAM_SET echoed with the value it now has), the mission,
geofence and rally points (`cosim.vehicles.px4.mission_transfer`) and MAVFTP (NAKed at
once, so they fall back to the parameter protocol instead of waiting for a timeout).
`SERVICES` maps each message to its handler.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mav

from cosim.vehicles.px4.mission_flight import FLIGHT_SERVICES
from cosim.vehicles.px4.mission_transfer import MISSION_SERVICES
from cosim.vehicles.px4.parameters import PARAM_NAMES, PARAMS, READ_ONLY
from cosim.vehicles.px4.state import Px4State, Reply
from cosim.vehicles.px4.timesync import TIME_SERVICES

FTP_NAK, FTP_UNKNOWN_COMMAND, FTP_FILE_NOT_FOUND = 129, 7, 10  # MAVFTP opcode, error codes
FTP_OPENS = (4, 6, 11)  # OpenFileRO, CreateFile, OpenFileWO
FTP_HEADER_LEN = 12  # seq[2], session, opcode, size, req_opcode, burst, pad, offset[4]
FTP_PAYLOAD_LEN = 251  # FILE_TRANSFER_PROTOCOL.payload: uint8[251]


def param_replies(s: Px4State, i: int, link: object, names: list[str]) -> list[Reply]:
    """PARAM_VALUE of each named parameter of vehicle i."""
    out = []
    for name in names:
        pv = mav.MAVLink_param_value_message(
            name.encode(),
            s.param_values[i][name],
            mav.MAV_PARAM_TYPE_REAL32,
            len(PARAM_NAMES),
            PARAM_NAMES.index(name),
        )
        out.append(Reply(i, link, pv))
    return out


def request_list(s: Px4State, i: int, msg, link: object) -> list[Reply]:
    """PARAM_REQUEST_LIST: every parameter."""
    return param_replies(s, i, link, PARAM_NAMES) if s.for_me(i, msg) else []


def request_read(s: Px4State, i: int, msg, link: object) -> list[Reply]:
    """PARAM_REQUEST_READ: one parameter, by name (index −1) or by index."""
    name = msg.param_id if msg.param_index < 0 else None
    if name is None and 0 <= msg.param_index < len(PARAM_NAMES):
        name = PARAM_NAMES[msg.param_index]
    return param_replies(s, i, link, [name]) if s.for_me(i, msg) and name in PARAMS else []


def set_param(s: Px4State, i: int, msg, link: object) -> list[Reply]:
    """PARAM_SET: a finite value for a writable parameter; PX4 echoes the value it now has."""
    if not (s.for_me(i, msg) and msg.param_id in PARAMS):
        return []
    value = float(msg.param_value)
    if math.isfinite(value) and msg.param_id not in READ_ONLY:
        s.param_values[i][msg.param_id] = value
    return param_replies(s, i, link, [msg.param_id])


def ftp_nak(s: Px4State, i: int, msg, link: object) -> list[Reply]:
    """MAVFTP is not offered: NAK each request (FileNotFound for an open, else
    UnknownCommand), so MAVProxy and QGroundControl fall back to PARAM_REQUEST_LIST
    at once instead of waiting for a timeout."""
    if msg.target_system not in (0, int(s.sysids[i])) or len(msg.payload) < FTP_HEADER_LEN:
        return []
    req = bytes(msg.payload[:FTP_HEADER_LEN])
    seq = (int.from_bytes(req[0:2], "little") + 1) & 0xFFFF
    opcode = req[3]
    error = FTP_FILE_NOT_FOUND if opcode in FTP_OPENS else FTP_UNKNOWN_COMMAND
    payload = [*seq.to_bytes(2, "little"), req[2], FTP_NAK, 1, opcode, 0, 0, 0, 0, 0, 0, error]
    nak = mav.MAVLink_file_transfer_protocol_message(
        0,
        msg.get_srcSystem(),
        msg.get_srcComponent(),
        payload + [0] * (FTP_PAYLOAD_LEN - len(payload)),
    )
    s.count("ftp requests refused")
    return [Reply(i, link, nak)]


#: the request messages these services answer, by pymavlink type name (the mission
#: protocol's are `cosim.vehicles.px4.mission_transfer`'s, TIMESYNC `timesync`'s)
SERVICES: dict[str, Callable[[Px4State, int, object, object], list[Reply]]] = {
    "PARAM_REQUEST_LIST": request_list,
    "PARAM_REQUEST_READ": request_read,
    "PARAM_SET": set_param,
    "FILE_TRANSFER_PROTOCOL": ftp_nak,
    **MISSION_SERVICES,
    **FLIGHT_SERVICES,
    **TIME_SERVICES,
}
