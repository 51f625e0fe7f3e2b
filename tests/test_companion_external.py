"""Outside companions in the swarm (issue 13): `--companion` flags and their errors,
`cosim run` refusing outside parts, and a mixed swarm — 5 built-in MAPs and 3 flown by
examples/paper_companion.py in a subprocess — that forms and stays connected at --speed 1.
With centers = consensus (issue 21) a mixed swarm of 3 built-in and 3 outside MAPs agrees
on the centres, and on the truth, with no ground station on the air. The companion logs
when its ports are connected and when they go silent, and ends by itself (status 0) a
few seconds after the server stops; at --duration-s; at once on Ctrl-C (status 130).
"""

from __future__ import annotations

import ast
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from cosim.app.cli import main
from tests.serve_client import REPO, Server, allocate_block

SWARM = ("L=8", "M=200", "k=1")
OUTSIDE = (5, 6, 7)
DURATION_S = 33.0  # one component from 13 s at the latest: connected for the last 20 s

# centers = consensus: 6 MAPs over one cloud of 60 MSDs, each MAP within r of all others
# (ideal radio, r = 60 m; the formation spans some 45 m) so that push-sum converges
# within an epoch of 10 rounds; every MSD is served, so the agreed centre is the truth
# (the mean of all MSDs at the epoch's start). Epochs of 1 s; 6 s at --speed 1.
EPOCH_S = 1.0
CONSENSUS_SWARM = (
    "L=6", "M=60", "k=1", "msd_means_m=[[0.0, 0.0]]", "msd_vars_m2=[[100.0, 100.0]]",
    "group_goals_m=[[0.0, 0.0]]", "init_pos_box_m=[-10.0, 10.0]", "radio_model='ideal'",
    "r=60.0", f"consensus_epoch_s={EPOCH_S}",
)  # fmt: skip
CONSENSUS_OUTSIDE = (3, 4, 5)
CONSENSUS_DURATION_S = 6.0
CONSENSUS_SPEED = 1.0
MIN_EPOCHS = 3  # checked: the whole epochs from when every MAP beacons consensus totals
AGREE_M = 0.1  # every MAP's centre within this of every other's, per checked epoch
TRUTH_M = 0.5  # and of the truth at the epoch's start

