"""MAVLink addressing past 254 MAPs: one MAVLink network (and one tlog) per 254 MAPs.

MAP i is system `sysid_of(i)` on network `network_of(i)`; a run's tlog is one file per
network (run.tlog, run.net1.tlog, …), each a standard tlog. A 600-MAP run must give every
frame to exactly one MAP in the files (read with pymavlink) and in `cosim replay`; the
co-simulation itself must not care how many networks there are.
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink import mavutil

from cosim import scenarios
from cosim.app.cli import main
from cosim.app.runner import run_scenario
from cosim.core.params import Params
from cosim.mavlink.messages import (
    GCS_SYSID,
    MAX_SYSID,
    map_index,
    network_of,
    networks_for,
    sysid_of,
)
from cosim.mavlink.tlog import TlogWriter, network_of_path, network_path, network_paths
from cosim.mavlink.tlog_networks import network_files
from cosim.observe.replay import replay
from cosim.sim.engine import CoSimulation
from cosim.sim.kernel import Kernel
from tests.rrd_read import read_rrd

L_BIG = 600  # three networks: 254 + 254 + 92 MAPs
FILES = ("run.tlog", "run.net1.tlog", "run.net2.tlog")


def scaled(L: int, *extra: str) -> list[str]:
    """Overrides of a paper-like world for L MAPs: every length of the MSD population and
    the initial box scaled by √(L/80), areas by L/80 (as scenarios/scale-1000.toml)."""
    k, d = math.sqrt(L / 80), Params()

    def points(xs, c: float) -> str:
        return "[" + ", ".join("[" + ", ".join(repr(v * c) for v in x) + "]" for x in xs) + "]"

    lo, hi = d.init_pos_box_m
    return [
        f"L={L}",
        f"msd_means_m={points(d.msd_means_m, k)}",
        f"msd_vars_m2={points(d.msd_vars_m2, k * k)}",
        f"group_goals_m={points(d.group_goals_m, k)}",
        f"init_pos_box_m=[{lo * k!r}, {hi * k!r}]",
        *extra,
    ]


class Capture:
    """World state at every sample of the run that writes the tlogs."""

    def __init__(self) -> None:
        self.snaps: list[dict] = []

    def on_sample(self, snap) -> None:
        self.snaps.append(
            {"t": snap.t_s, "q": snap.world.q.copy(), "alive": snap.world.alive.copy()}
        )

    def close(self) -> None:
        pass


def read_with_pymavlink(path: Path) -> list:
    """Every message of a tlog as pymavlink's own tlog reader gives it."""
    conn = mavutil.mavlink_connection(str(path))
    out = []
    while (msg := conn.recv_match()) is not None:
        out.append(msg)
    conn.close()
    return out


@pytest.fixture(scope="module")
def big(tmp_path_factory) -> SimpleNamespace:
    """A 1 s co-simulated run of 600 MAPs (3000 MSDs) with --tlog, and its replay."""
    tmp = tmp_path_factory.mktemp("networks")
    scenario = scenarios.load("paper", scaled(L_BIG, "M=3000", "duration_s=1.0"))
    cap = Capture()
    tlog = tmp / "run.tlog"
    run_scenario(scenario, 0, tmp, "cosim", observers=[cap], tlog=tlog, figures=False)
    rrd = tmp / "replay.rrd"
    return SimpleNamespace(
        tmp=tmp, tlog=tlog, snaps=cap.snaps, stats=replay(tlog, rrd), data=read_rrd(rrd)
    )


@pytest.fixture(scope="module")
def messages(big) -> dict[int, list]:
    """{network: messages} of the 600-MAP run's files, read with pymavlink."""
    return {g: read_with_pymavlink(big.tmp / name) for g, name in enumerate(FILES)}


# ---------------------------------------------------------------- identities


def test_network_and_sysid_name_every_map_once():
    i = np.arange(10_000)
    net, sysid = network_of(i), sysid_of(i)
    assert sysid.min() == 1 and sysid.max() == MAX_SYSID
    np.testing.assert_array_equal(map_index(net, sysid), i)
    assert len({(int(g), int(s)) for g, s in zip(net, sysid, strict=True)}) == len(i)
    assert int(network_of(253)) == 0 and int(network_of(254)) == 1  # 254 MAPs per network
    assert int(network_of(-1)) == -1  # a frame of every network stays one
    assert [networks_for(n) for n in (1, 254, 255, 508, 509, 10_000)] == [1, 1, 2, 2, 3, 40]


