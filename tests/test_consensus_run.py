"""`centers = "consensus"` and `ground_outage` in whole runs: the kernel equals the
co-simulation bit for bit on paper-ideal; a consensus run's tlog has no ground-station
frame and its beacons carry the running totals (pymavlink reads them back); a ground
outage stops exactly the ground traffic; the MAPs agree; bad keys get one line.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from cosim import scenarios
from cosim.core.params import CONSENSUS_FIRST
from cosim.mavlink.messages import BEACON_NAME, CENTERS_NAME, GCS_SYSID
from cosim.mavlink.tlog import TlogWriter
from cosim.sim.engine import CoSimulation
from cosim.sim.kernel import Kernel

SMALL = ["L=30", "M=600", "duration_s=3.0"]


def _run(sim) -> tuple[list, list]:
    """(per-sample trajectories, samples) of a run."""
    traj = []

    def hook(snap):
        idx = snap.alive_idx
        traj.append((idx.copy(), snap.world.q[idx].copy(), snap.world.p[idx].copy(),
                     snap.centers_held()))  # fmt: skip

    return traj, sim.run(on_sample=hook).samples


def test_kernel_equals_the_cosimulation_bit_for_bit_with_consensus():
    """paper-ideal with consensus (epochs of 0.5 s: five agreements) and 20 % failing at
    1.2 s: positions, velocities, every MAP's centres and every metric, bit for bit."""
    overrides = [*SMALL, 'centers="consensus"', "consensus_epoch_s=0.5",
                 "failures=[{t_s=1.2, fraction=0.2}]"]  # fmt: skip
    prm = scenarios.load("paper-ideal", overrides).params
    (ct, cs), (kt, ks) = _run(CoSimulation(prm, 5)), _run(Kernel(prm, 5))
    assert len(ct) == len(kt) == 31
    for (ic, qc, pc, hc), (ik, qk, pk, hk) in zip(ct, kt, strict=True):
        np.testing.assert_array_equal(ic, ik)
        np.testing.assert_array_equal(qc, qk)
        np.testing.assert_array_equal(pc, pk)
        np.testing.assert_array_equal(hc[ic], hk[ik])
    assert cs == ks  # every column, the centre columns included
    assert cs[-1].alive_maps == 24 and cs[-1].consensus_bytes_per_s > 0
    assert np.isfinite(ks[-1].center_disagreement_m)
    assert not np.allclose(ct[0][3][0], ct[-1][3][0])  # the centres did move


def test_kernel_equals_the_cosimulation_with_a_ground_outage():
    prm = scenarios.load("paper-ideal", [*SMALL, "ground_outage=1.0"]).params
    (_, cs), (_, ks) = _run(CoSimulation(prm, 2)), _run(Kernel(prm, 2))
    assert cs == ks
    before = [s.center_error_m for s in cs if s.t_s < 1.0]
    after = [s.center_error_m for s in cs if s.t_s > 2.0]
    assert max(before) < 1e-4 < min(after)  # f32 rounding only, then stale centres


def _tlog_messages(path) -> list:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while (m := log.recv_match()) is not None:
        out.append(m)
    return out


