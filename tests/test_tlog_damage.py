"""Damaged tlogs replay what is valid (issue 11): the resynchronising scan of
`cosim.mavlink.tlog` under flips, insertions, deletions, overwritten bursts and cuts.

The properties run over a real tlog of a short paper run. Damage is tracked in the
clean file's byte coordinates, so each recovered record can be told apart: an exact
copy of a clean record, or one made of damaged bytes.
"""

from __future__ import annotations

import logging
import struct
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v10 import common as mav1
from pymavlink.dialects.v20 import common as mav

from cosim import scenarios
from cosim.app.runner import run_scenario
from cosim.mavlink.messages import LOCAL_POSITION
from cosim.mavlink.tlog import (
    STAMP_BACK_US,
    STAMP_FORWARD_US,
    STAMP_LEN,
    STAMP_WINDOW,
    read_tlog,
    scan_tlog,
    stamps_plausible,
)
from cosim.mavlink.tlog_networks import scan_file
from cosim.observe.replay import replay
from cosim.observe.timeline import telemetry_timeline
from tests.rrd_read import read_rrd

PERIOD_S = 0.1
HALF = 2_000_000  # the issue's damage: 3 000 flips in the first 2 MB
ISSUE_FLIPS = 3000
EXAMPLES = 25


def _run(tmp: Path, duration_s: float) -> Path:
    """A co-simulated paper run's tlog, written by the project's runner."""
    path = tmp / "run.tlog"
    scenario = scenarios.load("paper", [f"duration_s={duration_s}"])
    run_scenario(scenario, 0, None, "cosim", tlog=path, figures=False)
    return path


def _load(path: Path) -> SimpleNamespace:
    """A tlog with its scan, replay timeline and per-record byte ranges."""
    data = path.read_bytes()
    rec = scan_file(path)
    return SimpleNamespace(
        path=path,
        data=data,
        rec=rec,
        begin=rec.start - STAMP_LEN,
        end=rec.start + rec.length,
        tl=telemetry_timeline(scan_file(path), PERIOD_S),
        positions=int((rec.msgid() == LOCAL_POSITION.msg_id).sum()),
    )


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> SimpleNamespace:
    """A 2 s paper run (~2 MB, ~35 000 records) and a place for damaged copies."""
    tmp = tmp_path_factory.mktemp("damage")
    out = _load(_run(tmp, 2.0))
    out.tmp = tmp
    return out


# ---------------------------------------------------------------- damage, tracked


def _touch(touched: np.ndarray, orig: np.ndarray) -> None:
    touched[orig[orig >= 0]] = True


def _apply(clean: bytes, edits: list[tuple]) -> tuple[bytes, np.ndarray, np.ndarray]:
    """(damaged bytes, clean index of each damaged byte (−1: inserted), clean bytes touched).

    Edits apply in turn, positions taken modulo the current length. An insertion or a
    deletion also touches the bytes on either side of it.
    """
    data = np.frombuffer(clean, dtype=np.uint8).copy()
    orig = np.arange(len(data), dtype=np.int64)
    touched = np.zeros(len(data), dtype=bool)
    for kind, at, arg in edits:
        p = at % (len(data) + (kind == "insert"))
        if kind == "flip":
            data[p] ^= arg
            _touch(touched, orig[p : p + 1])
        elif kind == "overwrite":
            q = min(len(data), p + len(arg))
            data[p:q] = np.frombuffer(arg, dtype=np.uint8)[: q - p]
            _touch(touched, orig[p:q])
        elif kind == "insert":
            _touch(touched, orig[max(p - 1, 0) : p + 1])
            new = np.frombuffer(arg, dtype=np.uint8)
            data = np.concatenate([data[:p], new, data[p:]])
            orig = np.concatenate([orig[:p], np.full(len(new), -1), orig[p:]])
        else:  # delete
            q = min(len(data), p + arg)
            _touch(touched, orig[max(p - 1, 0) : q + 1])
            data, orig = np.delete(data, np.s_[p:q]), np.delete(orig, np.s_[p:q])
    return data.tobytes(), orig, touched


