"""The MAVLink mission protocol of a served vehicle, as PX4's `MavlinkMissionManager`
runs it, for the three mission types (mission, geofence, rally points).

Per vehicle one transfer at a time, with one partner (system, component, link):

- **upload**: MISSION_COUNT → the vehicle asks for each item in order with
  MISSION_REQUEST_INT (MISSION_REQUEST to a partner whose last mission message was a
  float one), re-asks every 250 ms of simulated time without the item, and gives up 5 s
  after the partner's last message; the last item is answered with MISSION_ACK ACCEPTED
  and the store replaced (event `mission_uploaded`). Items are checked one by one as
  they come (`cosim.vehicles.px4.mission_items.check`); a refused one ends the upload
  with its MAV_MISSION_RESULT. A COUNT of 0 clears the type; more than the type's
  CAPACITY is NO_SPACE; an unknown type INVALID.
- **download**: MISSION_REQUEST_LIST → MISSION_COUNT; each MISSION_REQUEST_INT →
  MISSION_ITEM_INT, MISSION_REQUEST → MISSION_ITEM; the partner's MISSION_ACK ends it.
  `current` is 1 on the mission's current item (`s.progress.current`).
- **MISSION_CLEAR_ALL** (mission_type 255: all three) → MISSION_ACK ACCEPTED.

Addressed are target system 0 or the vehicle's, target component 0, 1 or 190
(MAV_COMP_ID_MISSIONPLANNER, which PX4 accepts for mission messages only). A new
request of the partner replaces its own transfer; a download whose items were all sent
is over for anyone. Counters (`stats["px4"]`): "mission ack N" per ACK sent with result
N, "mission upload accepted", "mission item re-requested", "mission transfer timeout".

Where this differs from PX4 (the issue's protocol, or leniency for scripts):

- **PX4:** starts each MAVLink instance in float mode (MISSION_REQUEST) until a partner
  uses an INT message; here every partner starts in int mode (MISSION_REQUEST_INT), and
  its mode is remembered per partner, not per link.
- **PX4:** on giving up an upload (5 s without the partner) sends only the STATUSTEXT
  "Operation timeout"; here the partner also gets MISSION_ACK OPERATION_CANCELLED (the
  MAV_MISSION_RESULT for a cancelled transfer). The same for a download left unfinished;
  a download whose items were all sent but never ACKed just ends, silently (pymavlink
  scripts rarely ACK).
- **PX4:** answers a request of another partner during a transfer with MISSION_ACK
  ERROR (COUNT), a STATUSTEXT only (REQUEST_LIST, CLEAR_ALL, items) or nothing; here it
  is MISSION_ACK DENIED ("not accepting mission commands from this partner"), with PX4's
  STATUSTEXT where it has one. A COUNT of the partner itself restarts its upload (PX4
  re-asks item 0, or refuses with ERROR once past it).
- **PX4:** ignores an upload's item of an unexpected seq silently and lets the retry ask
  again; here it gets MISSION_ACK INVALID_SEQUENCE and the expected item is asked for
  again at once, the upload going on. A repeat of the item just stored (a re-request
  crossing the item) is ignored silently, as PX4 does, so that MAVSDK and QGroundControl,
  which end an upload on any refusing ACK, are not stopped by the retry.
- **PX4:** ends a download with MISSION_ACK ERROR on a request for an unexpected or
  out-of-range seq; here the ACK is INVALID_SEQUENCE (and the download ends too).
- **PX4:** ignores MISSION_REQUEST(_INT) outside a download; here an item that exists is
  sent anyway (the protocol's single-item read), one that does not gets INVALID_SEQUENCE.
- **PX4:** acknowledges MISSION_CLEAR_ALL of an unknown mission type ACCEPTED, doing
  nothing; here it is INVALID, as a COUNT of one.
- **PX4:** sends opaque_id (the plan's CRC32) in MISSION_ACK and MISSION_COUNT; the
  MAVLink dialect used here has no such field.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mav

from cosim.vehicles.px4.mission_items import check, is_int_message, to_item, to_message
from cosim.vehicles.px4.missions import CAPACITY, MISSION, TYPE_NAMES, TYPES, Item
from cosim.vehicles.px4.state import Px4State, Reply

RETRY_S = 0.25  # PX4's MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT: re-ask an item after this
TIMEOUT_S = 5.0  # PX4's MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT: give up after this
TYPE_ALL = mav.MAV_MISSION_TYPE_ALL  # 255: MISSION_CLEAR_ALL of every type
TARGET_COMPONENTS = (0, 1, mav.MAV_COMP_ID_MISSIONPLANNER)  # PX4's CHECK_SYSID_COMPID_MISSION
PARTNER_MODES_KEPT = 16  # partners whose int / float mode a vehicle remembers
CRITICAL, INFO = mav.MAV_SEVERITY_CRITICAL, mav.MAV_SEVERITY_INFO

Handler = Callable[[Px4State, int, object, object], list[Reply]]


@dataclass(frozen=True)
class Partner:
    """Who a transfer is with: the client's system and component, and the link it used."""

    sysid: int
    compid: int
    link: object

    @classmethod
    def of(cls, msg, link: object) -> Partner:
        return cls(int(msg.get_srcSystem()), int(msg.get_srcComponent()), link)

    @property
    def target(self) -> tuple[int, int]:
        return self.sysid, self.compid


