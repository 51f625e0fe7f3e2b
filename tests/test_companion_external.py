"""Outside companions in the swarm (issue 13): `--companion` flags and their errors,
`cosim run` refusing outside parts, and a mixed swarm — 5 built-in MAPs and 3 flown by
examples/paper_companion.py in a subprocess — that forms and stays connected at --speed 1.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from cosim.app.cli import main
from tests.serve_client import REPO, Server

SWARM = ("L=8", "M=200", "k=1")
OUTSIDE = (5, 6, 7)
DURATION_S = 33.0  # one component from 13 s at the latest: connected for the last 20 s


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
    companion = subprocess.Popen(
        [sys.executable, str(REPO / "examples" / "paper_companion.py"), "paper",
         *[a for s in SWARM for a in ("--set", s)], "--maps", ids,
         "--vehicle-base-port", str(server.vehicle_base),
         "--radio-base-port", str(server.radio_base),
         "--duration-s", str(DURATION_S + 120), "-v"],  # ended by SIGINT below
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        server.wait_ready()
        rc = server.wait_exit(DURATION_S + 60)
    finally:
        server.stop()
        companion.send_signal(signal.SIGINT)  # it logs what it did, then ends
        _, log = companion.communicate(timeout=20)
    assert rc == 0, f"cosim serve exit {rc}\n{server.output()}"
    return {"summary": server.summary(), "metrics": server.metrics(), "log": log,
            "tlog": root / "run.tlog"}  # fmt: skip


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