def _exact(clean: SimpleNamespace, rec, orig: np.ndarray, touched: np.ndarray) -> np.ndarray:
    """Per recovered record: the clean record it is an untouched copy of; −1 if it holds
    damaged or inserted bytes; −2 if it is untouched clean bytes but no clean record."""
    begin, end = rec.start - STAMP_LEN, rec.start + rec.length
    breaks = np.r_[0, np.cumsum(orig[1:] != orig[:-1] + 1)]  # breaks[k]: before byte k
    first = orig[begin]
    contiguous = (first >= 0) & (breaks[end - 1] == breaks[begin])
    hit = np.r_[0, np.cumsum(touched)]
    last = np.where(contiguous, first + (end - begin), 0)
    intact = contiguous & (hit[last] == hit[np.maximum(first, 0)])
    k = np.searchsorted(clean.begin, first).clip(0, len(clean.begin) - 1)
    same = (clean.begin[k] == first) & (clean.end[k] == last)
    return np.where(intact, np.where(same, k, -2), -1)


def _record_hit(clean: SimpleNamespace, touched: np.ndarray) -> np.ndarray:
    """Clean records with a touched byte."""
    hit = np.r_[0, np.cumsum(touched)]
    return hit[clean.end] > hit[clean.begin]


EDIT = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 2**40), st.integers(1, 255)),
    st.tuples(st.just("insert"), st.integers(0, 2**40), st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("delete"), st.integers(0, 2**40), st.integers(1, 64)),
    st.tuples(st.just("overwrite"), st.integers(0, 2**40), st.binary(min_size=1, max_size=3000)),
)


def _windows_hit(times_s: np.ndarray, stamps_us: np.ndarray) -> np.ndarray:
    """Sample times whose period (t − period, t] holds one of the stamps."""
    s = np.ceil(stamps_us / 1e6 / PERIOD_S - 1e-9).astype(np.int64)
    out = np.zeros(len(times_s), dtype=bool)
    out[s[(s >= 0) & (s < len(times_s))]] = True
    return out


def _same_where_undamaged(clean: SimpleNamespace, tl, hit_windows: np.ndarray) -> None:
    """The damaged timeline equals the clean one at every sample without damage."""
    n = min(len(tl.times_s), len(clean.tl.times_s))
    ok = ~hit_windows[:n]
    a, b = clean.tl, tl
    np.testing.assert_array_equal(a.sysids, b.sysids)
    for name in ("xy", "z", "seen", "lost", "users", "beacons_per_s"):
        np.testing.assert_array_equal(
            getattr(a, name)[:, :n][:, ok], getattr(b, name)[:, :n][:, ok], err_msg=name
        )


# ---------------------------------------------------------------- properties


@settings(max_examples=EXAMPLES, deadline=None)
@given(edits=st.lists(EDIT, min_size=0, max_size=25))
def test_damaged_tlog_replays_every_intact_record(clean, edits):
    """Never raises; every untouched record away from damage comes back exactly, in order;
    untouched bytes give no record that was not in the clean file; the timeline equals the
    clean one where no damage was done, spans the same time and holds as many positions."""
    data, orig, touched = _apply(clean.data, edits)
    path = clean.tmp / "damaged.tlog"
    path.write_bytes(data)
    stats = replay(path, clean.tmp / "damaged.rrd")
    rec = scan_file(path)
    got = _exact(clean, rec, orig, touched)
    assert not (got == -2).any(), "a record read from intact bytes that the clean file lacks"
    exact = got[got >= 0]
    assert (np.diff(exact) > 0).all(), "records out of order or twice"
    hit = _record_hit(clean, touched)
    safe = ~(hit | np.r_[False, hit[:-1]] | np.r_[hit[1:], False])
    missing = np.setdiff1d(np.flatnonzero(safe), exact)
    assert not len(missing), f"{len(missing)} untouched records lost, first at {missing[:3]}"
    np.testing.assert_array_equal(rec.t_us[got >= 0], clean.rec.t_us[exact])
    # accounting: what is in no record was skipped
    assert stats["skipped_bytes"] == len(data) - int((rec.length + STAMP_LEN).sum())
    assert stats["frames"] == len(rec.t_us)
    assert (stats["skipped_spans"] > 0) == (stats["skipped_bytes"] > 0)
    if not touched.any():
        assert stats["skipped_bytes"] == 0 and len(rec.t_us) == len(clean.rec.t_us)
    tl = telemetry_timeline(rec, PERIOD_S)
    assert abs(tl.times_s[-1] - clean.tl.times_s[-1]) <= 1.0
    positions = int((rec.msgid() == LOCAL_POSITION.msg_id).sum())
    assert positions == pytest.approx(clean.positions, rel=0.05)
    assert tl.seen.sum() == pytest.approx(clean.tl.seen.sum(), rel=0.05)
    lost_clean = np.setdiff1d(np.arange(len(clean.rec.t_us)), exact)
    stamps = np.r_[clean.rec.t_us[lost_clean], rec.t_us[got < 0]]
    _same_where_undamaged(clean, tl, _windows_hit(clean.tl.times_s, stamps))


