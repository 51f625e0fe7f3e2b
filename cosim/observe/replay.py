"""`cosim replay FILE.tlog`: the MAP topology timeline of a tlog, as a rerun recording.

Only the tlog is read, so it works for a simulator run and for real vehicles alike:

* The files: a run of more than 254 MAPs is logged as one tlog per MAVLink network
  (`cosim.mavlink.tlog`: run.tlog, run.net1.tlog, …); the siblings of the file given are
  found beside it and read as one log. A MAP is (network, system id): MAP id =
  `map_index(network, sysid)` = 254 · network + sysid − 1 (for one file: sysid − 1).
  The ground station's frames, in every file, are read from the first one only.
* MAP positions: LOCAL_POSITION_NED of each system (component 1 if present), the last
  one at or before each sample time; altitude from −z.
* A MAP whose telemetry has been silent for `LOST_PERIODS` of its own median period
  (at least `LOST_MIN_S`) is shown as failed at its last place, and comes back if it
  speaks again.
* Links: a_ij from the distance between the MAPs (`cosim.swarm.law.pair_strength` with
  the Table I parameters, or `--set r=…`), as in the run.
* Delivery: each beacon is on the air once; who heard it comes from the receivers'
  RXCOUNT reports (DEBUG_FLOAT_ARRAY, once a second: beacons heard per sender), which
  our runs write into every tlog. Per link: heard / sent over each end's latest report
  window (`LinkDelivery`). A tlog without them (real vehicles) shows the beacons each
  MAP sent per second instead. Also shown: the user count each beacon carries (over
  capacity when > N_max).
* Cluster centres: the ground station's CENTERS frames.

Timestamps are the tlog's own (simulated time for our runs); a log stamped in Unix
time is shifted to start at 0.

A damaged tlog replays what is valid: the scan (`cosim.mavlink.tlog.scan_tlog`) skips
records whose frame or timestamp fails its checks and resynchronises after them; what
was skipped is one warning line, an event at the start of the recording and one at each
sample whose period held damage, and counts in `replay`'s result.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.core.params import Params
from cosim.mavlink.codec import BatchCodec, FrameBatch
from cosim.mavlink.messages import (
    AUTOPILOT_COMPID,
    BEACON_NAME,
    CENTERS_NAME,
    DEBUG_ARRAY,
    GCS_SYSID,
    LOCAL_POSITION,
    RX_NAME,
    map_index,
    network_of,
    sysid_of,
)
from cosim.mavlink.tlog import TlogDamage, network_of_path, network_paths, scan_tlog
from cosim.mavlink.wire import MAGIC_V2
from cosim.observe.record import MAP_ALIVE, MAP_FAILED, MAP_OVER_CAPACITY, Frame, TopologyRecorder
from cosim.observe.views import link_pairs
from cosim.swarm.metrics import graph_metrics, information_penetration, sparse_adjacency

log = logging.getLogger(__name__)

LOST_PERIODS = 5.0
LOST_MIN_S = 0.05
KEY_SHIFT = np.int64(1) << np.int64(42)  # (group, µs) sort keys: times below ~50 days
PARSE_ROWS = 1 << 15  # frames parsed per batch (the gather's index is 8 B per byte)
WALL_CLOCK_US = 1 << 41  # a log whose first stamp is later than this is in Unix time
LEGEND = """\
**MAPs** from their LOCAL_POSITION_NED telemetry (id = 254 · network + sysid − 1, altitude
−z): green alive · yellow over capacity (user count in its beacons > N_max) · grey silent
(failed or lost), left where it was last heard. **Links**: pairs with a_ij > 0 from the
distance between MAPs. **Magenta** c0…: the ground station's cluster centres. A tlog has no
MSDs and no receiver-side radio records: hover a MAP for its users and the beacons it sent
per second.
"""
SERIES = ("info_penetration", "fiedler", "alive_maps", "components", "beacons_per_s")


class ReplayError(ValueError):
    """A tlog that cannot be replayed; the message is one line for the user."""


# ---------------------------------------------------------------- reading the tlog


@dataclass
class Records:
    """Where every whole record of a tlog is: stamp, frame start and length, header ids."""

    data: np.ndarray  # the file as uint8
    t_us: np.ndarray
    start: np.ndarray
    length: np.ndarray
    damage: TlogDamage = field(default_factory=TlogDamage.none)  # what the scan skipped
    network: np.ndarray | None = None  # MAVLink network of each record (None: all 0)

    def __post_init__(self) -> None:
        if self.network is None:
            self.network = np.zeros(len(self.t_us), dtype=np.int64)

    def header(self, v2_offset: int, v1_offset: int) -> np.ndarray:
        """One header byte of every frame (offsets differ between MAVLink 2 and 1)."""
        v2 = self.data[self.start] == MAGIC_V2
        return np.where(v2, self.data[self.start + v2_offset], self.data[self.start + v1_offset])

    def msgid(self) -> np.ndarray:
        d, s = self.data, self.start
        v2 = d[s] == MAGIC_V2
        ext = (
            d[s + 7].astype(np.int64)
            | (d[s + 8].astype(np.int64) << 8)
            | (d[s + 9].astype(np.int64) << 16)
        )
        return np.where(v2, ext, d[s + 5].astype(np.int64))

    def batch(self, rows: np.ndarray) -> FrameBatch:
        """The frames of `rows` as one batch for the vectorised codec."""
        starts, lengths = self.start[rows], self.length[rows]
        offsets = np.r_[0, np.cumsum(lengths)]
        idx = np.repeat(starts - offsets[:-1], lengths) + np.arange(offsets[-1])
        return FrameBatch(self.data[idx], offsets)


def scan(path: Path) -> Records:
    """The records of a tlog that check (`cosim.mavlink.tlog.scan_tlog`: resynchronises
    past damage); one warning line says what a damaged file lost."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ReplayError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    return _scan_bytes(path, np.frombuffer(raw, dtype=np.uint8))


