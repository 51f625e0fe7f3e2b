"""`cosim replay FILE.tlog`: the MAP topology timeline of a tlog, as a rerun recording.

Only the tlog is read, so it works for a simulator run and for real vehicles alike:

* The files: a run of more than 254 MAPs is logged as one tlog per MAVLink network;
  the siblings of the file given are found beside it and read as one log
  (`cosim.mavlink.tlog_networks.scan_networks`).
* What the log says at each sample time — positions, silent MAPs, beacons, RXCOUNT
  delivery, centres — is `cosim.observe.timeline`'s; a tlog without RXCOUNT reports
  (real vehicles) shows the beacons each MAP sent per second instead of delivery.
* Centres: the ground station's CENTERS frames. A run whose MAPs agree on the centres
  by consensus sends none (its beacons' running totals are not the MAPs' estimates), so
  its replay shows no centres and says so; a ground station that falls silent (a ground
  outage) is an event, and its last centres stay shown.
* Links: a_ij from the distance between the MAPs (`cosim.swarm.law.pair_strength` with
  the Table I parameters, or `--set r=…`), as in the run; the graph metrics likewise.

A damaged tlog replays what is valid: the scan (`cosim.mavlink.tlog.scan_tlog`) skips
records whose frame or timestamp fails its checks and resynchronises after them; what
was skipped is one warning line, an event at the start of the recording and one at each
sample whose period held damage, and counts in `replay`'s result.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cosim.core.params import Params
from cosim.mavlink.tlog import TlogDamage
from cosim.mavlink.tlog_networks import Records, TlogError, scan_networks
from cosim.observe.blueprint import Bounds
from cosim.observe.frame import MAP_ALIVE, MAP_FAILED, MAP_OVER_CAPACITY, Frame
from cosim.observe.recorder import TopologyRecorder
from cosim.observe.timeline import (
    LOST_MIN_S,
    LOST_PERIODS,
    ReplayError,
    Timeline,
    telemetry_timeline,
)
from cosim.observe.views import link_pairs
from cosim.swarm.metrics import graph_metrics, information_penetration, sparse_adjacency

LEGEND = """\
**MAPs** from their LOCAL_POSITION_NED telemetry (id = 254 · network + sysid − 1, altitude
−z): green alive · yellow over capacity (user count in its beacons > N_max) · grey silent
(failed or lost), left where it was last heard. **Links**: pairs with a_ij > 0 from the
distance between MAPs. **Magenta** c0…: the ground station's cluster centres (none with
consensus: the MAPs' own estimates are not in the tlog). A tlog has no
MSDs and no receiver-side radio records: hover a MAP for its users and the beacons it sent
per second.
"""
SERIES = ("info_penetration", "fiedler", "alive_maps", "components", "beacons_per_s")


# ---------------------------------------------------------------- frames and the recording


def frames(tl: Timeline, params: Params) -> list[Frame]:
    """One recording frame per sample time."""
    out, prev_lost = [], np.zeros(len(tl.maps), dtype=bool)
    ids = tl.maps
    for s, t in enumerate(tl.times_s.tolist()):
        rows = np.flatnonzero(tl.seen[:, s])
        lost = tl.lost[rows, s]
        users = tl.users[rows, s]
        cls = np.where(
            lost, MAP_FAILED, np.where(users > params.n_max, MAP_OVER_CAPACITY, MAP_ALIVE)
        )
        xy = tl.xy[rows, s]
        i, j, a = link_pairs(xy, ~lost, params)
        metrics = _graph_metrics(xy[~lost], params)
        metrics["beacons_per_s"] = float(tl.beacons_per_s[:, s].sum())
        now_lost = np.zeros_like(prev_lost)
        now_lost[rows] = lost
        out.append(
            Frame(
                t_s=t,
                maps_xy=xy,
                map_class=cls,
                map_ids=ids[rows],
                map_values={"users": users, "beacons_per_s": tl.beacons_per_s[rows, s]},
                link_i=i,
                link_j=j,
                strength=a,
                centers_xy=tl.centers[s],
                metrics=metrics,
                events=_silence_events(t, ids, prev_lost, now_lost),
                maps_z=tl.z[rows, s],
                delivery=None if tl.delivery is None else tl.delivery.ratio(s, rows[i], rows[j]),
            )
        )
        prev_lost = now_lost
    return out


def _graph_metrics(alive_xy: np.ndarray, params: Params) -> dict[str, float]:
    """The MAP graph's series of one sample, from the positions of the MAPs alive."""
    A = sparse_adjacency(alive_xy, params)
    comps, lam2, _ = graph_metrics(A)
    return {
        "alive_maps": float(len(alive_xy)),
        "components": float(comps),
        "fiedler": lam2,
        "info_penetration": information_penetration(A, params.tau),
    }


def _silence_events(
    t: float, ids: np.ndarray, before: np.ndarray, now: np.ndarray
) -> list[tuple[float, str, str]]:
    """MAPs that fell silent or spoke again at this sample."""
    out = []
    gone, back = np.flatnonzero(now & ~before), np.flatnonzero(before & ~now)
    if len(gone):
        out.append(
            (
                t,
                "WARN",
                f"telemetry lost: {len(gone)} MAP(s) silent, shown as failed: "
                + ", ".join(str(int(ids[g])) for g in gone),
            )
        )
    if len(back):
        out.append(
            (t, "INFO", "telemetry back: MAP(s) " + ", ".join(str(int(ids[g])) for g in back))
        )
    return out