@settings(max_examples=EXAMPLES, deadline=None)
@given(cut=st.floats(0.2, 1.0), edits=st.lists(EDIT, max_size=5))
def test_cut_tlog_replays_every_whole_record_before_the_cut(clean, cut, edits):
    """A file cut short (as a killed writer leaves it, maybe damaged before) gives every
    intact record before the cut and counts the cut-off bytes as skipped."""
    damaged, orig, touched = _apply(clean.data, edits)
    n = round(cut * len(damaged))
    data, orig = damaged[:n], orig[:n]
    path = clean.tmp / "cut.tlog"
    path.write_bytes(data)
    stats = replay(path, clean.tmp / "cut.rrd")
    rec = scan_file(path)
    got = _exact(clean, rec, orig, touched)
    assert not (got == -2).any()
    whole = clean.end <= orig.max() + 1  # bytes deleted inside a record touch it
    hit = _record_hit(clean, touched)
    safe = whole & ~(hit | np.r_[False, hit[:-1]] | np.r_[hit[1:], False])
    assert not len(np.setdiff1d(np.flatnonzero(safe), got[got >= 0]))
    assert stats["skipped_bytes"] == len(data) - int((rec.length + STAMP_LEN).sum())
    if not edits:  # a clean cut: exactly the whole records, the partial one skipped
        assert (got == np.arange(len(got))).all() and len(got) == whole.sum()
        tail = len(data) - int(clean.end[len(got) - 1])
        assert stats["skipped_bytes"] == tail and stats["skipped_spans"] == (tail > 0)
        last_s = clean.rec.t_us[len(got) - 1] / 1e6
        assert stats["duration_s"] == pytest.approx(np.floor(last_s / PERIOD_S + 1e-9) * PERIOD_S)


# ---------------------------------------------------------------- the issue's file


@pytest.fixture(scope="module")
def paper(tmp_path_factory) -> SimpleNamespace:
    """A 10 s paper run (~10 MB) with the issue's damage: 3 000 byte flips in its first
    2 MB (fewer in a smaller file: one per ~700 bytes). The whole default run (25 s) would
    be as easy for the scan, but pymavlink needs ~0.5 s per damaged MB to read it."""
    tmp = tmp_path_factory.mktemp("paper")
    clean = _load(_run(tmp, 10.0))
    span = min(len(clean.data), HALF)
    rng = np.random.default_rng(11)
    where = rng.choice(span, round(ISSUE_FLIPS * span / HALF), replace=False)
    data = np.frombuffer(clean.data, dtype=np.uint8).copy()
    data[where] ^= rng.integers(1, 256, len(where), dtype=np.uint8)
    clean.tmp, clean.damaged = tmp, tmp / "damaged.tlog"
    clean.damaged.write_bytes(data.tobytes())
    clean.span = span
    return clean


def _pymavlink_count(path: Path) -> int:
    """Messages pymavlink's own tlog reader gets from a file."""
    conn = mavutil.mavlink_connection(str(path))
    count = 0
    try:
        while conn.recv_match() is not None:
            count += 1
    finally:
        conn.close()
    return count