def test_a_consensus_run_has_no_ground_station_on_the_air(tmp_path):
    """No frame of system 255 in the tlog; every beacon carries an epoch number and 3k
    running totals that pymavlink reads back; the MAPs fly all the same."""
    prm = scenarios.load("paper-consensus", ["L=20", "M=400", "duration_s=2.0"]).params
    writer = TlogWriter(tmp_path / "run.tlog")
    res = CoSimulation(prm, 1, [lambda t, _l, b, owner: writer.write(t, b, owner)]).run()
    writer.close()
    msgs = _tlog_messages(tmp_path / "run.tlog")
    assert msgs and not [m for m in msgs if m.get_srcSystem() == GCS_SYSID]
    beacons = [m for m in msgs if m.get_type() == "DEBUG_FLOAT_ARRAY" and m.name == "BEACON"]
    assert len(beacons) == 20 * 21  # 20 MAPs, 10 Hz, t = 0 … 2 s
    epochs = {round(m.data[CONSENSUS_FIRST]) for m in beacons}
    assert epochs == {1}  # epoch 0 (5 s long), numbered from 1
    counts = np.array([m.data[CONSENSUS_FIRST + 3 : CONSENSUS_FIRST + 1 + 3 * prm.k : 3]
                       for m in beacons[-20:]])  # fmt: skip
    assert (counts >= 0).all() and counts.sum() > 0
    assert res.stats["consensus"]["bytes_sent"] > 0
    assert not [m for m in msgs if getattr(m, "name", "") == CENTERS_NAME.decode()]
    assert BEACON_NAME.decode() == "BEACON"


def test_a_ground_outage_stops_exactly_the_ground_traffic(tmp_path):
    """Same seed with and without an outage at 1 s: every frame before it is the same;
    from it on, not one CENTERS frame, and the rest of the traffic goes on."""
    base = ["L=12", "M=300", "duration_s=2.0"]
    logs = {}
    for name, extra in (("on", []), ("out", ["ground_outage=1.0"])):
        frames: list = []
        prm = scenarios.load("paper", [*base, *extra]).params
        tap = lambda t, link, b, _o, f=frames: f.extend((t, link, x) for x in b.frames())  # noqa: E731
        CoSimulation(prm, 3, [tap]).run()
        logs[name] = frames
    cut = 1_000_000
    assert [f for f in logs["on"] if f[0] < cut] == [f for f in logs["out"] if f[0] < cut]
    ground_after = [f for f in logs["out"] if f[0] >= cut and f[1] == "ground"]
    assert ground_after == []
    assert [f for f in logs["on"] if f[0] >= cut and f[1] == "ground"]  # it did send before
    radio_after = [f for f in logs["out"] if f[0] >= cut and f[1] == "radio"]
    assert len(radio_after) == 12 * 11  # the beacons go on: 12 MAPs, t = 1.0 … 2.0 s


def test_longer_epochs_agree_better_over_the_bump_radio():
    """paper-consensus at 40 MAPs: 50 rounds an epoch leave the MAPs closer together than
    10 (the lossy, sparse graph mixes slowly: docs/consensus.md), and they still cover."""
    spread = {}
    for epoch_s in (1.0, 5.0):
        overrides = ["L=40", "M=1000", "duration_s=10.0", f"consensus_epoch_s={epoch_s}"]
        samples = CoSimulation(scenarios.load("paper-consensus", overrides).params, 0).run().samples
        late = [s for s in samples if s.t_s >= 5.0]
        spread[epoch_s] = np.mean([s.center_disagreement_m for s in late])
        assert late[-1].coverage > 0.8
    assert spread[5.0] < 0.85 * spread[1.0], spread


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        (['centers="consensus"', "k=18"], "key 'k': value 18 is not allowed: at most 17"),
        (['centers="consensus"', "consensus_epoch_s=0.01"], "key 'consensus_epoch_s'"),
        (['centers="satellite"'], "centers"),
        (["ground_outage=-1"], "ground_outage"),
    ],
)
def test_bad_consensus_keys_get_one_line(overrides, needle):
    sets = [a for o in overrides for a in ("--set", o)]
    r = subprocess.run([sys.executable, "-m", "cosim", "run", "paper", *sets, "--mode", "kernel"],
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_a_map_takes_totals_only_from_neighbours_within_r():
    """The neighbour rule of the consensus: ‖q_j − q_i‖ ≤ r, as the control law's graph."""
    from cosim.sim.agreement import within_range

    me = np.zeros((3, 2))
    them = np.array([[24.0, 0.0], [24.0 + 1e-9, 0.0], [3.0, 4.0]])
    np.testing.assert_array_equal(within_range(me, them, 24.0), [True, False, True])