COMPANION = REPO / "examples" / "paper_companion.py"
QUIET_EXIT_S = 2.0  # the companion's --quiet-exit-s in the runs below
EXIT_SLACK_S = 3.0  # ... and it has exited this much later than that after the server


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["run", "paper", "--companion", "external"], "cosim serve"),
        (["run", "paper", "--vehicle", "0=udpin:127.0.0.1:14560"], "real time"),
        (["serve", "paper", "--companion", "builtin"], "--companion"),
        (["serve", "paper", "--companion", "1,x=external"], "'x'"),
        (["serve", "paper", "--companion", "80=external"], "0 … 79"),
        (["serve", "paper", "--vehicle", "3"], "I=URL"),
        (["serve", "paper", "--vehicle", "3=ftp://x"], "connection string"),
        (["serve", "paper", "--vehicle", "3=udpin:127.0.0.1:1,origin=1"], "origin=1"),
        (["serve", "paper", "--vehicle", "3=udpin:127.0.0.1:1,origin=1,nan"], "finite"),
        (["serve", "paper", "--vehicle", "3=udpin:h:1", "--vehicle", "3=udpin:h:2"], "already"),
        (["serve", "paper", "--vehicle", "3,4=udpin:h:1"], "one MAP id"),
        (["serve", "paper", "--radio-base-port", "65500"], "--radio-base-port"),
    ],
)
def test_bad_outside_flags_one_line_exit_2(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cosim: error:"), err
    assert needle in err[0], err


def test_help_names_the_flags():
    out = subprocess.run(
        [sys.executable, "-m", "cosim", "serve", "--help"], capture_output=True, text=True,
        cwd=REPO, timeout=60,
    ).stdout  # fmt: skip
    for flag in ("--radio-base-port", "--companion", "--vehicle", "origin=N,E", "16540"):
        assert flag in out, f"{flag} not in cosim serve --help"


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    """The mixed swarm's run: server and example companion, both to the end."""
    root = tmp_path_factory.mktemp("mixed")
    ids = ",".join(map(str, OUTSIDE))
    server = Server(
        "paper", root, sets=SWARM, duration_s=DURATION_S, speed=1.0,
        extra=("--companion", f"{ids}=external", "--tlog", str(root / "run.tlog")),
    )  # fmt: skip
    log, end = _fly_with_companion(server, ["paper", *_sets(SWARM), "--maps", ids], DURATION_S)
    return {"summary": server.summary(), "metrics": server.metrics(), "log": log,
            "tlog": root / "run.tlog", "end": end}  # fmt: skip


def _sets(overrides) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


def _fly_with_companion(server, args: list[str], duration_s: float) -> tuple[str, tuple]:
    """Start examples/paper_companion.py (`args` + the server's ports) for a started
    server, run both to the end; the companion's log and how it ended (`_companion_end`)."""
    companion = subprocess.Popen(
        [sys.executable, str(REPO / "examples" / "paper_companion.py"), *args,
         "--vehicle-base-port", str(server.vehicle_base),
         "--radio-base-port", str(server.radio_base),
         "--duration-s", str(duration_s + 120), "--quiet-exit-s", str(QUIET_EXIT_S), "-v"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        server.wait_ready()
        rc = server.wait_exit(duration_s + 60)
        end = _companion_end(companion)
    finally:
        log = _stop_companion(server, companion)
    assert rc == 0, f"cosim serve exit {rc}\n{server.output()}"
    return log, end


def _companion_end(companion: subprocess.Popen) -> tuple[int | None, float]:
    """Once the server has exited: the companion's exit status and how long after the
    server's exit it came (None, inf: not within QUIET_EXIT_S + EXIT_SLACK_S)."""
    since = time.monotonic()
    try:
        rc = companion.wait(timeout=QUIET_EXIT_S + EXIT_SLACK_S)
    except subprocess.TimeoutExpired:
        return None, math.inf
    return rc, time.monotonic() - since


def _stop_companion(server: Server, companion: subprocess.Popen) -> str:
    """Stop both (the companion with SIGINT if it is still running); its log."""
    server.stop()
    if companion.poll() is None:
        companion.send_signal(signal.SIGINT)
    return companion.communicate(timeout=20)[1]


def test_mixed_swarm_forms_and_stays_connected(mixed):
    """Gathering may join and split a few times (the outside companions run on the wall
    clock, so when differs from run to run); then one component to the end, from 13 s
    at the latest (the built-in swarm of this seed: from about 10 s): connected for the
    last 20 s at least."""
    rows = mixed["metrics"]
    trace = [(r["t_s"], r["components"]) for r in rows[::10]]
    split = [r["t_s"] for r in rows if r["components"] != 1]
    stays_from = max(split, default=-0.1) + 0.1
    assert stays_from <= 13.0, f"not one component from 13 s on: split at {split[-1:]}; {trace}"
    assert rows[-1]["t_s"] - stays_from >= 20.0 - 1e-9, trace
    assert all(r["alive_maps"] == 8 for r in rows), "a MAP failed"
    assert rows[-1]["maps_taken_over"] == len(OUTSIDE), rows[-1]
    assert rows[-1]["t_s"] >= DURATION_S - 1e-9, rows[-1]


def test_outside_and_builtin_companions_hear_each_other(mixed):
    s = mixed["summary"]
    rp = s["stats"]["radio_ports"]
    delivered = {(r[0], r[1]): r[3] for r in rp["links"]}  # [sender, receiver, sent, delivered…
    out_to_in = sum(v for (a, b), v in delivered.items() if a in OUTSIDE and b not in OUTSIDE)
    in_to_out = sum(v for (a, b), v in delivered.items() if a not in OUTSIDE and b in OUTSIDE)
    assert out_to_in > 100 and in_to_out > 100, (out_to_in, in_to_out)
    for i in OUTSIDE:  # each outside companion beaconed through its radio port
        assert rp["per_map"][str(i)]["frames in"] > 0.8 * 10 * DURATION_S * 0.8, rp["per_map"]
    takeovers = {e["maps"][0] for e in s["events"] if e["kind"] == "takeover"}
    assert takeovers == set(OUTSIDE), s["events"][:20]
    assert "beacons heard" in mixed["log"], mixed["log"][-2000:]


def test_tlog_counts_who_heard_whom_both_ways(mixed):
    """RXCOUNT reports (what `cosim replay` rebuilds per-link delivery from) cover the
    outside MAPs too: as receivers of built-in beacons and as senders heard by built-in MAPs."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(mixed["tlog"]), dialect="common")
    heard: dict[int, set[int]] = {}
    while (m := log.recv_match(type="DEBUG_FLOAT_ARRAY")) is not None:
        if m.name != "RXCOUNT":
            continue
        pairs = list(zip(m.data[0::2], m.data[1::2], strict=True))
        heard.setdefault(int(m.array_id), set()).update(int(s) for s, n in pairs if n > 0)
    outside, inside = set(OUTSIDE), set(range(8)) - set(OUTSIDE)
    assert any(heard.get(i, set()) & inside for i in outside), heard
    assert any(heard.get(i, set()) & outside for i in inside), heard


def test_maps_without_builtin_controller_stay_silent_in_the_engine():
    """`CoSimulation.builtin`: the MAPs without it never beacon, act or send a companion
    HEARTBEAT; the others fly as before (in-process, 2 simulated seconds)."""
    from cosim.scenarios import load
    from cosim.sim.engine import CoSimulation

    params = load("paper", [*SWARM, "duration_s=2.0"]).params
    builtin = np.ones(params.L, dtype=bool)
    builtin[list(OUTSIDE)] = False
    sim = CoSimulation(params, 0, builtin=builtin)
    sim.run()
    sender, _, _ = sim.medium.counters.pairs()
    assert len(sender) and not set(sender.tolist()) & set(OUTSIDE), sender
    assert not sim.controllers.has_telemetry[list(OUTSIDE)].any()
    assert sim.controllers.has_telemetry[[0, 1, 2, 3, 4]].all()
    beats = sim.endpoint.counters["companion_heartbeats"]
    assert beats == (8 - len(OUTSIDE)) * 3, beats  # at t = 0, 1, 2 s from the 5 built-in


# ----------------------------------------------------------------- centers = consensus


@pytest.fixture(scope="module")
def consensus_mixed(tmp_path_factory):
    """The mixed consensus swarm's run (`CONSENSUS_SWARM`): server and example companion
    with --centers consensus, both to the end; the companion's log and the tlog."""
    root = tmp_path_factory.mktemp("consensus")
    ids = ",".join(map(str, CONSENSUS_OUTSIDE))
    server = Server(
        "paper-consensus", root, sets=CONSENSUS_SWARM, duration_s=CONSENSUS_DURATION_S,
        speed=CONSENSUS_SPEED,
        extra=("--companion", f"{ids}=external", "--tlog", str(root / "run.tlog")),
    )  # fmt: skip
    args = ["paper-consensus", *_sets(CONSENSUS_SWARM), "--maps", ids, "--centers", "consensus"]
    log, end = _fly_with_companion(server, args, CONSENSUS_DURATION_S)
    systems, beacons = set(), []
    for m in _tlog_frames(root / "run.tlog"):
        systems.add(m.get_srcSystem())
        if m.get_type() == "DEBUG_FLOAT_ARRAY" and m.name == "BEACON":
            beacons.append((m.time_usec / 1e6, int(m.array_id), np.array(m.data)))
    return {"log": log, "systems": systems, "beacons": beacons, "end": end}


def _tlog_frames(path):
    """Every message of a tlog (pymavlink, common dialect)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="common")
    while (m := log.recv_match()) is not None:
        if m.get_type() != "BAD_DATA":
            yield m


def _agreed_per_epoch(beacons, k: int) -> dict[int, dict[int, np.ndarray]]:
    """{epoch: {MAP: (k, 2)}} read off the air (`beacons`: (t, MAP, data), tlog order):
    the ratio of what each MAP pushed in its last round of the epoch — the difference of
    the running totals of its last two beacons of that epoch — which is its running ratio
    then, what its estimates become at the next epoch (built-in and outside MAPs alike)."""
    from cosim.core.params import CONSENSUS_FIRST

    first = CONSENSUS_FIRST + 1
    totals: dict[tuple[int, int], list[np.ndarray]] = {}
    for _, i, data in beacons:
        epoch_no = int(data[CONSENSUS_FIRST])  # epoch + 1; 0: no consensus data
        if epoch_no >= 1:
            totals.setdefault((epoch_no - 1, i), []).append(data[first : first + 3 * k])
    out: dict[int, dict[int, np.ndarray]] = {}
    for (e, i), t in totals.items():
        if len(t) >= 2:
            push = (t[-1] - t[-2]).reshape(k, 3)
            out.setdefault(e, {})[i] = push[:, :2] / push[:, 2:3]
    return out


def _truth_at_epoch_starts(epochs) -> dict[int, np.ndarray]:
    """The true centres (the centralised Lloyd step on all MSDs) at each epoch's start:
    the MSDs move alone, so an in-process run of the same scenario and seed has them."""
    from cosim.scenarios import load
    from cosim.sim.engine import CoSimulation

    scn = load("paper-consensus", [*CONSENSUS_SWARM, f"duration_s={CONSENSUS_DURATION_S}"])
    truth: dict[int, np.ndarray] = {}

    def keep(snap) -> None:
        e = round(snap.t_s / EPOCH_S)
        if e in epochs and abs(snap.t_s - e * EPOCH_S) < 1e-9:
            truth[e] = np.array(snap.world.centers, dtype=float)

    CoSimulation(scn.params, scn.seed or 0).run(on_sample=keep)
    return truth


def _first_totals_s(beacons) -> dict[int, float]:
    """Per MAP, the stamp of its first beacon that carries consensus totals [s]."""
    from cosim.core.params import CONSENSUS_FIRST

    first: dict[int, float] = {}
    for t, i, data in beacons:
        if data[CONSENSUS_FIRST] >= 1:
            first.setdefault(i, t)
    return first


def _checked_epochs(beacons, epoch_s: float) -> range:
    """The whole epochs of the run from the first beacon instant at which every MAP had
    beaconed consensus totals (the companion joins once it is up: later on a busy
    machine; a MAP that joins within an epoch has too few rounds left to agree)."""
    first = _first_totals_s(beacons)
    assert sorted(first) == list(range(6)), sorted(first)
    joined_s = max(first.values())
    return range(math.ceil(joined_s / epoch_s - 1e-9), round(CONSENSUS_DURATION_S / epoch_s))


def test_mixed_consensus_swarm_agrees_on_the_truth(consensus_mixed):
    """In every checked epoch (at least MIN_EPOCHS) all 6 MAPs — 3 built-in, 3 flown by
    the example companion with --centers consensus — pushed the same centre within
    AGREE_M, and that centre is the truth at the epoch's start within TRUTH_M: the
    outside MAPs' statistics (from their MSDS reports) count, and their totals reach the
    built-in MAPs and back."""
    beacons = consensus_mixed["beacons"]
    checked = _checked_epochs(beacons, EPOCH_S)
    assert len(checked) >= MIN_EPOCHS, f"the companion joined late: epochs {checked}"
    agreed = _agreed_per_epoch(beacons, k=1)
    truth = _truth_at_epoch_starts(set(checked))
    for e in checked:
        got = agreed.get(e, {})
        assert sorted(got) == list(range(6)), (e, sorted(got))
        est = np.stack([got[i] for i in range(6)])  # (MAP, k, 2)
        spread = np.hypot(*(est - est.mean(axis=0)).transpose(2, 0, 1)).max()
        error = np.hypot(*(est - truth[e][None]).transpose(2, 0, 1)).max()
        table = {i: got[i].round(3).tolist() for i in got}
        assert spread <= AGREE_M, (e, spread, table)
        assert error <= TRUTH_M, (e, error, truth[e].round(3).tolist(), table)


def test_consensus_run_has_no_ground_station_and_outside_totals(consensus_mixed):
    """No frame of system 255 (the ground station) on any link of the tlog; every MAP's
    beacons carry consensus totals; each outside companion took an MSDS set, and made a
    round and a beacon of it, at (nearly) every beacon instant from its first."""
    from cosim.core.params import CONSENSUS_FIRST

    systems = consensus_mixed["systems"]
    assert 255 not in systems and len(systems) > 1, sorted(systems)
    first = _first_totals_s(consensus_mixed["beacons"])
    assert sorted(first) == list(range(6)), sorted(first)
    counts = _companion_counts(consensus_mixed["log"])
    for i in CONSENSUS_OUTSIDE:
        on_air = sum(1 for _, j, d in consensus_mixed["beacons"] if j == i and d[CONSENSUS_FIRST])
        instants = (CONSENSUS_DURATION_S - first[i]) / 0.1  # beacon period
        c = counts.get(i, {})
        assert c.get("MSDS sets", 0) >= max(on_air, 0.8 * instants), (i, on_air, counts)
        assert c.get("beacons sent", 0) >= c["MSDS sets"], counts  # a beacon per set


def _companion_counts(log: str) -> dict[int, dict[str, int]]:
    """The counters the example companion logs per MAP at its end."""
    found = re.findall(r"^paper_companion: MAP (\d+): (\{.*\})$", log, flags=re.MULTILINE)
    return {int(i): ast.literal_eval(d) for i, d in found}


# ----------------------------------------------------------------- the companion's life


@pytest.mark.parametrize(
    "run, maps", [("mixed", "MAPs 5–7"), ("consensus_mixed", "MAPs 3–5")]
)  # fmt: skip
def test_companion_logs_its_ports_and_exits_after_the_server(request, run, maps):
    """Connected once (every vehicle and radio port heard), each port's silence once the
    server stopped, then exit 0 by itself within QUIET_EXIT_S (+ slack) of the server's
    exit, saying why; no traceback."""
    r = request.getfixturevalue(run)
    rc, after_s = r["end"]
    log = r["log"]
    assert rc == 0 and after_s <= QUIET_EXIT_S + EXIT_SLACK_S, (rc, after_s, log[-2000:])
    lines = log.splitlines()
    assert lines.count(f"paper_companion: {maps} connected: vehicle and radio ports heard") == 1
    ids = CONSENSUS_OUTSIDE if run == "consensus_mixed" else OUTSIDE
    for i in ids:
        for link in ("vehicle", "radio"):
            silent = f"paper_companion: warning: MAP {i}: {link} port silent for 1 s"
            assert silent in lines, (silent, log[-2000:])
    assert lines[-1] == f"paper_companion: exiting: the ports of {maps} silent for 2 s", lines[-5:]
    assert "Traceback" not in log


def _companion(*extra: str) -> subprocess.Popen:
    """The example companion for MAP 0 of a server that is not there (free ports)."""
    base = allocate_block()
    return subprocess.Popen(
        [sys.executable, str(COMPANION), "paper", "--set", "L=8", "--maps", "0",
         "--vehicle-base-port", str(base), "--radio-base-port", str(base + 100), *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def test_companion_ends_at_its_duration_and_waits_for_a_server_never_heard():
    """No server: it keeps trying (no quiet exit before a port was heard) until
    --duration-s, then exits 0 and says so."""
    t0 = time.monotonic()
    proc = _companion("--duration-s", "1.5", "--quiet-exit-s", "0.5")
    _, log = proc.communicate(timeout=60)
    assert proc.returncode == 0, log
    assert log.splitlines()[-1] == "paper_companion: exiting: --duration-s 1.5 s over", log
    assert "connected" not in log and "silent" not in log and "Traceback" not in log
    assert time.monotonic() - t0 >= 1.5


def test_companion_ctrl_c_exits_at_once_with_130():
    """SIGINT while it runs: status 130 (128 + SIGINT, as `cosim serve`) within a second,
    "interrupted" logged, no traceback."""
    proc = _companion()
    killer = threading.Timer(60, proc.kill)  # a hung companion fails, not the run
    killer.start()
    try:
        line = proc.stderr.readline()  # "centres: ground (seed 0)": it is running
        assert line.startswith("paper_companion: centres:"), line
        time.sleep(0.3)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=5)
        took_s = time.monotonic() - t0
        log = line + proc.stderr.read()
    finally:
        killer.cancel()
        proc.kill()
    assert rc == 130 and took_s < 1.0, (rc, took_s, log)
    assert "paper_companion: interrupted: exiting" in log and "Traceback" not in log, log
