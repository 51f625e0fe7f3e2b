"""PX4-like autopilot behaviour of the served vehicles (`cosim serve`), as clients see it.

What MAVSDK, MAVProxy, QGroundControl and pymavlink scripts rely on (PX4's commander
and mavlink modules; docs/px4.md): identity (system id i + 1,
component 1), HEARTBEAT with PX4's custom_mode encoding, streams at per-link rates,
COMMAND_LONG/COMMAND_INT with exactly one COMMAND_ACK each, arming, PX4's modes
(OFFBOARD, AUTO.LOITER/TAKEOFF/LAND/RTL, POSCTL), offboard setpoints with loss
failsafe, parameters and an empty mission. No sockets here: `Px4Fleet.handle` takes
decoded messages and returns replies, `streams` packs what is due; the UDP edge
(`cosim/live/udp.py`) moves the bytes.

Who flies a vehicle (`owner`): its MAP controller (COMPANION, the swarm's default),
a client whose setpoint stream lasts (CLIENT: a takeover; the controller's setpoints
are then refused), or the autopilot itself (SELF: hold, takeoff, land, RTL, on the
ground). The horizontal dynamics stay `cosim.vehicles.dynamics`; this layer adds altitude
(climb, descent, landing) and heading, and writes the setpoints of vehicles it flies.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.core.params import Params
from cosim.mavlink.codec import BatchCodec, FrameBatch
from cosim.vehicles.dynamics import Setpoints

log = logging.getLogger(__name__)

# PX4 main and sub modes (px4_custom_mode.h): custom_mode = main << 16 | sub << 24
MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD = 3, 4, 6
SUB_TAKEOFF, SUB_LOITER, SUB_RTL, SUB_LAND = 2, 3, 5, 6
COMPANION, CLIENT, SELF = 0, 1, 2  # who flies the vehicle
EARTH_RADIUS_M = 6_378_137.0
TAKEOFF_ALT_M = 2.5  # PX4 MIS_TAKEOFF_ALT
CLIMB_MPS, DESCENT_MPS, LAND_MPS = 3.0, 1.0, 0.7  # PX4 MPC_Z_VEL_MAX_UP/DN, MPC_LAND_SPEED
DISARM_AFTER_LAND_S = 2.0  # PX4 COM_DISARM_LAND
ACK = mav.MAV_RESULT_ACCEPTED
SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_PREARM_CHECK
)
CAPABILITIES = (
    mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
)
#: the parameters a vehicle exposes (PX4 names and defaults; MAV_SYS_ID and
#: COM_OF_LOSS_T are filled in per vehicle and from the scenario)
PARAMS = {
    "MAV_SYS_ID": 1.0,
    "COM_OF_LOSS_T": 1.0,
    "MIS_TAKEOFF_ALT": TAKEOFF_ALT_M,
    "RTL_RETURN_ALT": 30.0,
    "MPC_XY_VEL_MAX": 12.0,
    "NAV_RCL_ACT": 0.0,
}
GRAVITY_MPS2 = 9.81
FTP_NAK, FTP_UNKNOWN_COMMAND, FTP_FILE_NOT_FOUND = 129, 7, 10  # MAVFTP opcode, error codes
FTP_OPENS = (4, 6, 11)  # OpenFileRO, CreateFile, OpenFileWO

STREAMED = {
    name: BatchCodec(getattr(mav, f"MAVLink_{name}_message"))
    for name in (
        "heartbeat",
        "sys_status",
        "extended_sys_state",
        "local_position_ned",
        "attitude",
        "global_position_int",
        "gps_raw_int",
        "home_position",
        "battery_status",
    )
}
MSG_ID = {name: codec.msg_id for name, codec in STREAMED.items()}
#: default stream rates [Hz] per link kind; the GCS link never exceeds 10 Hz (PX4's)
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
}
GCS_MAX_HZ = 10.0
KINDS = ("api", "gcs", "peer")


def custom_mode(main: np.ndarray | int, sub: np.ndarray | int = 0) -> np.ndarray:
    """PX4's custom_mode word of (main, sub) modes."""
    return (np.asarray(main, dtype=np.uint32) << 16) | (np.asarray(sub, dtype=np.uint32) << 24)