def _scan_bytes(path: Path, raw: np.ndarray) -> Records:
    """`scan` of a tlog's bytes already read (`raw` is used in place, not copied)."""
    found = scan_tlog(raw)
    if not len(found.t_us):
        raise ReplayError(f"{path}: not a tlog (no MAVLink frame after an 8-byte timestamp)")
    if found.damage.spans:
        log.warning(
            "%s: %s; replaying the %d records that check",
            path,
            found.damage.describe(),
            len(found.t_us),
        )
    return Records(found.data, found.t_us, found.start, found.length, found.damage)


def read_files(paths: Sequence[Path]) -> tuple[np.ndarray, list[int], list[int]]:
    """The bytes of several files in one buffer, file after file, and (offset, length)
    of each: a run's tlogs are held once (no per-file copy to concatenate). A file still
    being written is read as far as it was when this started."""
    try:
        sizes = [path.stat().st_size for path in paths]
    except OSError as exc:
        raise ReplayError(f"{exc.filename}: cannot be read: {exc.strerror or exc}") from None
    buf = np.empty(sum(sizes), dtype=np.uint8)
    offsets = np.cumsum([0, *sizes])[:-1].tolist()
    lengths = []
    for path, at, size in zip(paths, offsets, sizes, strict=True):
        try:
            with path.open("rb") as f:
                lengths.append(f.readinto(memoryview(buf)[at : at + size]))
        except OSError as exc:
            raise ReplayError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    return buf, offsets, lengths


def network_files(paths: Sequence[Path]) -> dict[int, Path]:
    """{network: tlog} of a run: each path given with the sibling network tlogs beside it
    (`cosim.mavlink.tlog.network_paths`); a sibling named on its own is its network only."""
    found: dict[int, Path] = {}
    for path in paths:
        g = network_of_path(path)
        for net, file in (network_paths(path) if g == 0 else {g: path}).items():
            if found.setdefault(net, file).resolve() != file.resolve():
                raise ReplayError(f"network {net} twice: {found[net]} and {file}")
    return dict(sorted(found.items()))