def test_issue_file_recovers_most_records_and_beats_pymavlink(paper, caplog):
    with caplog.at_level(logging.WARNING):
        stats = replay(paper.damaged, paper.tmp / "damaged.rrd")
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "\n" not in warnings[0] and "damaged" in warnings[0]
    rec = scan_file(paper.damaged)
    in_span = (paper.begin < paper.span).sum()
    recovered_in_span = (rec.start - STAMP_LEN < paper.span).sum()
    assert recovered_in_span >= 0.8 * in_span  # in the damaged part itself
    assert len(rec.t_us) >= 0.8 * len(paper.rec.t_us)
    assert len(rec.t_us) > _pymavlink_count(paper.damaged)
    tl = telemetry_timeline(rec, PERIOD_S)
    assert abs(tl.times_s[-1] - paper.tl.times_s[-1]) <= 1.0
    assert stats["duration_s"] == pytest.approx(paper.tl.times_s[-1])
    positions = int((rec.msgid() == LOCAL_POSITION.msg_id).sum())
    assert positions == pytest.approx(paper.positions, rel=0.05)
    assert stats["skipped_bytes"] > 0 and stats["skipped_records"] >= stats["skipped_spans"] > 0
    assert stats["bad_stamps"] > 0  # some flips hit stamps of frames that still check
    # the skipped bytes lie in the damaged part; records after it are all there
    after = paper.begin >= paper.span + 512
    np.testing.assert_array_equal(rec.t_us[-after.sum() :], paper.rec.t_us[after])


def test_replay_tells_of_the_damage_in_its_events(clean):
    """The recording's /events: a summary at the start, then one event at each sample
    whose period held skipped bytes; the counts come back in the replay's dict."""
    data = bytearray(clean.data)
    is_pos = clean.rec.msgid() == LOCAL_POSITION.msg_id
    hit = [int(np.flatnonzero(is_pos & (clean.rec.t_us >= t))[0]) for t in (200_000, 1_234_567)]
    for k in hit:  # one flip in a LOCAL_POSITION_NED frame: its CRC fails
        data[int(clean.rec.start[k]) + 3] ^= 0x40
    path = clean.tmp / "two-flips.tlog"
    path.write_bytes(bytes(data))
    stats = replay(path, clean.tmp / "two-flips.rrd")
    assert stats["skipped_spans"] == 2 and stats["skipped_records"] == 2
    assert stats["bad_stamps"] == 0
    assert stats["frames"] == len(clean.rec.t_us) - 2
    assert stats["skipped_bytes"] == sum(int(clean.end[k] - clean.begin[k]) for k in hit)
    t, text = read_rrd(clean.tmp / "two-flips.rrd")["/events"]["TextLog:text"]
    damage = [(tk, x) for tk, (x,) in zip(t.tolist(), text, strict=True) if "damaged" in x]
    assert damage[0][0] == 0.0 and "skipped" in damage[0][1] and "2 place(s)" in damage[0][1]
    found = [tk for tk, _ in damage[1:]]  # the sample whose period holds the record before
    want = [np.ceil(clean.rec.t_us[k - 1] / 1e6 / PERIOD_S - 1e-9) * PERIOD_S for k in hit]
    np.testing.assert_allclose(found, want)
    clean_stats = replay(clean.path, clean.tmp / "clean.rrd")
    assert clean_stats["skipped_bytes"] == clean_stats["skipped_spans"] == 0
    _, text = read_rrd(clean.tmp / "clean.rrd")["/events"]["TextLog:text"]
    assert len(text) and not [x for (x,) in text if "damaged" in x]


# ---------------------------------------------------------------- timestamps


def _plausible(t_us: list[int] | np.ndarray) -> np.ndarray:
    t = np.asarray(t_us, dtype=np.int64)
    return stamps_plausible(t, STAMP_WINDOW, float(STAMP_BACK_US), float(STAMP_FORWARD_US))


def test_one_damaged_stamp_is_dropped_and_poisons_none():
    base = np.arange(0, 4_000_000, 10_000, dtype=np.int64)  # 100 Hz for 4 s
    for jump_us in (16_000_000, 300_000_000, -5_000_000, 1 << 62):
        t = base.copy()
        t[200] += jump_us
        ok = _plausible(t)
        assert not ok[200] and ok[:200].all() and ok[201:].all(), jump_us
    t = base.copy()
    t[[100, 103, 104]] += 20_000_000  # damage close together
    assert (np.flatnonzero(~_plausible(t)) == [100, 103, 104]).all()
    top = base.copy()
    top[50] = -1  # 2^64 − 1 read as unsigned
    assert np.flatnonzero(~_plausible(top)).tolist() == [50]
    ends = base.copy()  # equal damage on the first two and the last two (found by hypothesis)
    ends[[0, 1, -2, -1]] = 1 << 56
    assert np.flatnonzero(~_plausible(ends)).tolist() == [0, 1, len(base) - 2, len(base) - 1]