@dataclass
class ClientSetpoint:
    """The last setpoint a client sent one vehicle, in the local NED frame."""

    t_s: float
    pos: np.ndarray  # x, y, z [m]
    vel: np.ndarray  # [m/s]
    acc: np.ndarray  # [m/s²]
    use: np.ndarray  # (3, 3) bool: position, velocity, acceleration per axis
    yaw: float | None


@dataclass
class Reply:
    """A message one vehicle sends back over the link a request came on."""

    vehicle: int
    link: object  # the peer that asked (the UDP edge's address)
    msg: mav.MAVLink_message


@dataclass
class StreamBatch:
    """Frames of one message, one per vehicle in `vehicles`, for links of one kind."""

    kind: str
    vehicles: np.ndarray
    frames: FrameBatch


@dataclass
class Px4Fleet:
    """PX4 state of n served vehicles: arming, mode, owner, altitude, heading, streams."""

    params: Params
    n: int
    sysids: np.ndarray
    airborne: bool  # the scenario's start: in the air, armed, OFFBOARD (else on the ground)
    companions: bool  # MAP controllers exist (a swarm scenario)
    events: list[dict] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    _pending: list = field(default_factory=list)  # (vehicle, link, message) asked for
    _texts: list = field(default_factory=list)  # (vehicle, STATUSTEXT) to send

    def __post_init__(self) -> None:
        n, h = self.n, self.params.h
        self.armed = np.full(n, self.airborne)
        self.main = np.full(n, MAIN_OFFBOARD if self.airborne else MAIN_POSCTL, dtype=np.uint32)
        self.sub = np.zeros(n, dtype=np.uint32)
        self.owner = np.full(n, COMPANION if self.airborne and self.companions else SELF)
        self.z_m = np.full(n, -h if self.airborne else 0.0)  # NED: down is positive
        self.vz_mps = np.zeros(n)
        self.z_target_m = self.z_m.copy()
        self.yaw_rad = np.zeros(n)
        #: when the vehicle touched down (+inf: in the air); auto-disarm 2 s later
        self.landed_since_s = np.full(n, math.inf if self.airborne else 0.0)
        self.hold_xy = np.full((n, 2), np.nan)
        self.home_xy = np.full((n, 2), np.nan)  # set at the first step (the start position)
        self.client: list[ClientSetpoint | None] = [None] * n
        self.param_values = [
            {**PARAMS, "MAV_SYS_ID": float(s), "COM_OF_LOSS_T": self.params.offboard_loss_s}
            for s in self.sysids
        ]
        self.interval_s: dict[str, dict[str, np.ndarray]] = {}
        self.next_s: dict[str, dict[str, np.ndarray]] = {}
        self.seq = {kind: np.zeros(n, dtype=np.int64) for kind in KINDS}
        for kind in KINDS:
            rates = {
                k: (self.params.telemetry_hz if hz is None else hz) for k, hz in DEFAULT_HZ.items()
            }
            if kind == "gcs":
                rates = {k: min(hz, GCS_MAX_HZ) for k, hz in rates.items()}
            self.interval_s[kind] = {k: np.full(n, 1.0 / hz) for k, hz in rates.items()}
            self.next_s[kind] = {k: np.zeros(n) for k in rates}

    # ------------------------------------------------------------------ state views

    @property
    def in_air(self) -> np.ndarray:
        """Vehicles off the ground (z above −5 cm or climbing)."""
        return (self.z_m < -0.05) | (self.vz_mps < 0)

    def custom_modes(self) -> np.ndarray:
        return custom_mode(self.main, self.sub)

    def taken_over(self) -> np.ndarray:
        """Vehicles a client flies (their MAP controller's setpoints are refused)."""
        return self.owner == CLIENT

    def blocked(self) -> np.ndarray:
        """Vehicles that refuse their MAP controller's setpoints (not flown by it)."""
        return self.owner != COMPANION

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def _event(self, t_s: float, kind: str, i: int, **info) -> None:
        self.events.append({"t_s": t_s, "kind": kind, "maps": [int(i)], **info})

    # ------------------------------------------------------------------ modes

    def set_mode(self, i: int, main: int, sub: int, t_s: float, q: np.ndarray) -> None:
        """Enter a mode; SELF modes hold the current horizontal position."""
        old = (int(self.main[i]), int(self.sub[i]))
        self.main[i], self.sub[i] = main, sub
        if main != MAIN_OFFBOARD:
            previous = int(self.owner[i])
            self.owner[i] = SELF
            self.hold_xy[i] = q[i]
            self.z_target_m[i] = self.z_m[i]
            if previous == CLIENT:
                self._event(t_s, "handback", i, to="autopilot", mode=mode_name(main, sub))
        if (main, sub) != old:
            self._event(t_s, "mode", i, mode=mode_name(main, sub))

    def _client_fresh(self, i: int, t_s: float) -> bool:
        c = self.client[i]
        return c is not None and t_s - c.t_s <= self.param_values[i]["COM_OF_LOSS_T"]

    def enter_offboard(self, i: int, t_s: float, q: np.ndarray) -> int:
        """DO_SET_MODE OFFBOARD: a fresh client stream → CLIENT; none, in a swarm → back to
        the MAP controller; none and no controller → refused (PX4: TEMPORARILY_REJECTED)."""
        if self._client_fresh(i, t_s):
            self._take(i, t_s)
        elif self.companions:
            was = int(self.owner[i])
            self.main[i], self.sub[i] = MAIN_OFFBOARD, 0
            self.owner[i] = COMPANION
            self.z_target_m[i] = -self.params.h
            if was != COMPANION:
                self._event(t_s, "handback", i, to="controller")
                self.statustext(i, "Offboard: back to the MAP controller", mav.MAV_SEVERITY_NOTICE)
        else:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        return ACK

    def _take(self, i: int, t_s: float) -> None:
        if self.owner[i] != CLIENT:
            self._event(t_s, "takeover", i)
            self.statustext(i, "Offboard: flown by a client", mav.MAV_SEVERITY_NOTICE)
        self.main[i], self.sub[i] = MAIN_OFFBOARD, 0
        self.owner[i] = CLIENT

    # ------------------------------------------------------------------ messages in

    def handle(self, i: int, msg, link: object, t_s: float, q: np.ndarray) -> list[Reply]:
        """One decoded message from a client to vehicle i at time t_s; the replies."""
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            return self._on_setpoint(i, msg, t_s, q)
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            return self._on_command(i, msg, link, t_s, q)
        if kind == "PARAM_REQUEST_LIST":
            return self._params(i, link, list(PARAMS)) if self._for_me(i, msg) else []
        if kind == "PARAM_REQUEST_READ":
            name = msg.param_id if msg.param_index < 0 else None
            names = list(PARAMS)
            if name is None and 0 <= msg.param_index < len(names):
                name = names[msg.param_index]
            return self._params(i, link, [name]) if self._for_me(i, msg) and name in PARAMS else []
        if kind == "PARAM_SET":
            if not (self._for_me(i, msg) and msg.param_id in PARAMS):
                return []
            value = float(msg.param_value)
            if math.isfinite(value) and msg.param_id != "MAV_SYS_ID":  # the id stays i + 1
                self.param_values[i][msg.param_id] = value
            return self._params(i, link, [msg.param_id])  # PX4 echoes the value it now has
        if kind == "MISSION_REQUEST_LIST":
            if not self._for_me(i, msg):
                return []
            count = mav.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
            )
            return [Reply(i, link, count)]
        if kind == "FILE_TRANSFER_PROTOCOL":
            return self._ftp_nak(i, msg, link)
        self._count(f"ignored {kind}")
        return []

    def _ftp_nak(self, i: int, msg, link) -> list[Reply]:
        """MAVFTP is not offered: NAK each request (FileNotFound for an open, else
        UnknownCommand), so MAVProxy and QGroundControl fall back to PARAM_REQUEST_LIST
        at once instead of waiting for a timeout."""
        if msg.target_system not in (0, int(self.sysids[i])) or len(msg.payload) < 12:
            return []
        req = bytes(msg.payload[:12])
        seq = (int.from_bytes(req[0:2], "little") + 1) & 0xFFFF
        opcode = req[3]
        error = FTP_FILE_NOT_FOUND if opcode in FTP_OPENS else FTP_UNKNOWN_COMMAND
        payload = [*seq.to_bytes(2, "little"), req[2], FTP_NAK, 1, opcode, 0, 0, 0, 0, 0, 0, error]
        nak = mav.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), payload + [0] * (251 - len(payload))
        )
        self._count("ftp requests refused")
        return [Reply(i, link, nak)]

    def _for_me(self, i: int, msg) -> bool:
        sys_ok = msg.target_system in (0, int(self.sysids[i]))
        comp_ok = getattr(msg, "target_component", 0) in (0, 1)
        if not (sys_ok and comp_ok):
            self._count("wrong target")
        return sys_ok and comp_ok

    def _params(self, i: int, link, names: list[str]) -> list[Reply]:
        out, all_names = [], list(PARAMS)
        for name in names:
            value = self.param_values[i][name]
            pv = mav.MAVLink_param_value_message(
                name.encode(),
                value,
                mav.MAV_PARAM_TYPE_REAL32,
                len(all_names),
                all_names.index(name),
            )
            out.append(Reply(i, link, pv))
        return out

    def _on_setpoint(self, i: int, msg, t_s: float, q: np.ndarray) -> list[Reply]:
        if not self._for_me(i, msg):
            return []
        mask = int(msg.type_mask)
        if msg.coordinate_frame not in (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_NED) or (
            mask & 512
        ):
            self._count("setpoints refused: frame or force")
            return []
        bits = np.array([[1, 2, 4], [8, 16, 32], [64, 128, 256]])
        use = (mask & bits) == 0
        pos = np.array([msg.x, msg.y, msg.z], dtype=float)
        vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        acc = np.array([msg.afx, msg.afy, msg.afz], dtype=float)
        values = np.stack([pos, vel, acc])
        finite = np.isfinite(values)
        use &= finite  # NaN fields are ignored, as PX4 does
        if msg.coordinate_frame == mav.MAV_FRAME_BODY_NED:  # rotate by the heading
            c, s = math.cos(self.yaw_rad[i]), math.sin(self.yaw_rad[i])
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            values = np.where(finite, values, 0.0) @ rot.T
            values[0, :2] += q[i]  # a body-frame position is an offset from here
            values[0, 2] += self.z_m[i]
        yaw = float(msg.yaw) if not mask & 1024 and math.isfinite(msg.yaw) else None
        self.client[i] = ClientSetpoint(t_s, *np.where(finite, values, 0.0), use, yaw)
        self._count("client setpoints")
        if self.main[i] == MAIN_OFFBOARD and self.armed[i]:
            self._take(i, t_s)
        return []

    def _on_command(self, i: int, msg, link, t_s: float, q: np.ndarray) -> list[Reply]:
        if not self._for_me(i, msg):
            return []
        result = self._command(i, int(msg.command), msg, link, t_s, q)
        replies = result if isinstance(result, list) else []
        code = result if isinstance(result, int) else ACK
        ack = mav.MAVLink_command_ack_message(
            int(msg.command), code, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self._count(f"command {int(msg.command)} result {code}")
        return [Reply(i, link, ack), *replies]

    def _command(self, i: int, cmd: int, msg, link, t_s: float, q: np.ndarray):
        p = [float(getattr(msg, f"param{k}")) for k in range(1, 5)]
        p7 = float(msg.param7 if hasattr(msg, "param7") else msg.z)
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):  # NaN or another value: neither arm nor disarm
                return mav.MAV_RESULT_DENIED
            return self._arm(i, p[0] == 1.0, p[1] == 21196.0, t_s, q)
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            return self._do_set_mode(i, p, t_s, q)
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            if not self.armed[i]:
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
            # param7 is an altitude AMSL (QGroundControl sends home + height); NaN: default
            height = p7 - self.params.home_alt_m if math.isfinite(p7) else math.nan
            alt = height if height > 0 else self.param_values[i]["MIS_TAKEOFF_ALT"]
            self.set_mode(i, MAIN_AUTO, SUB_TAKEOFF, t_s, q)
            self.z_target_m[i] = -alt
            return ACK
        if cmd == mav.MAV_CMD_NAV_LAND:
            self.set_mode(i, MAIN_AUTO, SUB_LAND, t_s, q)
            return ACK
        if cmd == mav.MAV_CMD_DO_REPOSITION:
            return self._reposition(i, msg, t_s, q)
        if cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.set_mode(i, MAIN_AUTO, SUB_RTL, t_s, q)
            self.hold_xy[i] = self.home_xy[i]
            self.z_target_m[i] = min(self.z_m[i], -self.param_values[i]["RTL_RETURN_ALT"])
            return ACK
        if cmd in (mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAV_CMD_REQUEST_MESSAGE):
            if not math.isfinite(p[0]):
                return mav.MAV_RESULT_DENIED
            if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                return self._interval(i, int(p[0]), p[1], link)
            return self._requested(i, int(p[0]), link, t_s, q)
        return mav.MAV_RESULT_UNSUPPORTED

    def _reposition(self, i: int, msg, t_s: float, q: np.ndarray):
        """DO_REPOSITION (MAVSDK's goto_location): hold at a latitude, longitude, altitude
        AMSL (NaN: keep that coordinate); COMMAND_INT carries degE7 in x and y."""
        if not self.armed[i] or not self.in_air[i]:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        if msg.get_type() == "COMMAND_INT":
            lat, lon, alt = msg.x * 1e-7, msg.y * 1e-7, float(msg.z)
        else:
            lat, lon, alt = float(msg.param5), float(msg.param6), float(msg.param7)
        x, y = self.local_xy(lat, lon)
        self.set_mode(i, MAIN_AUTO, SUB_LOITER, t_s, q)
        self.hold_xy[i] = [x if math.isfinite(x) else q[i, 0], y if math.isfinite(y) else q[i, 1]]
        if math.isfinite(alt):
            self.z_target_m[i] = -(alt - self.params.home_alt_m)
        return ACK

    def local_xy(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Local NED x (north), y (east) of a latitude and longitude (flat earth at home)."""
        prm = self.params
        x = math.radians(lat_deg - prm.home_lat_deg) * EARTH_RADIUS_M
        coslat = math.cos(math.radians(prm.home_lat_deg))
        y = math.radians(lon_deg - prm.home_lon_deg) * EARTH_RADIUS_M * coslat
        return x, y

    def _arm(self, i: int, arm: bool, force: bool, t_s: float, q: np.ndarray):
        if arm:
            if not self.armed[i]:
                self.armed[i] = True
                self.home_xy[i] = q[i]
                self._event(t_s, "armed", i)
            return ACK
        if self.in_air[i] and not force:
            return mav.MAV_RESULT_DENIED  # PX4 refuses to disarm in flight
        if self.armed[i]:
            self.armed[i] = False
            self._event(t_s, "disarmed", i)
        return ACK

    def _do_set_mode(self, i: int, p, t_s: float, q: np.ndarray):
        if not all(math.isfinite(v) for v in p[:2]):
            return mav.MAV_RESULT_DENIED
        if not int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_UNSUPPORTED
        main, sub = int(p[1]), int(p[2]) if math.isfinite(p[2]) else 0
        if main == MAIN_OFFBOARD:
            return self.enter_offboard(i, t_s, q)
        if main == MAIN_AUTO and sub in (SUB_LOITER, SUB_LAND, SUB_RTL, SUB_TAKEOFF):
            if sub == SUB_TAKEOFF and not self.armed[i]:
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
            self.set_mode(i, main, sub, t_s, q)
            if sub == SUB_TAKEOFF:
                self.z_target_m[i] = -self.param_values[i]["MIS_TAKEOFF_ALT"]
            if sub == SUB_RTL:
                self.hold_xy[i] = self.home_xy[i]
            return ACK
        if main == MAIN_POSCTL:
            self.set_mode(i, main, 0, t_s, q)
            return ACK
        return mav.MAV_RESULT_UNSUPPORTED

    def _interval(self, i: int, msgid: int, interval_us: float, link):
        name = next((k for k, v in MSG_ID.items() if v == msgid), None)
        if name is None:
            return mav.MAV_RESULT_UNSUPPORTED
        kind = getattr(link, "kind", "peer")
        if interval_us == -1:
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

    def _requested(self, i: int, msgid: int, link, t_s: float, q: np.ndarray):
        if msgid == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            uid = 0x5155_4100_0000 + int(self.sysids[i])
            av = mav.MAVLink_autopilot_version_message(
                CAPABILITIES,
                0x010F0000,
                0,
                0,
                0,
                [0] * 8,
                [0] * 8,
                [0] * 8,
                0x26AC,
                0x0011,
                uid,
                [0] * 18,
            )
            return [Reply(i, link, av)]
        name = next((k for k, v in MSG_ID.items() if v == msgid), None)
        if name is None:
            return mav.MAV_RESULT_UNSUPPORTED
        self._pending.append((i, link, name))
        return []

    # ------------------------------------------------------------------ flying

    def step(self, sp: Setpoints, q: np.ndarray, p: np.ndarray, t_s: float, dt_s: float) -> None:
        """Before the horizontal step: failsafes, modes' setpoints, altitude and heading."""
        if np.isnan(self.home_xy[:, 0]).any():
            unset = np.isnan(self.home_xy[:, 0])
            self.home_xy[unset] = q[unset]
        for i in np.flatnonzero(self.owner == CLIENT):
            if not self._client_fresh(int(i), t_s):  # PX4: offboard lost → hold
                self.set_mode(int(i), MAIN_AUTO, SUB_LOITER, t_s, q)
                self.statustext(int(i), "Offboard signal lost: hold", mav.MAV_SEVERITY_WARNING)
        self._fly(sp, q, p, t_s)
        self._vertical(t_s, dt_s)

    def _fly(self, sp: Setpoints, q: np.ndarray, p: np.ndarray, t_s: float) -> None:
        """Setpoints of the vehicles this layer flies (clients' streams and own modes)."""
        for i in np.flatnonzero(self.owner == CLIENT):
            c = self.client[int(i)]
            sp.pos[i], sp.vel[i], sp.acc[i] = c.pos[:2], c.vel[:2], c.acc[:2]
            sp.use[:, i, :] = c.use[:, :2]
            sp.t_target_s[i] = t_s
            if c.use[0, 2]:
                self.z_target_m[i] = c.pos[2]
            elif c.use[1, 2]:
                self.z_target_m[i] = self.z_m[i] + c.vel[2]  # velocity: move toward z + vz·1 s
            if c.yaw is not None:
                self.yaw_rad[i] = c.yaw
        for i in np.flatnonzero(self.owner == SELF):
            sp.pos[i] = self.hold_xy[i] if np.isfinite(self.hold_xy[i]).all() else q[i]
            sp.vel[i] = sp.acc[i] = 0.0
            sp.use[0, i, :], sp.use[1, i, :], sp.use[2, i, :] = True, False, False
            sp.t_target_s[i] = t_s
            if self.main[i] == MAIN_AUTO and self.sub[i] == SUB_LAND:
                self.z_target_m[i] = 0.0
            rtl = self.main[i] == MAIN_AUTO and self.sub[i] == SUB_RTL
            if rtl and np.hypot(*(q[i] - self.home_xy[i])) < 1.0:
                self.set_mode(int(i), MAIN_AUTO, SUB_LAND, t_s, q)

    def _vertical(self, t_s: float, dt_s: float) -> None:
        """First-order climb and descent toward z_target, rate-limited; landing detection."""
        on_ground = ~self.armed & (self.z_m >= 0)
        err = self.z_target_m - self.z_m
        down_limit = np.where(
            (self.main == MAIN_AUTO) & (self.sub == SUB_LAND), LAND_MPS, DESCENT_MPS
        )
        vz = np.clip(2.0 * err, -CLIMB_MPS, down_limit)
        falling = ~self.armed & (self.z_m < 0)  # disarmed in the air (a kill): free fall
        vz[falling] = self.vz_mps[falling] + GRAVITY_MPS2 * dt_s
        vz[on_ground] = 0.0
        self.vz_mps = vz
        self.z_m = np.minimum(self.z_m + vz * dt_s, 0.0)
        landing = (self.main == MAIN_AUTO) & (self.sub == SUB_LAND) & (self.z_m >= -0.01)
        for i in np.flatnonzero(landing & np.isposinf(self.landed_since_s)):
            self.landed_since_s[i] = t_s
        airborne = self.z_m < -0.05
        self.landed_since_s[airborne] = math.inf
        due = self.armed & ~airborne & (t_s - self.landed_since_s >= DISARM_AFTER_LAND_S)
        for i in np.flatnonzero(due & (self.main == MAIN_AUTO) & (self.sub == SUB_LAND)):
            self.armed[i] = False
            self._event(t_s, "disarmed", int(i), reason="landed")
        # takeoff done → hold there
        done = (self.main == MAIN_AUTO) & (self.sub == SUB_TAKEOFF) & (np.abs(err) < 0.05)
        for i in np.flatnonzero(done):  # hold where the climb ended (z target kept)
            self.main[i], self.sub[i] = MAIN_AUTO, SUB_LOITER
            self._event(t_s, "mode", int(i), mode="AUTO.LOITER")

    def flying(self, idx: np.ndarray) -> np.ndarray:
        """Which of the vehicles idx move horizontally (armed and off the ground), as a mask."""
        return self.armed[idx] & (self.z_m[idx] < -0.05)

    # ------------------------------------------------------------------ messages out

    def statustext(self, i: int, text: str, severity: int) -> None:
        """Queue a STATUSTEXT of vehicle i for every link."""
        self._texts.append((i, mav.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0)))
        log.info("vehicle %d: %s", i, text)

    def texts(self) -> list[tuple[int, mav.MAVLink_message]]:
        out, self._texts = self._texts, []
        return out

    def requested(self) -> list[tuple[int, object, str]]:
        """Messages asked for with MAV_CMD_REQUEST_MESSAGE, to send once on the asking link."""
        out, self._pending = self._pending, []
        return out

    def due(self, kind: str, t_s: float, active: np.ndarray) -> dict[str, np.ndarray]:
        """name → vehicles whose stream of it is due at t_s on links of this kind."""
        out = {}
        for name, nxt in self.next_s[kind].items():
            ids = np.flatnonzero(active & (nxt <= t_s + 1e-9))
            if len(ids):
                step = self.interval_s[kind][name][ids]
                nxt[ids] = np.where(np.isfinite(step), np.maximum(nxt[ids] + step, t_s), math.inf)
                out[name] = ids
        return out

    def fields(self, name: str, ids: np.ndarray, q: np.ndarray, p: np.ndarray, t_s: float) -> dict:
        """The batched fields of one streamed message for vehicles ids."""
        t_ms = round(t_s * 1e3)
        prm = self.params
        x, y, z = q[ids, 0], q[ids, 1], self.z_m[ids]
        if name == "heartbeat":
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | np.where(self.armed[ids], 128, 0)
            return {
                "type": mav.MAV_TYPE_QUADROTOR,
                "autopilot": mav.MAV_AUTOPILOT_PX4,
                "base_mode": base,
                "custom_mode": self.custom_modes()[ids],
                "system_status": np.where(
                    self.armed[ids], mav.MAV_STATE_ACTIVE, mav.MAV_STATE_STANDBY
                ),
                "mavlink_version": 3,
            }
        if name == "local_position_ned":
            return {
                "time_boot_ms": t_ms,
                "x": x,
                "y": y,
                "z": z,
                "vx": p[ids, 0],
                "vy": p[ids, 1],
                "vz": self.vz_mps[ids],
            }
        if name == "attitude":
            return {"time_boot_ms": t_ms, "yaw": self.yaw_rad[ids]}
        lat, lon = self.latlon(x, y)
        alt_mm = np.rint((prm.home_alt_m - z) * 1e3).astype(np.int64)
        if name == "global_position_int":
            hdg = np.rint(np.degrees(self.yaw_rad[ids]) % 360 * 100).astype(np.int64)
            return {
                "time_boot_ms": t_ms,
                "lat": lat,
                "lon": lon,
                "alt": alt_mm,
                "relative_alt": np.rint(-z * 1e3).astype(np.int64),
                "vx": np.rint(p[ids, 0] * 100).astype(np.int64),
                "vy": np.rint(p[ids, 1] * 100).astype(np.int64),
                "vz": np.rint(self.vz_mps[ids] * 100).astype(np.int64),
                "hdg": hdg,
            }
        if name == "sys_status":
            return {
                "onboard_control_sensors_present": SENSORS,
                "onboard_control_sensors_enabled": SENSORS,
                "onboard_control_sensors_health": SENSORS,
                "load": 200,
                "voltage_battery": 16000,
                "current_battery": -1,
                "battery_remaining": 80,
            }
        if name == "extended_sys_state":
            state = np.where(
                self.in_air[ids], mav.MAV_LANDED_STATE_IN_AIR, mav.MAV_LANDED_STATE_ON_GROUND
            )
            taking = (self.main[ids] == MAIN_AUTO) & (self.sub[ids] == SUB_TAKEOFF)
            landing = (self.main[ids] == MAIN_AUTO) & (self.sub[ids] == SUB_LAND) & self.in_air[ids]
            state = np.where(taking, mav.MAV_LANDED_STATE_TAKEOFF, state)
            state = np.where(landing, mav.MAV_LANDED_STATE_LANDING, state)
            return {"vtol_state": 0, "landed_state": state}
        if name == "gps_raw_int":
            speed = np.rint(np.hypot(p[ids, 0], p[ids, 1]) * 100).astype(np.int64)
            return {
                "time_usec": round(t_s * 1e6),
                "fix_type": mav.GPS_FIX_TYPE_3D_FIX,
                "lat": lat,
                "lon": lon,
                "alt": alt_mm,
                "eph": 80,
                "epv": 120,
                "vel": speed,
                "cog": 65535,
                "satellites_visible": 14,
            }
        if name == "home_position":
            hx, hy = self.home_xy[ids, 0], self.home_xy[ids, 1]
            hlat, hlon = self.latlon(hx, hy)
            quat = np.zeros((len(ids), 4), dtype=np.float32)
            quat[:, 0] = 1.0
            return {
                "latitude": hlat,
                "longitude": hlon,
                "altitude": round(prm.home_alt_m * 1e3),
                "x": hx,
                "y": hy,
                "z": 0.0,
                "q": quat,
                "time_usec": round(t_s * 1e6),
            }
        if name == "battery_status":
            volts = np.full((len(ids), 10), 65535, dtype=np.uint16)
            volts[:, 0] = 16000
            return {
                "id": 0,
                "battery_function": mav.MAV_BATTERY_FUNCTION_ALL,
                "type": mav.MAV_BATTERY_TYPE_LIPO,
                "temperature": 32767,
                "voltages": volts,
                "current_battery": -1,
                "current_consumed": -1,
                "energy_consumed": -1,
                "battery_remaining": 80,
            }
        raise KeyError(name)

    def latlon(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """degE7 latitude and longitude of local NED (x north, y east) positions."""
        prm = self.params
        lat = prm.home_lat_deg + np.degrees(x_m / EARTH_RADIUS_M)
        coslat = math.cos(math.radians(prm.home_lat_deg))
        lon = prm.home_lon_deg + np.degrees(y_m / (EARTH_RADIUS_M * coslat))
        return np.rint(lat * 1e7).astype(np.int64), np.rint(lon * 1e7).astype(np.int64)

    def pack(self, kind: str, name: str, ids: np.ndarray, q, p, t_s: float) -> StreamBatch:
        """One batch of a streamed message for vehicles ids on links of `kind`."""
        seq = self.seq[kind][ids] & 0xFF
        self.seq[kind][ids] += 1
        frames = STREAMED[name].pack(
            self.fields(name, ids, q, p, t_s), sysid=self.sysids[ids], compid=1, seq=seq
        )
        return StreamBatch(kind, ids, frames)


def mode_name(main: int, sub: int) -> str:
    """PX4's name of a (main, sub) mode, as MAVProxy shows it."""
    if main == MAIN_OFFBOARD:
        return "OFFBOARD"
    if main == MAIN_POSCTL:
        return "POSCTL"
    if main == MAIN_AUTO:
        return {
            SUB_TAKEOFF: "AUTO.TAKEOFF",
            SUB_LOITER: "AUTO.LOITER",
            SUB_RTL: "AUTO.RTL",
            SUB_LAND: "AUTO.LAND",
        }.get(sub, f"AUTO.{sub}")
    return f"MODE {main}.{sub}"


class Px4Dynamics:
    """The served vehicles' dynamics: the PX4 layer first (failsafes, its setpoints,
    altitude), then the horizontal model for the vehicles off the ground."""

    def __init__(self, inner, px4: Px4Fleet) -> None:
        self.inner = inner
        self.px4 = px4

    def step(self, q, p, sp: Setpoints, idx: np.ndarray, t_s: float, dt_s: float) -> None:
        self.px4.step(sp, q, p, t_s, dt_s)
        idx = np.asarray(idx)
        moving = self.px4.flying(idx)
        if moving.all():  # the swarm's usual case: no copies
            self.inner.step(q, p, sp, idx, t_s, dt_s)
            return
        p[idx[~moving]] = 0.0
        if moving.any():
            self.inner.step(q, p, sp, idx[moving], t_s, dt_s)