@dataclass
class Transfer:
    """One vehicle's running upload or download."""

    upload: bool
    partner: Partner
    mission_type: int
    count: int
    last_sent_s: float  # when the vehicle last asked (upload) [s, simulated]
    last_recv_s: float  # when the partner's last message of it came [s]
    seq: int = 0  # upload: the item expected next; download: the item to send next
    items: list[Item] = field(default_factory=list)  # upload: received so far

    @property
    def sent_all(self) -> bool:
        """A download whose every item was sent (over for anyone, ACKed or not)."""
        return not self.upload and self.seq >= self.count


@dataclass
class Transfers:
    """The mission protocol's state of the fleet's vehicles."""

    now_s: float = 0.0  # the last tick's simulated time (handlers get none)
    active: dict[int, Transfer] = field(default_factory=dict)  # vehicle → its transfer
    #: vehicle → (partner, mission type, count) of its last completed upload
    last_upload: dict[int, tuple[Partner, int, int]] = field(default_factory=dict)
    #: vehicle → partner → int mode (MISSION_*_INT) of its last mission message
    int_mode: dict[int, dict[Partner, bool]] = field(default_factory=dict)

    def uses_int(self, i: int, p: Partner) -> bool:
        return self.int_mode.get(i, {}).get(p, True)

    def set_int(self, i: int, p: Partner, on: bool) -> None:
        modes = self.int_mode.setdefault(i, {})
        modes.pop(p, None)
        modes[p] = on
        if len(modes) > PARTNER_MODES_KEPT:
            modes.pop(next(iter(modes)))  # the partner heard from longest ago

    def free_for(self, i: int, p: Partner) -> bool:
        """Vehicle i may start a transfer with p: none runs, or p's own, or a download
        whose items were all sent (which then ends)."""
        t = self.active.get(i)
        if t is None or t.partner == p or t.sent_all:
            self.active.pop(i, None)
            return True
        return False


# ----------------------------------------------------------------------------- replies


def _ack(s: Px4State, i: int, p: Partner, result: int, mission_type: int) -> Reply:
    """MISSION_ACK to p, counted by result."""
    s.count(f"mission ack {result}")
    msg = mav.MAVLink_mission_ack_message(*p.target, result, mission_type)
    return Reply(i, p.link, msg)


def _request(s: Px4State, i: int, t: Transfer) -> Reply:
    """Ask t's partner for item t.seq (MISSION_REQUEST_INT, or MISSION_REQUEST in float
    mode); the retry clock restarts."""
    book = s.transfers
    t.last_sent_s = book.now_s
    kind = (
        mav.MAVLink_mission_request_int_message
        if book.uses_int(i, t.partner)
        else mav.MAVLink_mission_request_message
    )
    return Reply(i, t.partner.link, kind(*t.partner.target, t.seq, t.mission_type))


def _item(s: Px4State, i: int, p: Partner, mission_type: int, seq: int, as_int: bool) -> Reply:
    """Stored item seq of a type to p, `current` set on the mission's current item."""
    item = s.missions.items(i, mission_type)[seq]
    current = int(mission_type == MISSION and seq == s.progress.current[i])
    return Reply(i, p.link, to_message(item.renumbered(seq), p.target, current, as_int))


def _addressed(s: Px4State, i: int, msg) -> bool:
    """A mission message for vehicle i (system 0 or its own; component 0, 1 or 190)."""
    ok = msg.target_system in (0, int(s.sysids[i])) and msg.target_component in TARGET_COMPONENTS
    if not ok:
        s.count("wrong target")
    return ok


def _busy(s: Px4State, i: int, p: Partner, mission_type: int, text: str) -> list[Reply]:
    """Another partner's transfer runs: PX4's STATUSTEXT (if any), MISSION_ACK DENIED."""
    if text:
        s.statustext(i, text, CRITICAL)
    return [_ack(s, i, p, mav.MAV_MISSION_DENIED, mission_type)]


# ----------------------------------------------------------------------------- upload


