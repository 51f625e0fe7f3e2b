"""The event log of a live recording: run events as one line each, when their time comes.

`event_text` words one run event (failure, jamming, ground outage, takeover, refusal, …); `EventLog`
hands out, at each sample, the events due by then (refusals summed per sample, as a
swarm may refuse a setpoint per vehicle per tick) and the partitions and merges of the
MAP graph since the previous sample.
"""

from __future__ import annotations

import math

from cosim.core.types import Snapshot

Line = tuple[float, str, str]  # (t_s, level, text)
SLACK_S = 1e-9  # an event stamped this much after the sample is still due at it


def _breach(e: dict, maps: str) -> tuple[str, str]:
    where = f"({e.get('north_m', math.nan):g}, {e.get('east_m', math.nan):g}) m"
    by, action = e.get("by", "?"), e.get("action", "?")
    return "WARN", f"geofence breach: MAP {maps} at {where}, flown by its {by}: {action}"


#: the mission events of served vehicles (`cosim.vehicles.px4`): kind → (level, line)
MISSION_KINDS = {
    "mission_uploaded": lambda e, maps: (
        "INFO",
        f"{e.get('mission_type', 'mission')} uploaded: MAP {maps}, {e.get('count')} items",
    ),
    "mission_finished": lambda e, maps: ("INFO", f"mission finished: MAP {maps}"),
    "geofence_breach": _breach,
}


def event_text(e: dict) -> tuple[str, str]:
    """(level, one line) of a run event."""
    kind = e.get("kind", "")
    if kind == "failure":
        maps = e.get("maps", [])
        ids = ", ".join(str(m) for m in maps)
        return "WARN", f"failure: {len(maps)} MAP(s) down: {ids}"
    if kind == "jamming_start":
        (x, y), r = e.get("center_m", (0, 0)), e.get("radius_m", math.nan)
        return "WARN", f"jamming starts: disk at ({x:g}, {y:g}) m, radius {r:g} m"
    if kind == "jamming_end":
        x, y = e.get("center_m", (0, 0))
        return "INFO", f"jamming ends: disk at ({x:g}, {y:g}) m"
    if kind == "ground_outage":
        return "WARN", (
            "ground station lost: no more cluster centres from the ground; the MAPs keep "
            "the last ones they heard"
        )
    maps = ", ".join(str(m) for m in e.get("maps", []))
    if kind == "takeover":
        by = "its mission" if e.get("by") == "mission" else "a MAVLink client"
        return "WARN", f"takeover: MAP {maps} flown by {by}"
    if kind == "handback":
        return "INFO", f"handback: MAP {maps} back to its {e.get('to', 'controller')}"
    if kind == "mode":
        return "INFO", f"mode: MAP {maps} now {e.get('mode', '?')}"
    if kind in ("armed", "disarmed"):
        return "INFO", f"{kind}: MAP {maps}" + (f" ({e['reason']})" if "reason" in e else "")
    if kind in MISSION_KINDS:
        return MISSION_KINDS[kind](e, maps)
    if kind == "refused":
        n = len(e.get("vehicles", []))
        return "ERROR", f"{n} setpoint(s) refused: {e.get('reason', '?')}"
    return "INFO", f"{kind}: {e}"


def refusal_lines(t_s: float, refusals: list[dict]) -> list[Line]:
    """One line per refusal reason: setpoints refused and by how many vehicles."""
    vehicles: dict[str, set[int]] = {}
    counts: dict[str, int] = {}
    for e in refusals:
        reason = e.get("reason", "?")
        vehicles.setdefault(reason, set()).update(e.get("vehicles", []))
        counts[reason] = counts.get(reason, 0) + len(e.get("vehicles", []))
    return [
        (t_s, "ERROR", f"{counts[r]} setpoint(s) refused by {len(v)} vehicle(s): {r}")
        for r, v in vehicles.items()
    ]


class EventLog:
    """The lines of a run's event log, sample by sample (a start line at the first)."""

    def __init__(self, title: str) -> None:
        self.title = title
        self._seen = 0  # run events read from the snapshots so far
        self._pending: list[dict] = []  # read, but stamped after the latest sample
        self._components: int | None = None

    def lines(self, snap: Snapshot) -> list[Line]:
        """Run events due by this sample (refusals summed per sample), graph splits/merges."""
        t = snap.t_s
        out: list[Line] = []
        if self._components is None:
            out.append((t, "INFO", f"start: {self.title}".rstrip(": ")))
        self._pending.extend(snap.events[self._seen :])
        self._seen = len(snap.events)
        due = [e for e in self._pending if e["t_s"] <= t + SLACK_S]
        self._pending = [e for e in self._pending if e["t_s"] > t + SLACK_S]
        out += [(float(e["t_s"]), *event_text(e)) for e in due if e["kind"] != "refused"]
        out += refusal_lines(t, [e for e in due if e["kind"] == "refused"])
        out += self._graph_change(t, snap.sample.components, snap.sample.alive_maps)
        return out

    def _graph_change(self, t: float, comps: int, alive: int) -> list[Line]:
        """A partition or merge of the MAP graph since the previous sample."""
        prev, self._components = self._components, comps
        if prev is None:
            return [(t, "INFO", f"MAP graph starts in {comps} components")] if comps > 1 else []
        if comps > prev:
            text = f"partition: MAP graph split into {comps} components (was {prev}; "
            return [(t, "WARN", text + f"{alive} MAPs alive)")]
        if comps < prev:
            return [(t, "INFO", f"merge: MAP graph now {comps} component(s) (was {prev})")]
        return []