def test_sibling_names(tmp_path):
    run = tmp_path / "run.tlog"
    assert network_path(run, 0) == run and network_path(run, 2) == tmp_path / "run.net2.tlog"
    assert [network_of_path(network_path(run, g)) for g in (0, 1, 12)] == [0, 1, 12]
    for g in (0, 1, 3):
        network_path(run, g).write_bytes(b"")
    (tmp_path / "other.net1.tlog").write_bytes(b"")  # another run's: not a sibling
    assert network_paths(run) == {g: network_path(run, g) for g in (0, 1, 3)}
    assert network_files([network_path(run, 3)]) == {3: network_path(run, 3)}  # one alone


# ---------------------------------------------------------------- (a) the files


def test_a_600_maps_three_standard_tlogs(big, messages):
    assert sorted(p.name for p in big.tmp.glob("*.tlog")) == sorted(FILES)
    for g, msgs in messages.items():
        kinds = {m.get_type() for m in msgs}
        assert "BAD_DATA" not in kinds, FILES[g]
        assert {"LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT"} <= kinds


def test_a_each_maps_frames_in_exactly_one_file_and_sysid(big, messages):
    """Every LOCAL_POSITION_NED of (file g, system s) carries MAP map_index(g, s)'s own
    position (so the pair names that MAP and no other), and every MAP is one pair."""
    q_at = {round(s["t"] * 1e6): s["q"].astype(np.float32) for s in big.snaps}
    pairs: dict[int, set[tuple[int, int]]] = defaultdict(set)
    checked = 0
    for g, msgs in messages.items():
        for m in msgs:
            if m.get_type() != "LOCAL_POSITION_NED" or m.get_srcComponent() != 1:
                continue
            i = int(map_index(g, m.get_srcSystem()))
            pairs[i].add((g, m.get_srcSystem()))
            t_us = round(m._timestamp * 1e6)
            if t_us in q_at:  # a sample time: the run's own position, as float32
                got = np.array([m.x, m.y], dtype=np.float32)
                where = f"{FILES[g]} system {m.get_srcSystem()} at {t_us} µs"
                assert (got == q_at[t_us][i]).all(), f"{where} is not MAP {i}"
                checked += 1
    assert sorted(pairs) == list(range(L_BIG))
    assert all(len(p) == 1 for p in pairs.values())
    assert checked == L_BIG * len(big.snaps)


def test_a_setpoints_heartbeats_beacons_and_reports_in_their_maps_file(messages):
    """Setpoints to, heartbeats of, beacons and RXCOUNT reports of a MAP sit in its
    network's file; the ground station's frames are in every file."""
    centres = {}
    for g, msgs in messages.items():
        n_here = min(MAX_SYSID, L_BIG - MAX_SYSID * g)
        seen = defaultdict(set)
        for m in msgs:
            kind, src = m.get_type(), m.get_srcSystem()
            if kind == "DEBUG_FLOAT_ARRAY" and src == GCS_SYSID:
                seen["centres"].add(m._timestamp)
                continue
            if kind == "DEBUG_FLOAT_ARRAY":
                assert int(network_of(m.array_id)) == g, (FILES[g], m.name, m.array_id)
                assert src == int(sysid_of(m.array_id)), (FILES[g], m)
                seen[m.name].add(m.array_id)
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                seen["setpoint"].add(m.target_system)
            elif kind == "HEARTBEAT":
                seen[f"heartbeat {m.get_srcComponent()}"].add(src)
        ids = set(range(MAX_SYSID * g, MAX_SYSID * g + n_here))
        assert seen["BEACON"] == ids and seen["RXCOUNT"] == ids, FILES[g]
        for key in ("setpoint", "heartbeat 1", "heartbeat 191"):
            assert seen[key] == set(range(1, n_here + 1)), (FILES[g], key)
        centres[g] = seen["centres"]
    assert centres[0] and centres[0] == centres[1] == centres[2]


# ---------------------------------------------------------------- (b) the replay


def test_b_replay_recovers_every_maps_trajectory(big):
    assert big.stats["maps"] == L_BIG and big.stats["networks"] == 3
    assert big.stats["samples"] == len(big.snaps) == 11
    _, positions = big.data["/world/maps"]["Points3D:positions"]
    _, labels = big.data["/world/maps"]["Points3D:labels"]
    for snap, pos, lab in zip(big.snaps, positions, labels, strict=True):
        assert lab == [str(k) for k in range(L_BIG)]
        assert snap["alive"].all()
        np.testing.assert_array_equal(np.array(pos)[:, :2], snap["q"].astype(np.float32))
        np.testing.assert_array_equal(np.array(pos)[:, 2], 20.0)