def on_count(s: Px4State, i: int, msg, link: object) -> list[Reply]:
    """MISSION_COUNT: start an upload (or clear the type, or refuse)."""
    if not _addressed(s, i, msg):
        return []
    book, p, kind = s.transfers, Partner.of(msg, link), int(msg.mission_type)
    if not book.free_for(i, p):
        return _busy(s, i, p, kind, "WPM: IGN MISSION_COUNT: Busy")
    if kind not in TYPES:
        return [_ack(s, i, p, mav.MAV_MISSION_INVALID, kind)]
    if msg.count > CAPACITY[kind]:
        return [_ack(s, i, p, mav.MAV_MISSION_NO_SPACE, kind)]
    if msg.count == 0:
        _clear(s, i, kind)
        return [_ack(s, i, p, mav.MAV_MISSION_ACCEPTED, kind)]
    t = Transfer(True, p, kind, int(msg.count), book.now_s, book.now_s)
    book.active[i] = t
    s.count("mission upload started")
    return [_request(s, i, t)]


def on_item(s: Px4State, i: int, msg, link: object) -> list[Reply]:
    """MISSION_ITEM / MISSION_ITEM_INT: the upload's next item, checked and stored."""
    if not _addressed(s, i, msg):
        return []
    book, p, kind, seq = s.transfers, Partner.of(msg, link), int(msg.mission_type), int(msg.seq)
    t = book.active.get(i)
    if t is not None and t.sent_all:
        del book.active[i]
        t = None
    if t is None:
        if book.last_upload.get(i) == (p, kind, seq + 1):  # the last item again: its ACK lost
            return [_ack(s, i, p, mav.MAV_MISSION_ACCEPTED, kind)]
        s.statustext(i, "IGN MISSION_ITEM: No transfer", CRITICAL)
        return [_ack(s, i, p, mav.MAV_MISSION_ERROR, kind)]
    if t.partner != p:
        return _busy(s, i, p, kind, "REJ. MIS ITEM: partner id mismatch")
    if not t.upload:
        s.statustext(i, "IGN MISSION_ITEM: Busy", CRITICAL)
        return [_ack(s, i, p, mav.MAV_MISSION_ERROR, kind)]
    book.set_int(i, p, is_int_message(msg))
    t.last_recv_s = book.now_s
    if kind != t.mission_type:
        return [_ack(s, i, p, mav.MAV_MISSION_ERROR, kind)]
    if seq != t.seq:
        if seq == t.seq - 1:  # the item just stored, again (a re-request crossed it)
            return []
        s.count("mission item out of sequence")
        return [_ack(s, i, p, mav.MAV_MISSION_INVALID_SEQUENCE, kind), _request(s, i, t)]
    result = check(msg, kind)
    if result != mav.MAV_MISSION_ACCEPTED:
        del book.active[i]
        s.statustext(i, "IGN MISSION_ITEM: Invalid item", CRITICAL)
        return [_ack(s, i, p, result, kind)]
    t.items.append(to_item(msg))
    t.seq += 1
    if t.seq < t.count:
        return [_request(s, i, t)]
    del book.active[i]
    s.missions.replace(i, kind, t.items)
    book.last_upload[i] = (p, kind, t.count)
    s.count("mission upload accepted")
    s.event(book.now_s, "mission_uploaded", i, mission_type=TYPE_NAMES[kind], count=t.count)
    return [_ack(s, i, p, mav.MAV_MISSION_ACCEPTED, kind)]


def _clear(s: Px4State, i: int, kind: int) -> None:
    """Vehicle i stores no item of this type (an upload of 0 items, MISSION_CLEAR_ALL)."""
    s.missions.clear(i, kind)
    book = s.transfers
    last = book.last_upload.get(i)
    if last is not None and last[1] == kind:
        del book.last_upload[i]
    s.event(book.now_s, "mission_cleared", i, mission_type=TYPE_NAMES[kind])


def on_clear_all(s: Px4State, i: int, msg, link: object) -> list[Reply]:
    """MISSION_CLEAR_ALL: clear one type, or all three (255)."""
    if not _addressed(s, i, msg):
        return []
    book, p, kind = s.transfers, Partner.of(msg, link), int(msg.mission_type)
    if not book.free_for(i, p):
        return _busy(s, i, p, kind, "WPM: IGN CLEAR CMD: Busy")
    if kind != TYPE_ALL and kind not in TYPES:
        return [_ack(s, i, p, mav.MAV_MISSION_INVALID, kind)]
    for each in TYPES if kind == TYPE_ALL else (kind,):
        _clear(s, i, each)
    return [_ack(s, i, p, mav.MAV_MISSION_ACCEPTED, kind)]


# ----------------------------------------------------------------------------- download