def merge(parts: list[Records], networks: list[int], data: np.ndarray, base: list[int]) -> Records:
    """The records of several network tlogs as one log (file after file, each record
    keeping its network), in `data`, the buffer whose bytes from `base[k]` on are part
    k's (`read_files`). The ground station's frames, which every file holds, are kept
    from the first file only. The parts' per-record arrays are released as they merge."""
    keep = [np.ones(len(parts[0].t_us), dtype=bool)]
    keep += [r.header(5, 3) != GCS_SYSID for r in parts[1:]]
    counts = [int(k.sum()) for k in keep]

    def column(name: str, shift: list[int]) -> np.ndarray:
        """One per-record column of every part, then dropped from the parts (one copy of
        a column at a time, not two of every one)."""
        out = np.concatenate(
            [getattr(r, name)[k] + b for r, k, b in zip(parts, keep, shift, strict=True)]
        )
        for r in parts:
            setattr(r, name, None)
        return out

    zero = [0] * len(parts)
    return Records(
        data,
        column("t_us", zero),
        column("start", base),
        column("length", zero),
        _combined(list(zip(base, [r.damage for r in parts], strict=True))),
        np.repeat(np.asarray(networks, dtype=np.int64), counts),
    )


def _combined(parts: list[tuple[int, TlogDamage]]) -> TlogDamage:
    """The damage of files laid end to end (byte offset of each, its damage)."""
    if len(parts) == 1:
        return parts[0][1]
    d = [dmg for _, dmg in parts]
    return TlogDamage(
        sum(x.skipped_bytes for x in d),
        sum(x.skipped_records for x in d),
        sum(x.bad_stamps for x in d),
        sum(x.unchecked for x in d),
        np.concatenate([x.span_start + b for b, x in parts]),
        np.concatenate([x.span_len for x in d]),
        np.concatenate([x.span_t_us for x in d]),
    )


def scan_networks(
    paths: Sequence[Path],
) -> tuple[Records, dict[int, tuple[Path, TlogDamage]]]:
    """The records of a run's network tlogs as one log (`merge`), and each file's damage."""
    files = network_files(paths)
    data, base, lengths = read_files(list(files.values()))
    parts = [
        _scan_bytes(path, data[at : at + size])
        for path, at, size in zip(files.values(), base, lengths, strict=True)
    ]
    damage = {g: (path, r.damage) for (g, path), r in zip(files.items(), parts, strict=True)}
    if len(parts) == 1:
        parts[0].network = np.full(len(parts[0].t_us), next(iter(files)), dtype=np.int64)
        return parts[0], damage
    return merge(parts, list(files), data, base), damage


