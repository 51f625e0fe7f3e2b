"""A run's tlogs, one per MAVLink network, read as one log of records (`scan_networks`).

A run of more than 254 MAPs is logged as one tlog per network (`cosim.mavlink.tlog`:
run.tlog, run.net1.tlog, …); the siblings of a file given are found beside it. Every
file is scanned with the resynchronising reader (`scan_tlog`), the files' bytes held
once, in one buffer. The merged `Records` keep each record's network; the ground
station's frames, which every file holds, are kept from the first file only. The
fields of one message are then read from every record at once (`message_fields`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.codec import BatchCodec, FrameBatch
from cosim.mavlink.messages import GCS_SYSID
from cosim.mavlink.tlog import TlogDamage, network_of_path, network_paths, scan_tlog
from cosim.mavlink.wire import MAGIC_V2

log = logging.getLogger(__name__)

PARSE_ROWS = 1 << 15  # frames parsed per batch (the gather's index is 8 B per byte)


class TlogError(ValueError):
    """Tlogs that cannot be read as one log; the message is one line for the user."""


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
        """The message id of every frame (24 bits in MAVLink 2, 8 in MAVLink 1)."""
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


# ---------------------------------------------------------------- files


def scan_file(path: Path) -> Records:
    """The records of one tlog that check (`scan_tlog`: resynchronises past damage); one
    warning line says what a damaged file lost."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise TlogError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    return scan_bytes(path, np.frombuffer(raw, dtype=np.uint8))


def scan_bytes(path: Path, raw: np.ndarray) -> Records:
    """`scan_file` of a tlog's bytes already read (`raw` is used in place, not copied)."""
    found = scan_tlog(raw)
    if not len(found.t_us):
        raise TlogError(f"{path}: not a tlog (no MAVLink frame after an 8-byte timestamp)")
    if found.damage.spans:
        log.warning(
            "%s: %s; keeping the %d records that check",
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
        raise TlogError(f"{exc.filename}: cannot be read: {exc.strerror or exc}") from None
    buf = np.empty(sum(sizes), dtype=np.uint8)
    offsets = np.cumsum([0, *sizes])[:-1].tolist()
    lengths = []
    for path, at, size in zip(paths, offsets, sizes, strict=True):
        try:
            with path.open("rb") as f:
                lengths.append(f.readinto(memoryview(buf)[at : at + size]))
        except OSError as exc:
            raise TlogError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    return buf, offsets, lengths


def network_files(paths: Sequence[Path]) -> dict[int, Path]:
    """{network: tlog} of a run: each path given with the sibling network tlogs beside it
    (`network_paths`); a sibling named on its own is its network only."""
    found: dict[int, Path] = {}
    for path in paths:
        g = network_of_path(path)
        for net, file in (network_paths(path) if g == 0 else {g: path}).items():
            if found.setdefault(net, file).resolve() != file.resolve():
                raise TlogError(f"network {net} twice: {found[net]} and {file}")
    return dict(sorted(found.items()))


# ---------------------------------------------------------------- one log of many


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
        combined_damage(list(zip(base, [r.damage for r in parts], strict=True))),
        np.repeat(np.asarray(networks, dtype=np.int64), counts),
    )


def combined_damage(parts: list[tuple[int, TlogDamage]]) -> TlogDamage:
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
        scan_bytes(path, data[at : at + size])
        for path, at, size in zip(files.values(), base, lengths, strict=True)
    ]
    damage = {g: (path, r.damage) for (g, path), r in zip(files.items(), parts, strict=True)}
    if len(parts) == 1:
        parts[0].network = np.full(len(parts[0].t_us), next(iter(files)), dtype=np.int64)
        return parts[0], damage
    return merge(parts, list(files), data, base), damage


# ---------------------------------------------------------------- fields of one message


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


def message_fields(
    rec: Records, msgid: np.ndarray, codec: BatchCodec, names: tuple[str, ...]
) -> dict[str, np.ndarray]:
    """Valid frames of the codec's message (`msgid`: `rec.msgid()`, computed once): the
    named fields plus t_us, network, sysid and compid, in record order."""
    rows = np.flatnonzero(msgid == codec.msg_id)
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