def on_request_list(s: Px4State, i: int, msg, link: object) -> list[Reply]:
    """MISSION_REQUEST_LIST: start a download, answered with MISSION_COUNT."""
    if not _addressed(s, i, msg):
        return []
    book, p, kind = s.transfers, Partner.of(msg, link), int(msg.mission_type)
    if not book.free_for(i, p):
        s.statustext(i, "Mission download request ignored, already active", INFO)
        return [_ack(s, i, p, mav.MAV_MISSION_DENIED, kind)]
    if kind not in TYPES:
        return [_ack(s, i, p, mav.MAV_MISSION_INVALID, kind)]
    count = s.missions.count(i, kind)
    book.active[i] = Transfer(False, p, kind, count, book.now_s, book.now_s)
    reply = mav.MAVLink_mission_count_message(*p.target, count, kind)
    return [Reply(i, link, reply)]


def on_request(s: Px4State, i: int, msg, link: object) -> list[Reply]:
    """MISSION_REQUEST / MISSION_REQUEST_INT: one item, MISSION_ITEM / MISSION_ITEM_INT."""
    if not _addressed(s, i, msg):
        return []
    book, p, kind, seq = s.transfers, Partner.of(msg, link), int(msg.mission_type), int(msg.seq)
    as_int = msg.get_type() == "MISSION_REQUEST_INT"
    book.set_int(i, p, as_int)
    t = book.active.get(i)
    if t is not None and not t.upload and t.partner == p:
        if kind != t.mission_type:  # PX4: ignored
            s.count("mission request of another type")
            return []
        t.last_recv_s = book.now_s
        if seq == t.seq and seq < t.count:
            t.seq += 1
        elif seq != t.seq - 1:  # neither the next item nor the last one again
            del book.active[i]
            s.statustext(i, "WPM: REJ. CMD: Req. WP was unexpected", CRITICAL)
            return [_ack(s, i, p, mav.MAV_MISSION_INVALID_SEQUENCE, kind)]
        return [_item(s, i, p, kind, seq, as_int)]
    if t is not None and t.upload and t.partner == p:  # its own upload runs
        return [_ack(s, i, p, mav.MAV_MISSION_ERROR, kind)]
    if t is not None and not t.sent_all:
        return _busy(s, i, p, kind, "WPM: REJ. CMD: partner id mismatch")
    if kind not in TYPES:
        return [_ack(s, i, p, mav.MAV_MISSION_INVALID, kind)]
    if seq >= s.missions.count(i, kind):
        return [_ack(s, i, p, mav.MAV_MISSION_INVALID_SEQUENCE, kind)]
    return [_item(s, i, p, kind, seq, as_int)]  # outside a download: a single-item read


def on_ack(s: Px4State, i: int, msg, link: object) -> list[Reply]:
    """MISSION_ACK of the partner: a download's end, or an upload cancelled / switched
    between int and float mode (UNSUPPORTED, as PX4)."""
    if not _addressed(s, i, msg):
        return []
    book, p = s.transfers, Partner.of(msg, link)
    t = book.active.get(i)
    if t is None or t.partner != p:
        return []
    t.last_recv_s = book.now_s
    if not t.upload:
        if int(msg.mission_type) == t.mission_type:
            del book.active[i]
            s.count("mission download done" if t.sent_all else "mission download ended")
        return []
    if msg.type == mav.MAV_MISSION_OPERATION_CANCELLED:
        del book.active[i]
        s.count("mission upload cancelled")
    elif msg.type == mav.MAV_MISSION_UNSUPPORTED:
        book.set_int(i, p, not book.uses_int(i, p))
        return [_request(s, i, t)]
    return []


# ----------------------------------------------------------------------------- time


def tick(s: Px4State, t_s: float) -> None:
    """Every step: re-ask an upload's item after RETRY_S, give a transfer up TIMEOUT_S
    after the partner's last message (STATUSTEXT "Operation timeout", MISSION_ACK
    OPERATION_CANCELLED; a download whose items were all sent ends quietly)."""
    book = s.transfers
    book.now_s = t_s
    for i, t in list(book.active.items()):
        if t_s - t.last_recv_s > TIMEOUT_S:
            del book.active[i]
            if t.sent_all:
                continue
            s.count("mission transfer timeout")
            s.statustext(i, "Operation timeout", CRITICAL)
            s.send_later(_ack(s, i, t.partner, mav.MAV_MISSION_OPERATION_CANCELLED, t.mission_type))
        elif t.upload and t_s - t.last_sent_s >= RETRY_S:
            s.count("mission item re-requested")
            s.send_later(_request(s, i, t))


#: mission protocol messages → handler (s, i, msg, link) -> replies
MISSION_SERVICES: dict[str, Handler] = {
    "MISSION_COUNT": on_count,
    "MISSION_ITEM": on_item,
    "MISSION_ITEM_INT": on_item,
    "MISSION_CLEAR_ALL": on_clear_all,
    "MISSION_REQUEST_LIST": on_request_list,
    "MISSION_REQUEST": on_request,
    "MISSION_REQUEST_INT": on_request,
    "MISSION_ACK": on_ack,
}
