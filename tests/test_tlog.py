"""tlogs: every frame of a run, stamped with simulated time, read back by pymavlink's
mavutil; and run-to-run determinism of the CLI's tlog and metrics.csv."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from cosim import scenarios
from cosim.app.cli import main as cli_main
from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.tlog import TlogWriter, read_tlog, tlog_records
from cosim.sim.engine import CoSimulation


def read_mavutil(path: Path) -> list:
    """Every message mavutil finds in a tlog, BAD_DATA included (there must be none)."""
    conn = mavutil.mavlink_connection(str(path))
    out = []
    try:
        while (m := conn.recv_msg()) is not None:
            out.append(m)
    finally:
        conn.close()
    return out


def _frames(n: int) -> list[bytes]:
    """Frames of different types and lengths, packed by pymavlink."""
    out = []
    for i in range(n):
        link = mav.MAVLink(None, srcSystem=i + 1, srcComponent=1)
        if i % 2:
            out.append(link.heartbeat_encode(2, 0, 0, 0, 4).pack(link))
        else:
            out.append(
                link.local_position_ned_encode(i, 1.0 * i, 2.0, -20.0, 0.5, 0.0, 0.0).pack(link)
            )
    return out


def test_tlog_records_layout():
    frames = _frames(3)
    data = tlog_records(0x0102030405060708, FrameBatch.from_frames(frames))
    pos = 0
    for f in frames:
        assert data[pos : pos + 8] == struct.pack(">Q", 0x0102030405060708)
        assert data[pos + 8 : pos + 8 + len(f)] == f
        pos += 8 + len(f)
    assert pos == len(data)
    assert tlog_records(5, FrameBatch.from_frames([])) == b""


def test_writer_and_reader_round_trip(tmp_path):
    path = tmp_path / "x.tlog"
    w = TlogWriter(path, flush_every=1)
    batches = [(0, _frames(3)), (1_500_000, _frames(1)), (1_500_000, []), (2_000_001, _frames(4))]
    for t, frames in batches:
        w.write(t, FrameBatch.from_frames(frames))
    w.close()
    w.close()  # twice is fine
    expected = [(t, f) for t, frames in batches for f in frames]
    assert w.frames == len(expected)
    assert read_tlog(path) == expected
    msgs = read_mavutil(path)
    assert [(round(m._timestamp * 1e6), m.get_msgbuf()) for m in msgs] == expected


def _owned(t_us: int, owner: list[int], writer: TlogWriter) -> list[bytes]:
    """Frames of the MAPs `owner` (−1: the ground station's, every network's) written at t_us."""
    frames = []
    for i, o in enumerate(owner):
        link = mav.MAVLink(None, srcSystem=255 if o < 0 else o % 254 + 1, srcComponent=1)
        frames.append(link.heartbeat_encode(2, 0, 0, 0, 4).pack(link) if o < 0 else
                      link.local_position_ned_encode(t_us // 1000, 1.0 * i, 2.0, -20.0, 0.5,
                                                     0.0, 0.0).pack(link))  # fmt: skip
    writer.write(t_us, FrameBatch.from_frames(frames), np.array(owner))
    return frames


@pytest.mark.parametrize("networks", [None, 2, 3])
def test_late_network_file_starts_with_the_shared_records(tmp_path, networks):
    """A network's file opened late (its first MAP frame after many of the ground
    station's) starts with every shared record so far, in order, then gets the rest as
    they come: read back with pymavlink. The shared records are spooled on disk (the
    writer holds no growing buffer), and no file but the tlogs is left behind."""
    path = tmp_path / "run.tlog"
    w = TlogWriter(path, flush_every=1, networks=networks)
    shared, net0, net1 = [], [], []
    for k in range(200):  # network 0 and the ground station only
        t = 1000 * k
        f = _owned(t, [3, -1], w)
        net0 += [(t, f[0]), (t, f[1])]
        shared.append((t, f[1]))
    assert not (tmp_path / "run.net1.tlog").exists()
    f = _owned(200_000, [-1, 300, 3], w)  # MAP 300 (network 1): its file opens now
    net0 += [(200_000, f[0]), (200_000, f[2])]
    net1 += [*shared, (200_000, f[0]), (200_000, f[1])]
    f = _owned(201_000, [-1, 300], w)
    net0.append((201_000, f[0]))
    net1 += [(201_000, f[0]), (201_000, f[1])]
    w.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.net1.tlog", "run.tlog"]
    for file, expected in ((path, net0), (tmp_path / "run.net1.tlog", net1)):
        msgs = read_mavutil(file)
        assert [(round(m._timestamp * 1e6), m.get_msgbuf()) for m in msgs] == expected
        assert read_tlog(file) == expected
    assert not hasattr(w, "_everyone")


def test_one_network_keeps_no_spool(tmp_path):
    """A writer told the run has one network (every served run) never spools the
    ground station's records: nothing can open later."""
    w = TlogWriter(tmp_path / "run.tlog", networks=1)
    _owned(0, [0, -1], w)
    assert w._shared is None
    w.close()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A short co-simulated paper run written through TlogWriter, with a recording tap."""
    prm = scenarios.load(
        "paper", ["duration_s=1.0", "M=300", "L=12", "failures=[{t_s=0.5, fraction=0.25}]"]
    ).params
    path = tmp_path_factory.mktemp("tlog") / "run.tlog"
    writer = TlogWriter(path)
    seen: list[tuple[int, str, bytes]] = []

    def record(t_us, link, batch, _owner):
        seen.extend((t_us, link, f) for f in batch.frames())

    sim = CoSimulation(prm, 8, taps=[record, lambda t_us, _link, b, _owner: writer.write(t_us, b)])
    res = sim.run()
    writer.close()
    return prm, path, seen, res, sim


def test_tlog_read_by_mavutil_matches_what_was_sent(recorded):
    prm, path, seen, res, _sim = recorded
    msgs = read_mavutil(path)
    assert len(msgs) == len(seen) == sum(res.stats["mavlink_frames"].values())
    assert not [m for m in msgs if m.get_type() == "BAD_DATA"]
    parser = mav.MAVLink(None)
    for m, (t_us, _link, frame) in zip(msgs, seen, strict=True):
        assert m._timestamp == pytest.approx(t_us * 1e-6, abs=1e-9)  # simulated time
        assert m.get_msgbuf() == frame
        (ref,) = parser.parse_buffer(frame)
        assert m.get_type() == ref.get_type()
        assert m.to_dict() == ref.to_dict()
    types = {m.get_type() for m in msgs}
    assert types == {
        "HEARTBEAT",
        "LOCAL_POSITION_NED",
        "SET_POSITION_TARGET_LOCAL_NED",
        "DEBUG_FLOAT_ARRAY",
    }
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps) and stamps[0] == 0.0
    assert stamps[-1] == pytest.approx(prm.duration_s)


def test_tlog_content_is_the_simulated_state(recorded):
    """The last LOCAL_POSITION_NED of each alive vehicle is its final true state (float32)."""
    _, path, _, res, _ = recorded
    last = {}
    for m in read_mavutil(path):
        if m.get_type() == "LOCAL_POSITION_NED":
            last[m.get_srcSystem()] = m
    alive = np.flatnonzero(res.world.alive)
    assert sorted(last) == list(range(1, len(res.world.alive) + 1))
    for i in alive:
        m = last[i + 1]
        assert m.time_boot_ms == 1000
        assert (m.x, m.y) == tuple(np.float32(res.world.q[i]).tolist())
        assert (m.vx, m.vy) == tuple(np.float32(res.world.p[i]).tolist())
    for i in np.flatnonzero(~res.world.alive):  # failed at 0.5 s: last heard then
        assert last[i + 1].time_boot_ms == 490


# --- CLI: --tlog and determinism --------------------------------------------------------


def _cli(out: Path, seed: int, *extra: str) -> None:
    out.mkdir()  # the tlog goes inside --out, which the runner creates only after opening it
    rc = cli_main(
        [
            "run",
            "paper",
            "--set",
            "duration_s=2",
            "--seed",
            str(seed),
            "--out",
            str(out),
            "--tlog",
            str(out / "run.tlog"),
            "--quiet",
            "--no-figures",
            *extra,
        ]
    )
    assert rc == 0


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("cli")
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        _cli(base / name, seed)
    return base


def test_same_scenario_and_seed_give_byte_identical_outputs(cli_runs):
    a, b, c = (cli_runs / n for n in "abc")
    assert (a / "run.tlog").read_bytes() == (b / "run.tlog").read_bytes()
    assert (a / "metrics.csv").read_bytes() == (b / "metrics.csv").read_bytes()
    assert (a / "run.tlog").read_bytes() != (c / "run.tlog").read_bytes()
    assert (a / "metrics.csv").read_bytes() != (c / "metrics.csv").read_bytes()
    rows = (a / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 21


def test_cli_tlog_is_complete_and_in_simulated_time(cli_runs):
    import json

    a = cli_runs / "a"
    summary = json.loads((a / "summary.json").read_text())
    records = read_tlog(a / "run.tlog")
    assert summary["tlog"]["frames"] == len(records)
    assert len(records) == sum(summary["stats"]["mavlink_frames"].values())
    stamps = [t for t, _ in records]
    assert stamps[0] == 0 and stamps[-1] == 2_000_000 and stamps == sorted(stamps)
    # the CLI run is the library run: same frames as a tapped CoSimulation of the same seed
    prm = scenarios.load("paper", ["duration_s=2"]).params
    seen: list[tuple[int, bytes]] = []
    CoSimulation(prm, 3, taps=[lambda t, _l, b, _o: seen.extend((t, f) for f in b.frames())]).run()
    assert records == seen


def test_kernel_mode_refuses_tlog(tmp_path, capsys):
    rc = cli_main(
        [
            "run",
            "paper",
            "--mode",
            "kernel",
            "--set",
            "duration_s=0.1",
            "--out",
            str(tmp_path),
            "--tlog",
            str(tmp_path / "k.tlog"),
            "--quiet",
            "--no-figures",
        ]
    )
    assert rc == 2
    assert "--tlog" in capsys.readouterr().err