def _parse_v1(rec: Records, rows: np.ndarray, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Fields of MAVLink 1 frames, one by one with pymavlink (rare: real-vehicle logs)."""
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    out: dict[str, list] = {k: [] for k in (*names, "row", "sysid", "compid")}
    for r in rows.tolist():
        frame = rec.data[rec.start[r] : rec.start[r] + rec.length[r]].tobytes()
        try:
            msgs = parser.parse_buffer(frame) or []
        except mav.MAVError:
            continue
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            for k in names:
                out[k].append(getattr(m, k))
            out["row"].append(r)
            out["sysid"].append(m.get_srcSystem())
            out["compid"].append(m.get_srcComponent())
    return {k: np.array(v) for k, v in out.items()}


def _parse_v2(
    rec: Records, rows: np.ndarray, codec: BatchCodec, names: tuple[str, ...]
) -> dict[str, np.ndarray]:
    """Fields, row, sysid and compid of the valid MAVLink 2 frames among `rows`."""
    parsed = codec.parse(rec.batch(rows))
    ok = parsed.valid
    part = {k: np.asarray(parsed.fields[k])[ok] for k in names}
    part.update(
        row=rows[ok], sysid=np.asarray(parsed.sysid)[ok], compid=np.asarray(parsed.compid)[ok]
    )
    return part


def _parse(
    rec: Records, msgid: np.ndarray, codec: BatchCodec, wanted: int, names: tuple[str, ...]
) -> dict[str, np.ndarray]:
    """Valid frames of one message: the named fields plus t_us, network, sysid and compid."""
    rows = np.flatnonzero(msgid == wanted)
    v2 = rec.data[rec.start[rows]] == MAGIC_V2
    parts = []
    r2 = rows[v2]
    for lo in range(0, len(r2), PARSE_ROWS):  # bounded gathers: 8 B of index per byte
        parts.append(_parse_v2(rec, r2[lo : lo + PARSE_ROWS], codec, names))
    if (~v2).any():
        parts.append(_parse_v1(rec, rows[~v2], names))
    if not parts:
        return {k: np.empty(0) for k in (*names, "t_us", "network", "sysid", "compid")}
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    order = np.argsort(out["row"], kind="stable")
    out = {k: v[order] for k, v in out.items()}
    row = out.pop("row").astype(np.intp)
    out["t_us"], out["network"] = rec.t_us[row], rec.network[row]
    return out


# ---------------------------------------------------------------- timelines


def latest_index(keys: np.ndarray, groups: np.ndarray, t_us: np.ndarray) -> np.ndarray:
    """For sorted (group, time) keys: index of the last record ≤ t per (group, t), or −1."""
    q = groups[:, None].astype(np.int64) * KEY_SHIFT + t_us[None, :]
    idx = np.searchsorted(keys, q, side="right") - 1
    owner = keys[np.maximum(idx, 0)] // KEY_SHIFT
    return np.where((idx >= 0) & (owner == groups[:, None]), idx, -1)


def _group_keys(group: np.ndarray, t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sort order, sorted keys) of records by (group, time)."""
    keys = group.astype(np.int64) * KEY_SHIFT + t_us
    order = np.argsort(keys, kind="stable")
    return order, keys[order]


@dataclass
class Timeline:
    """What the tlog says at every sample time (arrays are maps × samples)."""

    times_s: np.ndarray
    maps: np.ndarray  # MAP id of each row (`map_index` of its network and system id)
    xy: np.ndarray  # n×S×2 (NaN before first seen)
    z: np.ndarray  # n×S altitude
    seen: np.ndarray  # n×S: spoke at or before t
    lost: np.ndarray  # n×S: silent too long
    users: np.ndarray  # n×S: user count of the last beacon (−1 if none)
    beacons_per_s: np.ndarray  # n×S over the last sample period
    centers: list[np.ndarray]  # per sample, K×2
    delivery: LinkDelivery | None = None  # from RXCOUNT reports, when the tlog has them

    @property
    def sysids(self) -> np.ndarray:
        """The MAVLink system id of each row (within its network)."""
        return sysid_of(self.maps)

    @property
    def networks(self) -> np.ndarray:
        """The MAVLink network of each row."""
        return network_of(self.maps)


@dataclass
class LinkDelivery:
    """Measured beacon delivery per link, from the receivers' RXCOUNT reports.

    A report of receiver r at t covers (previous report of r, t]: it lists how many
    beacons r heard from each sender; the beacons each sender put on the air in that
    window come from the BEACON frames. Delivery of a link at a sample time uses each
    end's latest report: (heard i←j + heard j←i) / (sent by j + sent by i).

    Sparse, so that 10 000 MAPs fit: reports are numbered by (receiver, time); what was
    heard is one sorted key per (report, sender) pair heard, and what was sent is counted
    from the sorted beacon stamps only for the pairs asked for (`heard`, `sent`).
    """

    at: np.ndarray  # n×S: index of each receiver's latest report at each sample (−1: none)
    window_us: np.ndarray  # R×2: (previous report, this report] of each report's receiver
    heard_key: np.ndarray  # sorted report · n + sender row, one per pair with beacons heard
    heard_count: np.ndarray  # beacons heard of each pair of `heard_key`
    beacon_key: np.ndarray  # sorted sender row · KEY_SHIFT + µs of every beacon
    n: int  # MAPs (rows)

    @staticmethod
    def from_reports(
        dbg: dict[str, np.ndarray], maps: np.ndarray, grid_us: np.ndarray
    ) -> LinkDelivery | None:
        """From the RXCOUNT frames (array_id: the receiving MAP id, data: (sender MAP id,
        count) pairs) of the MAPs `maps`; None if the tlog has none."""
        names = np.asarray(dbg["name"]).astype(bytes) if len(dbg["t_us"]) else np.array([])
        is_rx = names == RX_NAME
        if not is_rx.any():
            return None
        n = len(maps)
        owner, known = _rows_of(maps, dbg["array_id"][is_rx])
        t_rx, data = dbg["t_us"][is_rx].astype(np.int64), np.asarray(dbg["data"])[is_rx]
        # one report per (receiver, time) — a receiver's report may span several frames
        keys, report_of = np.unique(owner[known] * KEY_SHIFT + t_rx[known], return_inverse=True)
        r_owner, r_time = keys // KEY_SHIFT, keys % KEY_SHIFT
        first = np.r_[True, r_owner[1:] != r_owner[:-1]]
        window = np.stack([np.where(first, 0, np.r_[0, r_time[:-1]]), r_time], axis=1)
        heard_key, heard_count = _heard_pairs(report_of, data[known], maps)
        sender, t = _beacon_stamps(dbg, maps)
        at = latest_index(keys, np.arange(n), grid_us)
        return LinkDelivery(at, window, heard_key, heard_count, _group_keys(sender, t)[1], n)

    @property
    def reports(self) -> int:
        """How many reports (receiver, time) there are."""
        return len(self.window_us)

    def heard(self, k: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Beacons report k's receiver heard from MAP row j (arrays broadcast together)."""
        key = np.asarray(k, dtype=np.int64) * self.n + np.asarray(j, dtype=np.int64)
        if not len(self.heard_key):
            return np.zeros(key.shape)
        pos = np.searchsorted(self.heard_key, key).clip(0, len(self.heard_key) - 1)
        return np.where(self.heard_key[pos] == key, self.heard_count[pos], 0.0)

    def sent(self, k: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Beacons MAP row j put on the air in report k's window (arrays broadcast)."""
        k = np.asarray(k, dtype=np.int64)
        base = np.asarray(j, dtype=np.int64) * KEY_SHIFT
        lo, hi = self.window_us[k, 0], self.window_us[k, 1]
        found = np.searchsorted(self.beacon_key, base + hi, side="right")
        return (found - np.searchsorted(self.beacon_key, base + lo, side="right")).astype(float)

    def ratio(self, s: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Delivery of the links (i, j) (MAP rows) at sample s; NaN where unknown."""
        ki, kj = self.at[i, s], self.at[j, s]
        known = (ki >= 0) & (kj >= 0)
        if not known.any():
            return np.full(len(ki), np.nan)
        ki, kj = np.maximum(ki, 0), np.maximum(kj, 0)
        got = self.heard(ki, j) + self.heard(kj, i)
        sent = self.sent(ki, j) + self.sent(kj, i)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(known & (sent > 0), got / sent, np.nan)


def _heard_pairs(
    report_of: np.ndarray, data: np.ndarray, maps: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(sorted report · n + sender row, beacons heard) of the (sender, count) pairs of
    RXCOUNT frames (frame f belongs to report `report_of[f]`), summed per pair."""
    snd, cnt = data[:, 0::2].astype(np.int64), data[:, 1::2]
    ok = cnt > 0
    cols, known = _rows_of(maps, snd[ok])
    rows = np.repeat(report_of, ok.sum(axis=1))[known]
    keys, pair = np.unique(rows * len(maps) + cols[known], return_inverse=True)
    return keys, np.bincount(pair, weights=cnt[ok][known], minlength=len(keys))


def _rows_of(maps: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(row in the sorted `maps`, whether it is there) of each MAP id."""
    ids = np.asarray(ids).astype(np.int64)
    rows = np.searchsorted(maps, ids).clip(0, max(len(maps) - 1, 0))
    known = maps[rows] == ids if len(maps) else np.zeros(len(ids), dtype=bool)
    return rows, known


def _beacon_stamps(dbg: dict[str, np.ndarray], maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sender row, µs) of every BEACON frame of a MAP in `maps`."""
    is_b = np.asarray(dbg["name"]).astype(bytes) == BEACON_NAME
    sender, known = _rows_of(maps, dbg["array_id"][is_b])
    return sender[known], dbg["t_us"][is_b][known].astype(np.int64)


def telemetry_timeline(rec: Records, sample_period_s: float) -> Timeline:
    """Positions, liveness, beacons and centres of every MAP on the sample grid."""
    if rec.t_us.min() > WALL_CLOCK_US:
        rec.t_us = rec.t_us - rec.t_us.min()
    if rec.t_us.max() >= KEY_SHIFT:
        raise ReplayError("the tlog spans more than 50 days: not one run")
    msgid = rec.msgid()
    tel = _parse(rec, msgid, LOCAL_POSITION, LOCAL_POSITION.msg_id, ("x", "y", "z"))
    if len(tel["t_us"]) == 0:
        raise ReplayError("no LOCAL_POSITION_NED telemetry in the tlog: nothing to replay")
    if (tel["compid"] == AUTOPILOT_COMPID).any():
        keep = tel["compid"] == AUTOPILOT_COMPID
        tel = {k: v[keep] for k, v in tel.items()}
    map_of = map_index(tel["network"].astype(np.int64), tel["sysid"].astype(np.int64))
    maps = np.unique(map_of)
    t_end = int(rec.t_us.max()) / 1e6
    times = np.arange(0, math.floor(t_end / sample_period_s + 1e-9) + 1) * sample_period_s
    grid_us = np.rint(times * 1e6).astype(np.int64)

    group = np.searchsorted(maps, map_of)
    order, keys = _group_keys(group, tel["t_us"])
    at = latest_index(keys, np.arange(len(maps)), grid_us)
    seen = at >= 0
    src = order[np.maximum(at, 0)]
    xy = np.stack([tel["x"][src], tel["y"][src]], axis=-1).astype(np.float64)
    xy[~seen] = np.nan
    z = -tel["z"][src].astype(np.float64)
    last_us = tel["t_us"][src]
    lost = seen & ((grid_us[None, :] - last_us) > _lost_after_us(keys, len(maps)))
    dbg = _parse(rec, msgid, DEBUG_ARRAY, DEBUG_ARRAY.msg_id, ("name", "array_id", "data"))
    users, rate = _beacons(dbg, maps, grid_us, sample_period_s)
    centers = _centers(dbg, grid_us)
    delivery = LinkDelivery.from_reports(dbg, maps, grid_us)
    return Timeline(times, maps, xy, z, seen, lost, users, rate, centers, delivery)


def _lost_after_us(keys: np.ndarray, n: int) -> np.ndarray:
    """Per MAP (n×1): silence after which it counts as failed — `LOST_PERIODS` of its
    median telemetry period (distinct stamps; at least `LOST_MIN_S`), all MAPs at once
    from the sorted (MAP row, µs) keys of its telemetry."""
    u = keys[np.r_[True, keys[1:] != keys[:-1]]]  # sorted: each stamp once
    g, t = u // KEY_SHIFT, u % KEY_SHIFT
    same = g[1:] == g[:-1]
    dg, dt = g[1:][same], np.diff(t)[same]  # periods, grouped by MAP
    dt = dt[np.lexsort((dt, dg))]  # sorted within each MAP
    m = np.bincount(dg, minlength=n)
    start = np.cumsum(m) - m
    out = np.full(n, LOST_MIN_S * 1e6)
    has = m > 1  # more than two stamps, as np.median of their periods
    lo = dt[start[has] + (m[has] - 1) // 2].astype(np.float64)
    hi = dt[start[has] + m[has] // 2].astype(np.float64)
    out[has] = np.maximum(LOST_PERIODS * ((lo + hi) / 2), LOST_MIN_S * 1e6)
    return out[:, None]


def _beacons(
    dbg: dict[str, np.ndarray], maps: np.ndarray, grid_us: np.ndarray, period_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """(user count of the latest beacon, beacons sent per second) per MAP and sample; a
    beacon's array_id is its sender's MAP id."""
    n, s = len(maps), len(grid_us)
    users, rate = np.full((n, s), -1, dtype=np.int64), np.zeros((n, s))
    if len(dbg["t_us"]) == 0:
        return users, rate
    is_beacon = np.asarray(dbg["name"]).astype(bytes) == BEACON_NAME
    group, known = _rows_of(maps, dbg["array_id"][is_beacon])
    t = dbg["t_us"][is_beacon]
    data = np.asarray(dbg["data"])[is_beacon]
    group, t, data = group[known], t[known], data[known]
    if len(t) == 0:
        return users, rate
    order, keys = _group_keys(group, t)
    at = latest_index(keys, np.arange(n), grid_us)
    has = at >= 0
    users[has] = np.rint(data[order[at[has]], 4]).astype(np.int64)
    before = latest_index(keys, np.arange(n), grid_us - round(period_s * 1e6))
    first = np.searchsorted(keys, np.arange(n, dtype=np.int64) * KEY_SHIFT)
    count = np.where(has, at, first[:, None] - 1) - np.where(
        before >= 0, before, first[:, None] - 1
    )
    rate[:] = count / period_s
    return users, rate


def _centers(dbg: dict[str, np.ndarray], grid_us: np.ndarray) -> list[np.ndarray]:
    """Cluster centres of the latest CENTERS frame at each sample (empty before any)."""
    if len(dbg["t_us"]) == 0:
        return [np.empty((0, 2))] * len(grid_us)
    is_c = np.asarray(dbg["name"]).astype(bytes) == CENTERS_NAME
    t, k, data = dbg["t_us"][is_c], dbg["array_id"][is_c], np.asarray(dbg["data"])[is_c]
    at = np.searchsorted(t, grid_us, side="right") - 1
    out = []
    for a in at.tolist():
        if a < 0:
            out.append(np.empty((0, 2)))
            continue
        kk = min(int(k[a]), data.shape[1] // 2)
        out.append(data[a, : 2 * kk].astype(np.float64).reshape(kk, 2))
    return out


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
        alive_xy = xy[~lost]
        A = sparse_adjacency(alive_xy, params)
        comps, lam2, _ = graph_metrics(A)
        metrics = {
            "alive_maps": float(len(alive_xy)),
            "components": float(comps),
            "fiedler": lam2,
            "info_penetration": information_penetration(A, params.tau),
            "beacons_per_s": float(tl.beacons_per_s[:, s].sum()),
        }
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


def _silence_events(t: float, ids: np.ndarray, before: np.ndarray, now: np.ndarray):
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
    rec, scans = scan_networks(paths)
    files = [path for path, _ in scans.values()]
    first_us = int(rec.t_us.min())
    tl = telemetry_timeline(rec, sample_period_s)
    fr = frames(tl, params)
    fr[0].events.insert(0, (0.0, "INFO", _intro(paths[0].name, tl, rec, files)))
    shift_us = first_us - int(rec.t_us.min())  # as telemetry_timeline shifted the stamps
    for path, damage in scans.values():
        _mark_damage(fr, path.name, damage, shift_us, sample_period_s)
    seen = tl.xy[tl.seen]
    recorder = TopologyRecorder(
        params,
        rrd,
        spawn=spawn,
        series=SERIES,
        title=f"replay of {paths[0].name}",
        flush_every=100,
        bounds=(seen.min(axis=0), seen.max(axis=0)),
        legend=LEGEND,
        msds=False,
    )
    try:
        for f in fr:
            recorder.add(f)
    finally:
        recorder.close()
    return {
        "maps": len(tl.maps),
        "networks": len(files),
        "samples": len(fr),
        "duration_s": float(tl.times_s[-1]),
        "frames": len(rec.t_us),
        **rec.damage.counts(),
    }
