"""The MAPs' onboard controllers: per-MAP knowledge, evaluated for all MAPs in one call.

MAP i knows only its own state from its vehicle's telemetry, the neighbour states and
user counts it received over the radio (entries older than `neighbor_timeout_s` are
ignored), the last cluster centres it received and its own user count. `ControllerBank`
holds that state for every MAP and runs its links: telemetry in and setpoints out
(`vehicle_link`), beacons in and out (`beacons`, stored as `Knowledge`), centres in
(`centers`), RXCOUNT reports (`reports`), companion heartbeats; what it refuses it
counts (`refusals`). The control law is `cosim.swarm.law.control_heard`, once per tick
over the heard lists of all MAPs that act.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from cosim.core.params import CONSENSUS_FIRST, Params
from cosim.mavlink.codec import FrameBatch, ParsedBatch, check_uint32, split_by_msgid
from cosim.mavlink.messages import (
    AUTOPILOT_COMPID,
    COMPANION_COMPID,
    COMPANION_HEARTBEAT,
    DEBUG_ARRAY,
    DEBUG_ARRAY_AT,
    HEARTBEAT,
    LOCAL_POSITION,
    LOCAL_POSITION_AT,
    SETPOINT,
    SETPOINT_AT,
    sysid_of,
)
from cosim.sim.agreement import within_range
from cosim.sim.beacons import (
    BEACON_CONTENT,
    BEACON_INVALID,
    BEACON_NAME10,
    BEACON_OK,
    BEACON_SENDER,
    beacon_consensus,
    beacon_fields,
    beacon_verdicts,
    count_beacon_refusals,
    pack_beacons,
    store_beacons,
    write_consensus,
)
from cosim.sim.centers import center_reasons, centers_carried, centers_fields
from cosim.sim.knowledge import (
    HEARD_SLOTS,
    LISTED_FROM_US,
    NEVER_US,
    Knowledge,
    KnowledgeTables,
    empty_knowledge,
    heard_room,
    heard_slot,
    knowledge_from_tables,
    knowledge_tables,
    widened,
)
from cosim.sim.refusals import BAD_CONTENT, LINKS, count_not_accepted, count_unexpected
from cosim.sim.reports import RxTally, rx_report_frames
from cosim.sim.vehicle_link import (
    SetpointHeader,
    pack_setpoints,
    setpoint_header,
    setpoint_time_ms,
    store_state_rows,
)
from cosim.swarm.consensus import ConsensusBank
from cosim.swarm.law import control_heard
from cosim.vehicles.transport import count_reasons

#: the names this module held before its split, still importable from here
__all__ = [
    "BAD_CONTENT", "BEACON_CONTENT", "BEACON_INVALID", "BEACON_OK", "BEACON_SENDER",
    "DEBUG_ARRAY", "HEARD_SLOTS", "LINKS", "LISTED_FROM_US", "NEVER_US", "ControllerBank",
    "Knowledge", "KnowledgeTables", "SetpointHeader", "beacon_fields", "beacon_verdicts",
    "centers_fields", "empty_knowledge", "heard_room", "heard_slot", "pack_beacons",
    "pack_setpoints", "store_beacons", "store_state_rows",
]  # fmt: skip


class ControllerBank:
    """Knowledge tables and control law of every MAP's onboard controller."""

    def __init__(self, params: Params, n: int) -> None:
        """Controllers of n MAPs that know nothing yet: no telemetry, beacons or centres."""
        self.params = params
        self.n = n
        self.timeout_us = round(params.neighbor_timeout_s * 1e6)
        self.period_s = params.control_s
        self.own_q = np.zeros(n, dtype=np.complex128)
        self.own_p = np.zeros(n, dtype=np.complex128)
        self.has_telemetry = np.zeros(n, dtype=bool)
        self.own_users = np.zeros(n)
        #: per MAP what it heard over the radio, only the MAPs it heard (`Knowledge`)
        self.known = empty_knowledge(n)
        self.centers = np.zeros((n, params.k), dtype=np.complex128)
        self.has_centers = np.zeros(n, dtype=bool)
        self.setpoint_seq = np.zeros(n, dtype=np.int64)
        self.beacon_seq = np.zeros(n, dtype=np.int64)
        self.heartbeats = np.zeros(n, dtype=np.int64)
        #: the beacons stored since the last RXCOUNT report
        self._rx = RxTally(n)
        self.sysids = sysid_of(np.arange(n)).astype(np.uint8)  # MAVLink system id per MAP
        #: frames refused, per link (`LINKS`) and machine reason (`stats["rejected"]`)
        self.rejected: dict[str, Counter[str]] = {link: Counter() for link in LINKS}
        self._header = setpoint_header(self.period_s, params.h)
        #: centers = "consensus": every MAP's consensus state (`use_consensus`), else None
        self.consensus: ConsensusBank | None = None

    def use_consensus(self, bank: ConsensusBank, mine: np.ndarray) -> None:
        """The MAPs agree on the centres themselves: those with this controller (`mine`)
        hold the shared start from the outset, put their running totals in their beacons
        and take their neighbours'."""
        self.consensus = bank
        self.hold_estimates(np.flatnonzero(mine))
        self.has_centers[:] = mine

    def hold_estimates(self, ids: np.ndarray) -> None:
        """MAPs ids take their consensus targets as the centres they fly to."""
        est = self.consensus.targets[ids]
        self.centers[ids] = est[:, :, 0] + 1j * est[:, :, 1]

    # ------------------------------------------------------------------ inputs

    def receive(self, batch: FrameBatch, link: np.ndarray) -> None:
        """Frames from the vehicles: telemetry and heartbeats; anything else is refused
        (counted)."""
        refused = self.rejected["controller"]
        for msgid, rows in split_by_msgid(batch):
            sub, sub_link = (batch, link) if rows is None else (batch.select(rows), link[rows])
            if msgid == LOCAL_POSITION.msg_id:
                parsed = LOCAL_POSITION.parse(sub)
                accepted = self.on_telemetry(parsed, sub_link)
                count_not_accepted(refused, sub, parsed, accepted, LOCAL_POSITION)
            elif msgid == HEARTBEAT.msg_id:
                parsed = HEARTBEAT.parse(sub)
                accepted = self.on_heartbeat(parsed, sub_link)
                count_not_accepted(refused, sub, parsed, accepted, HEARTBEAT)
            else:
                count_unexpected(refused, sub)

    def on_telemetry(self, parsed: ParsedBatch, link: np.ndarray) -> np.ndarray:
        """LOCAL_POSITION_NED from the vehicles on `link`: the MAPs' own state. Only the
        link's own autopilot is believed; returns which frames were."""
        return store_state_rows(
            parsed.valid, parsed.rows, parsed.payload_len, LOCAL_POSITION_AT,
            np.asarray(link, dtype=np.intp), self.own_q, self.own_p, self.has_telemetry,
            self.sysids, AUTOPILOT_COMPID,
        )  # fmt: skip

    def on_heartbeat(self, parsed: ParsedBatch, link: np.ndarray) -> np.ndarray:
        """Counts vehicle heartbeats (liveness of the vehicle link): valid ones from the
        link's own autopilot; returns which frames were."""
        link = np.asarray(link, dtype=np.intp)
        ours = (parsed.sysid == self.sysids[link]) & (parsed.compid == AUTOPILOT_COMPID)
        ok = parsed.valid & ours
        np.add.at(self.heartbeats, link[ok], 1)
        return ok

    def on_beacons(
        self, parsed: ParsedBatch, frame: np.ndarray, receiver: np.ndarray, t_us: int
    ) -> None:
        """Store delivered beacons (copy n: frame[n] reached MAP receiver[n]) in the
        receivers' knowledge, keyed by the MAP id each carries. Delivered copies of frames
        that are no beacon or not from the MAP they name are counted as refused (radio)."""
        frame = np.asarray(frame, dtype=np.intp)
        receiver = np.asarray(receiver, dtype=np.intp)
        self.known = widened(self.known, heard_room(self.known.count, receiver))
        sender_of, verdict = store_beacons(
            parsed.valid, parsed.rows, parsed.payload_len, DEBUG_ARRAY_AT, BEACON_NAME10,
            frame, receiver, self.known, t_us, COMPANION_COMPID,
        )  # fmt: skip
        stored = sender_of[frame] >= 0
        if stored.any():
            self._rx.add(receiver[stored], sender_of[frame[stored]])
            if self.consensus is not None:
                self._consensus_in(parsed, sender_of, frame[stored], receiver[stored], t_us)
        count_beacon_refusals(self.rejected["radio"], verdict, frame)

    def _consensus_in(self, parsed, sender_of, frame, receiver, t_us: int) -> None:
        """The running totals of the stored beacon copies that carry some, from MAPs the
        receiver counts as neighbours (within r of its own position), into the bank."""
        bank = self.consensus
        xy, epoch_no, totals = beacon_consensus(
            parsed.rows, parsed.payload_len, DEBUG_ARRAY_AT, sender_of, CONSENSUS_FIRST,
            bank.width,
        )  # fmt: skip
        own = self.own_q[receiver]
        near = within_range(np.column_stack([own.real, own.imag]), xy[frame], self.params.r)
        keep = near & (epoch_no[frame] >= 1)
        f, r = frame[keep], receiver[keep]
        epochs = epoch_no[f].astype(np.int64) - 1
        bank.receive(r, sender_of[f], epochs, totals[f], np.full(len(r), t_us))

    def load_knowledge(self, kq, kp, knu, heard_us) -> None:
        """Set every MAP's knowledge from L×L tables (row i: what MAP i heard of column j;
        heard_us ≤ NEVER_US: never heard), as tests write it by hand."""
        self.known = knowledge_from_tables(self.n, KnowledgeTables(kq, kp, knu, heard_us))

    def knowledge_tables(self) -> KnowledgeTables:
        """The listed knowledge as L×L tables (kq, kp, knu, heard_us; NEVER_US and zeros
        where not listed): for small swarms and tests."""
        return knowledge_tables(self.known)

    def rx_counts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(receiver, sender, count) of the beacons stored since the last report, sorted
        by receiver, then sender."""
        return self._rx.counts()

    def receive_centers(self, batch: FrameBatch, receivers: np.ndarray) -> None:
        """A CENTERS broadcast (one frame) that reached `receivers`: stored there if it is
        valid centres from the ground station, else each copy counted as refused."""
        parsed = DEBUG_ARRAY.parse(batch)
        reasons = center_reasons(batch, parsed, self.centers.shape[1])
        if reasons[0] == "":
            self.on_centers(parsed, receivers)
        else:
            count_reasons(self.rejected["ground"], reasons[:1], np.array([len(receivers)]))

    def receive_center_copies(self, batch: FrameBatch, receivers: np.ndarray) -> None:
        """Copies of CENTERS frames, frame k to MAP receivers[k] (damaged on the way in):
        each stored if still acceptable, else counted as refused."""
        parsed = DEBUG_ARRAY.parse(batch)
        reasons = center_reasons(batch, parsed, self.centers.shape[1])
        count_reasons(self.rejected["ground"], reasons)
        for k in np.flatnonzero(reasons == "").tolist():  # damage that left a good frame
            self.on_centers(DEBUG_ARRAY.parse(batch.select([k])), receivers[k : k + 1])

    def on_centers(self, parsed: ParsedBatch, receivers: np.ndarray) -> None:
        """Store the cluster centres of a CENTERS frame at the MAPs that received it."""
        centers = centers_carried(parsed)
        if centers is None:
            return
        self.centers[receivers, : len(centers)] = centers
        self.has_centers[receivers] = True

    # ------------------------------------------------------------------ outputs

    def beacons(self, ids: np.ndarray, t_us: int, consensus=None) -> FrameBatch:
        """Beacon frames of MAPs `ids` (their own telemetry state and user count; with
        `consensus` = (epochs, totals) of these MAPs, those too)."""
        frames = DEBUG_ARRAY.template_rows(len(ids))
        pack_beacons(
            frames, DEBUG_ARRAY_AT, np.asarray(ids, dtype=np.intp), self.own_q,
            self.own_p, self.own_users, int(t_us), BEACON_NAME10, self.sysids,
            self.beacon_seq, COMPANION_COMPID,
        )  # fmt: skip
        if consensus is not None:
            epochs, totals = consensus
            write_consensus(frames, DEBUG_ARRAY_AT, CONSENSUS_FIRST, epochs + 1.0, totals)
        return DEBUG_ARRAY.finish_rows(frames)

    def heartbeat(self, ids: np.ndarray) -> FrameBatch:
        """HEARTBEAT of the companion computers of MAPs ids (component 191)."""
        seq = self.setpoint_seq[ids] & 0xFF
        self.setpoint_seq[ids] += 1
        return HEARTBEAT.pack(
            COMPANION_HEARTBEAT, sysid=self.sysids[ids], compid=COMPANION_COMPID, seq=seq
        )

    def rx_reports(self, ids: np.ndarray, t_us: int) -> tuple[FrameBatch, np.ndarray]:
        """RXCOUNT reports of MAPs ids (ascending): beacons received per sender since the
        last report, and the receiving MAP of each frame (`reports`); the others keep
        their counts for a later report."""
        receiver, sender, counts = self._rx.take(ids)
        return rx_report_frames(ids, receiver, sender, counts, self.n, t_us)

    def ready(self, ids: np.ndarray) -> np.ndarray:
        """The MAPs among ids that can act: they have telemetry and centres."""
        return ids[self.has_telemetry[ids] & self.has_centers[ids]]

    def control(self, ids: np.ndarray, t_us: int) -> np.ndarray:
        """u (complex) of MAPs ids from their own knowledge — one compiled call.

        Every fresh entry but a MAP's own column is a neighbour candidate; only the heard
        lists are visited, and their expired entries dropped (t_us must not go back).
        """
        k = self.known
        centers = self.centers.view(np.float64).reshape(self.n, -1, 2)
        return control_heard(
            ids, k.cols, k.count, k.floor_us, k.heard_us, t_us - self.timeout_us, k.q, k.p,
            k.nu, self.own_q, self.own_p, centers, self.params.law_record,
        )  # fmt: skip

    def setpoints(self, ids: np.ndarray, u: np.ndarray, t_us: int) -> FrameBatch:
        """SET_POSITION_TARGET_LOCAL_NED frames carrying u (mapping in `vehicle_link`)."""
        t_ms = setpoint_time_ms(t_us, self.period_s)
        check_uint32("time_boot_ms", t_ms)
        frames = SETPOINT.template_rows(len(ids))
        pack_setpoints(
            frames, SETPOINT_AT, self._header, t_ms, self.own_q, self.own_p, u, ids,
            self.sysids, self.setpoint_seq,
        )  # fmt: skip
        return SETPOINT.finish_rows(frames)