def test_real_jumps_in_time_are_believed():
    t = np.arange(0, 2_000_000, 10_000, dtype=np.int64)
    gap = np.r_[t, t + 90_000_000]  # 90 s of radio silence
    back = 10_000_000 + np.r_[t, t[-1] - 5_000_000 + t]  # the clock stepped back 5 s
    epoch = 1_700_000_000_000_000 + t  # a real link: Unix-epoch µs
    sparse = np.array([0, 0, 0, 1_500_000, 2_000_001, 2_000_001], dtype=np.int64)
    for stamps in (gap, back, epoch, sparse, t[:1], t[:2]):
        assert _plausible(stamps).all()


# ---------------------------------------------------------------- framing


def _v2(msg_id_bytes: bytes | None = None, signed: bool = False) -> bytes:
    """A LOCAL_POSITION_NED frame (its msgid bytes replaced: an unknown id), maybe signed."""
    link = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    if signed:
        link.signing.secret_key = bytes(32)
        link.signing.sign_outgoing = True
        link.signing.timestamp = 1
    frame = bytearray(link.local_position_ned_encode(7, 1.0, 2.0, -3.0, 0, 0, 0).pack(link))
    if msg_id_bytes is not None:
        frame[7:10] = msg_id_bytes
    return bytes(frame)


def _v1() -> bytes:
    link = mav1.MAVLink(None, srcSystem=4, srcComponent=1)
    return link.heartbeat_encode(2, 12, 0, 0, 4).pack(link)


def _tlog(records: list[tuple[int, bytes]]) -> bytes:
    return b"".join(struct.pack(">Q", t) + f for t, f in records)


UNKNOWN_ID = b"\x01\xee\xff"  # 0xFFEE01: no CRC_EXTRA for it in the common dialect


def test_mavlink1_signed_and_unknown_ids_are_read_in_step(tmp_path):
    """MAVLink 1 and signed frames check like others; frames of an unknown id (no
    CRC_EXTRA: nothing to check) are believed between records that check."""
    records = [(0, _v2()), (10, _v1()), (20, _v2(signed=True)), (30, _v2(UNKNOWN_ID)),
               (40, _v2(UNKNOWN_ID)), (50, _v2()), (60, _v2(UNKNOWN_ID))]  # fmt: skip
    path = tmp_path / "mixed.tlog"
    path.write_bytes(_tlog(records))
    assert read_tlog(path) == records
    damage = scan_tlog(path.read_bytes()).damage
    assert damage.spans == 0 and damage.unchecked == 3


def test_unknown_ids_are_never_resynchronised_on(tmp_path):
    """After damage only a frame whose CRC checks resynchronises: unknown ids before the
    next one are skipped, and so are unknown ids whose run runs into damage."""
    bad = bytearray(_v2())
    bad[12] ^= 0x01
    records = [(0, _v2()), (10, bytes(bad)), (20, _v2(UNKNOWN_ID)), (30, _v2()),
               (40, _v2(UNKNOWN_ID)), (50, bytes(bad)), (60, _v2())]  # fmt: skip
    path = tmp_path / "damaged.tlog"
    path.write_bytes(_tlog(records))
    found = scan_tlog(path.read_bytes())
    assert found.records() == [records[0], records[3], records[6]]
    assert found.damage.spans == 2 and found.damage.unchecked == 0
    assert found.damage.skipped_bytes == sum(8 + len(f) for _, f in records[1:3] + records[4:6])


def test_read_tlog_of_garbage_and_empty_files(tmp_path):
    for data in (b"", b"\xfd" * 5000, bytes(range(256)) * 40):
        path = tmp_path / "g.tlog"
        path.write_bytes(data)
        assert read_tlog(path) == []
        assert scan_tlog(data).damage.skipped_bytes == len(data)