def test_b_replay_cli_reads_the_networks(big, capsys):
    """From the first file alone (siblings found), or every file named, as one line; a
    sibling alone replays its own network's MAPs."""
    for k, argv in enumerate(([str(big.tlog)], [str(big.tmp / f) for f in FILES])):
        out = big.tmp / f"cli{k}.rrd"
        assert main(["replay", *argv, "--rrd", str(out), "--sample-period", "0.5"]) == 0
        line = capsys.readouterr().out
        assert "600 MAPs, 3 samples over 1.0 s from 3 MAVLink networks" in line, line
    stats = replay(big.tmp / FILES[1], big.tmp / "net1.rrd")
    assert stats["maps"] == MAX_SYSID and stats["networks"] == 1
    _, labels = read_rrd(big.tmp / "net1.rrd")["/world/maps"]["Points3D:labels"]
    assert labels[-1] == [str(k) for k in range(MAX_SYSID, 2 * MAX_SYSID)]


# ---------------------------------------------------------------- (c) ideal = kernel


def _trajectory(sim) -> list[tuple]:
    out = []

    def hook(snap):
        idx = snap.alive_idx
        out.append((snap.t_s, idx.copy(), snap.world.q[idx].copy(), snap.world.p[idx].copy()))

    sim.run(on_sample=hook)
    return out


def test_c_ideal_cosimulation_equals_the_kernel_at_300_maps(tmp_path):
    """paper-ideal scaled to 300 MAPs (two networks), with a failure and a tlog: the
    co-simulation's trajectory is the kernel's, bit for bit."""
    overrides = scaled(300, "M=1500", "duration_s=0.5", "failures=[{t_s=0.2, fraction=0.2}]")
    prm = scenarios.load("paper-ideal", overrides).params
    writer = TlogWriter(tmp_path / "run.tlog")
    cos = _trajectory(CoSimulation(prm, 7, [lambda t, _l, b, owner: writer.write(t, b, owner)]))
    writer.close()
    ker = _trajectory(Kernel(prm, 7))
    assert len(cos) == len(ker) == 6 and len(writer.paths) == 2
    for (tc, ic, qc, pc), (tk, ik, qk, pk) in zip(cos, ker, strict=True):
        assert tc == pytest.approx(tk, abs=1e-12)
        np.testing.assert_array_equal(ic, ik)
        np.testing.assert_array_equal(qc, qk, err_msg=f"t = {tc}")
        np.testing.assert_array_equal(pc, pk, err_msg=f"t = {tc}")
    assert len(cos[-1][1]) == 240 and (cos[-1][1] >= MAX_SYSID).sum() > 0  # failed and survived
    assert np.abs(cos[-1][2] - cos[0][2][cos[-1][1]]).max() > 0.1  # they did fly


# ---------------------------------------------------------------- (d) ≤ 254 MAPs


@pytest.mark.parametrize("L", [80, 254, 255])
def test_d_one_file_up_to_254_maps_and_the_same_bytes(tmp_path, L):
    """Up to 254 MAPs: one file, byte for byte what a writer that ignores owners writes
    (the tlog of before networks); 255: a second file holding the one MAP past 254."""
    prm = scenarios.load("paper", [f"L={L}", "M=500", "duration_s=0.3"]).params
    split, single = TlogWriter(tmp_path / "run.tlog"), TlogWriter(tmp_path / "old.tlog")
    taps = [
        lambda t, _l, b, owner: split.write(t, b, owner),
        lambda t, _l, b, _owner: single.write(t, b),  # owners ignored: the old writer
    ]
    CoSimulation(prm, 1, taps).run()
    split.close()
    single.close()
    files = sorted(p.name for p in tmp_path.glob("run*.tlog"))
    if L <= MAX_SYSID:
        assert files == ["run.tlog"]
        assert (tmp_path / "run.tlog").read_bytes() == (tmp_path / "old.tlog").read_bytes()
        return
    assert files == ["run.net1.tlog", "run.tlog"]
    late = read_with_pymavlink(tmp_path / "run.net1.tlog")
    assert {m.get_srcSystem() for m in late} == {1, GCS_SYSID}  # MAP 254, and the GCS
    assert all(m.array_id == MAX_SYSID for m in late if m.get_type() == "DEBUG_FLOAT_ARRAY"
               and m.get_srcSystem() != GCS_SYSID)  # fmt: skip