def _mark_damage(
    fr: list[Frame], name: str, damage: TlogDamage, shift_us: int, period_s: float
) -> None:
    """Events of a damaged tlog: a summary at the start, and one at each sample whose
    period held skipped bytes (where the damage is)."""
    if not damage.spans:
        return
    t_s = (damage.span_t_us - shift_us) / 1e6
    summary = (
        f"{name} is {damage.describe()}, between t = {t_s.min():.2f} s and {t_s.max():.2f} s; "
        "the records that check are replayed"
    )
    fr[0].events.insert(1, (0.0, "WARN", summary))
    at = np.clip(np.ceil(t_s / period_s - 1e-9).astype(np.int64), 0, len(fr) - 1)
    for s in np.unique(at).tolist():
        mine = at == s
        text = (
            f"damaged tlog: {int(damage.span_len[mine].sum())} bytes skipped in "
            f"{int(mine.sum())} place(s) since the previous sample"
        )
        fr[s].events.append((fr[s].t_s, "WARN", text))


def _mark_centers(fr: list[Frame], tl: Timeline) -> None:
    """Events about the centres: none in the tlog (at the start), or the ground station
    silent for `LOST_PERIODS` of its CENTERS period (at the first sample past that)."""
    t = np.unique(tl.centers_t_s)
    if len(t) == 0:
        text = (
            "no CENTERS frames in this tlog (no ground station: the MAPs agree on the "
            "centres by consensus, and their estimates are not logged): no centres shown"
        )
        fr[0].events.append((fr[0].t_s, "INFO", text))
        return
    period = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    silent_s = float(t[-1]) + max(LOST_PERIODS * period, LOST_MIN_S)
    at = np.searchsorted(tl.times_s, silent_s - 1e-9)
    if at >= len(fr):
        return
    text = (
        f"ground station silent: no CENTERS frame since t = {t[-1]:.2f} s; the centres "
        "shown stay its last ones (the MAPs keep them)"
    )
    fr[at].events.append((fr[at].t_s, "WARN", text))


def replay_params(overrides: list[str]) -> Params:
    """Table I parameters with `--set` overrides (scenario errors are one line)."""
    from cosim.scenarios import load  # the scenario loader sits beside the package

    return load("paper", overrides).params


def _intro(name: str, tl: Timeline, rec: Records, files: list[Path]) -> str:
    """The recording's first event: what was read and how."""
    networks = (
        f"{len(files)} MAVLink networks ({', '.join(f.name for f in files)}; MAP id = "
        "254 · network + sysid − 1)"
        if len(files) > 1
        else f"sysid {tl.sysids.min()}–{tl.sysids.max()}"
    )
    return (
        f"replay of {name}: {len(tl.maps)} MAPs ({networks}), {len(rec.t_us)} frames; links "
        "from distance; "
        + (
            "delivery from the receivers' RXCOUNT reports"
            if tl.delivery is not None
            else "no RXCOUNT reports in this tlog, so no per-link delivery (beacon rate per "
            "MAP shown instead)"
        )
    )


def replay(
    tlog: Path | Sequence[Path],
    rrd: Path | None,
    spawn: bool = False,
    sample_period_s: float = 0.1,
    overrides: list[str] | None = None,
) -> dict[str, float]:
    """Rebuild the topology timeline of `tlog` (with its sibling network tlogs, or of
    several tlogs of one run) into a recording; returns a few counts."""
    paths = [tlog] if isinstance(tlog, Path) else list(tlog)
    params = replay_params(list(overrides or []))
    try:
        rec, scans = scan_networks(paths)
    except TlogError as exc:
        raise ReplayError(str(exc)) from None
    files = [path for path, _ in scans.values()]
    first_us = int(rec.t_us.min())
    tl = telemetry_timeline(rec, sample_period_s)
    fr = frames(tl, params)
    fr[0].events.insert(0, (0.0, "INFO", _intro(paths[0].name, tl, rec, files)))
    _mark_centers(fr, tl)
    shift_us = first_us - int(rec.t_us.min())  # as telemetry_timeline shifted the stamps
    for path, damage in scans.values():
        _mark_damage(fr, path.name, damage, shift_us, sample_period_s)
    seen = tl.xy[tl.seen]
    _record(fr, params, rrd, spawn, paths[0].name, (seen.min(axis=0), seen.max(axis=0)))
    return {
        "maps": len(tl.maps),
        "networks": len(files),
        "samples": len(fr),
        "duration_s": float(tl.times_s[-1]),
        "frames": len(rec.t_us),
        **rec.damage.counts(),
    }


def _record(
    fr: list[Frame], params: Params, rrd: Path | None, spawn: bool, name: str, bounds: Bounds
) -> None:
    """Write the frames of the replay of `name` to the recording (closed also on error)."""
    recorder = TopologyRecorder(
        params,
        rrd,
        spawn=spawn,
        series=SERIES,
        title=f"replay of {name}",
        flush_every=100,
        bounds=bounds,
        legend=LEGEND,
        msds=False,
    )
    try:
        for f in fr:
            recorder.add(f)
    finally:
        recorder.close()
