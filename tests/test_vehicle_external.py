"""An outside vehicle in the swarm (issue 13): `cosim serve ... --vehicle 3=URL` where URL
reaches a second, real `python -m cosim serve single` process (a PX4-like autopilot on
the ground, disarmed), through a UDP relay in this test that can black the link out or
make it slow and lossy. Its MAP controller arms it, switches it to OFFBOARD (retried until
acknowledged) and flies it into the formation; the swarm sees it where it says it is; a
3 s loss of its HEARTBEAT fails its MAP, its return revives it.

Both scenarios run at once (two pairs of servers, in background jobs as tests/test_serve.py
does), each bounded in time; every subprocess and the relays end with the module.
"""

from __future__ import annotations

import heapq
import random
import selectors
import socket
import threading
import time

import numpy as np
import pytest

from tests.serve_client import OFFBOARD, Client, Job, mav, mode_name, wait_for

SWARM = ("L=8", "M=200", "k=1")
EXTERNAL = 3  # the MAP whose vehicle is the outside one
ORIGIN = (12.0, -7.0)  # its local frame's origin in the swarm frame [m]
H_M = 20.0


class Relay(threading.Thread):
    """UDP between the swarm (which speaks first to `port`) and a vehicle port, both ways,
    with optional loss, delay and a blackout switch."""

    def __init__(self, target: int, loss: float = 0.0, delay_s: float = 0.0, seed: int = 0):
        super().__init__(daemon=True)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.port = self.front.getsockname()[1]
        self.target = ("127.0.0.1", target)
        self.loss, self.delay_s = loss, delay_s
        self.rnd = random.Random(seed)
        self.blackout = threading.Event()
        self.stop_ = threading.Event()
        self.peer = None
        self.counts = {"forwarded": 0, "lost": 0, "blacked out": 0}

    def run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.front, selectors.EVENT_READ, "front")
        sel.register(self.back, selectors.EVENT_READ, "back")
        queue: list = []
        n = 0
        while not self.stop_.is_set():
            wait = 0.05 if not queue else max(0.0, min(0.05, queue[0][0] - time.monotonic()))
            for key, _ in sel.select(wait):
                try:
                    data, addr = key.fileobj.recvfrom(4096)
                except OSError:
                    continue
                if key.data == "front":
                    self.peer = addr
                    out, to = self.back, self.target
                else:
                    out, to = self.front, self.peer
                if to is None:
                    continue
                if self.blackout.is_set():
                    self.counts["blacked out"] += 1
                elif self.rnd.random() < self.loss:
                    self.counts["lost"] += 1
                else:
                    n += 1
                    jitter = self.rnd.uniform(0.5, 1.5) * self.delay_s
                    heapq.heappush(queue, (time.monotonic() + jitter, n, out, data, to))
            while queue and queue[0][0] <= time.monotonic():
                _, _, out, data, to = heapq.heappop(queue)
                try:
                    out.sendto(data, to)
                    self.counts["forwarded"] += 1
                except OSError:
                    pass
        self.front.close()
        self.back.close()


def _sim_time_s(server) -> float:
    """The swarm's simulated time now, from MAP 0's LOCAL_POSITION_NED."""
    with Client.listen(server.api_port(0)) as c:
        lp = c.last("LOCAL_POSITION_NED", 2.0)
        assert lp is not None, "no telemetry from MAP 0"
        return lp.time_boot_ms / 1e3


def _beacons_of(server, i: int, window_s: float) -> list:
    """MAP i's beacons as the other MAPs' radio ports hear them during window_s."""
    clients = []
    for j in range(8):
        if j == i:
            continue
        c = Client.speak_first(server.radio_port(j), source_system=j + 1, source_component=191)
        c.send_heartbeat()
        clients.append(c)
    out = []
    try:
        deadline = time.monotonic() + window_s
        while time.monotonic() < deadline:
            for c in clients:
                m = c.recv("DEBUG_FLOAT_ARRAY", 0.02, cond=lambda m: m.array_id == i)
                if m is not None and m.name == "BEACON":
                    out.append((time.monotonic(), m))
    finally:
        for c in clients:
            c.close()
    return out


def _offboard_for(server, hold_s: float, timeout_s: float) -> tuple[float, list]:
    """Seconds until the vehicle's own HEARTBEATs (its push port, not through the relay)
    show it armed in OFFBOARD for hold_s on end, with what they said meanwhile;
    AssertionError if not within timeout_s."""
    t0, since, said = time.monotonic(), None, []
    with Client.listen(server.api_port(0)) as c:
        while time.monotonic() - t0 < timeout_s:
            m = c.recv("HEARTBEAT", 1.5)
            if m is None:
                continue
            now = time.monotonic() - t0
            flying = m.custom_mode == OFFBOARD and bool(m.base_mode & 128)
            said.append((round(now, 2), mode_name(m.custom_mode), bool(m.base_mode & 128)))
            since = (now if since is None else since) if flying else None
            if since is not None and now - since >= hold_s:
                return since, said
    raise AssertionError(f"not armed in OFFBOARD for {hold_s} s within {timeout_s} s: {said}")


def _fly(job: Job, loss: float, delay_s: float, blackout: bool) -> None:
    vehicle = job.server("single", "vehicle", duration_s=120.0)
    vehicle.wait_ready()
    relay = Relay(vehicle.vehicle_port(0), loss=loss, delay_s=delay_s, seed=7)
    relay.start()
    url = f"udpout:127.0.0.1:{relay.port},origin={ORIGIN[0]},{ORIGIN[1]}"
    swarm = job.server(
        "paper", "swarm", sets=SWARM, duration_s=120.0, speed=1.0,
        extra=("--vehicle", f"{EXTERNAL}={url}"),
    )  # fmt: skip
    job.facts = facts = {"relay": relay.counts}
    try:
        swarm.wait_ready()
        with Client.listen(vehicle.api_port(0)) as watch, job.part("flown"):
            wait_for(
                watch, "HEARTBEAT",
                lambda m: m.custom_mode == OFFBOARD and m.base_mode & 128, 40.0,
                "the outside vehicle armed and in OFFBOARD (asked for by its MAP controller)",
            )  # fmt: skip
            lp = wait_for(watch, "LOCAL_POSITION_NED", lambda m: m.z < -0.9 * H_M, 30.0,
                          f"the outside vehicle up at h = {H_M} m")  # fmt: skip
            facts["start_xy"] = (lp.x, lp.y)
            time.sleep(12.0)  # the formation gathers
            lp = watch.last("LOCAL_POSITION_NED", 1.0)
            facts["vehicle_xy"] = np.array([lp.x, lp.y]) + ORIGIN
            facts["t_formed"] = _sim_time_s(swarm)
            facts["beacons"] = _beacons_of(swarm, EXTERNAL, 1.0)
            lp = watch.last("LOCAL_POSITION_NED", 1.0)
            facts["vehicle_xy_after"] = np.array([lp.x, lp.y]) + ORIGIN
        if blackout:
            with job.part("blackout"):
                facts["t_black"] = _sim_time_s(swarm)
                relay.blackout.set()
                time.sleep(5.0)
                facts["t_back"] = _sim_time_s(swarm)
                relay.blackout.clear()
                facts["offboard_again_s"], _ = _offboard_for(vehicle, 0.0, 10.0)
                time.sleep(2.0)
        else:
            with job.part("settled"):  # the loss ends: whatever it did last, it flies again
                time.sleep(3.0)
                relay.loss = 0.0
                facts["settled_s"], facts["said"] = _offboard_for(vehicle, 4.0, 20.0)
                facts["t_vehicle_settled"] = _sim_time_s(vehicle)  # on the vehicle's clock
    finally:
        swarm.stop()
        vehicle.stop()
        relay.stop_.set()
        relay.join(2)
    facts["summary"] = swarm.summary()
    facts["metrics"] = swarm.metrics()
    facts["vehicle_events"] = vehicle.summary()["events"]


JOBS = {
    "clean": lambda job: _fly(job, 0.0, 0.0, blackout=True),
    "lossy": lambda job: _fly(job, 0.2, 0.04, blackout=False),
}


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    root = tmp_path_factory.mktemp("external-vehicle")
    jobs = {name: Job(name, fn, root / name) for name, fn in JOBS.items()}
    for j in jobs.values():
        j.start()
    yield jobs
    for j in jobs.values():
        j.stop()


def _done(jobs, name: str) -> dict:
    job = jobs[name]
    job.outcome("flown", timeout_s=150.0)
    if job.error is not None:
        raise job.error
    return job.facts


def test_outside_vehicle_flown_into_the_formation(flights):
    f = _done(flights, "clean")
    s = f["summary"]
    ext = s["stats"]["external_vehicles"][str(EXTERNAL)]
    assert ext["sysid"] == 1 and ext["autopilot"] == mav.MAV_AUTOPILOT_PX4, ext
    assert ext["setpoints_sent"] > 100, ext
    assert ext.get(f"ack {mav.MAV_CMD_COMPONENT_ARM_DISARM} result 0", 0) >= 1, ext
    assert ext.get(f"ack {mav.MAV_CMD_DO_SET_MODE} result 0", 0) >= 1, ext
    for cmd in (mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE):
        assert ext.get(f"sent {cmd}", 0) <= 10, f"command {cmd} asked for too often: {ext}"
    # its slot: where the flocking law puts it, in one component with the 7 simulated MAPs
    rows = [r for r in f["metrics"] if f["t_formed"] - 2.0 <= r["t_s"] <= f["t_formed"]]
    assert rows and all(r["alive_maps"] == 8 and r["components"] == 1 for r in rows), (
        f"the swarm with the outside vehicle is not one component of 8 around t = "
        f"{f['t_formed']:.1f} s: {[(r['t_s'], r['alive_maps'], r['components']) for r in rows]}"
    )


def test_the_swarm_sees_the_outside_vehicle_where_it_is(flights):
    """MAP 3's beacons (as the other MAPs hear them) carry the outside vehicle's reported
    position plus its origin: what the radio model, coverage and metrics use."""
    f = _done(flights, "clean")
    assert f["beacons"], "no MAP heard MAP 3's beacons: it is not in the formation"
    xy = np.array([[m.data[0], m.data[1]] for _, m in f["beacons"]])
    around = np.stack([f["vehicle_xy"], f["vehicle_xy_after"]])
    lo, hi = around.min(axis=0) - 1.0, around.max(axis=0) + 1.0
    assert ((xy >= lo) & (xy <= hi)).all(), (
        f"MAP 3's beacons at {xy[[0, -1]]} while the outside vehicle was at {around} "
        f"(its LOCAL_POSITION_NED + origin {ORIGIN})"
    )


def test_heartbeat_loss_fails_the_map_and_its_return_revives_it(flights):
    job = flights["clean"]
    job.outcome("blackout", timeout_s=150.0)
    f = job.facts
    events = [e for e in f["summary"]["events"] if EXTERNAL in e.get("maps", [])]
    fails = [e for e in events if e["kind"] == "failure" and e["t_s"] > f["t_black"]]
    revives = [e for e in events if e["kind"] == "revived" and e["t_s"] > f["t_black"]]
    assert fails, f"no failure of MAP {EXTERNAL} after the blackout at {f['t_black']}: {events}"
    lag = fails[0]["t_s"] - f["t_black"]
    assert 2.8 <= lag <= 4.2, f"failed {lag:.2f} s after the link went dark (3 s expected)"
    assert fails[0]["reason"] == "heartbeat lost", fails[0]
    assert revives, f"MAP {EXTERNAL} not revived after the link came back: {events}"
    back = revives[0]["t_s"] - f["t_back"]
    assert -0.2 <= back <= 1.5, f"revived {back:.2f} s after the link came back"
    dark = [r for r in f["metrics"] if fails[0]["t_s"] + 0.2 <= r["t_s"] <= revives[0]["t_s"] - 0.2]
    after = [r for r in f["metrics"] if r["t_s"] >= revives[0]["t_s"] + 0.2]
    assert dark and all(r["alive_maps"] == 7 for r in dark), [r["alive_maps"] for r in dark]
    assert after and all(r["alive_maps"] == 8 for r in after), [r["alive_maps"] for r in after]
    # flown again: OFFBOARD asked for once the setpoints run again (STREAM_LEAD_S), its ACK
    # and the next HEARTBEAT — not a refusal and a whole retry later
    assert f["offboard_again_s"] <= 3.5, f"back in OFFBOARD {f['offboard_again_s']:.2f} s late"


def _handbacks_retaken(vehicle_events: list, within_s: float) -> list:
    """The vehicle's handbacks to its autopilot (offboard lost: hold) not followed by a
    takeover within within_s, on the vehicle's own clock."""
    takeovers = [e["t_s"] for e in vehicle_events if e["kind"] == "takeover"]
    late = []
    for t_s in (e["t_s"] for e in vehicle_events if e["kind"] == "handback"):
        back = next((t for t in takeovers if t > t_s), None)
        if back is None or back - t_s > within_s:
            late.append((t_s, back))
    return late


def test_slow_lossy_link_still_flies(flights):
    """20 % loss each way and 20–60 ms of delay: the requests are retried until
    acknowledged, the vehicle flies; a loss long enough is a failure, then a revival, and
    the vehicle is flown again; once the loss ends it is in OFFBOARD and its MAP alive.
    (With 20 % loss a 3 s heartbeat gap comes every ~15 s: the end state is checked after
    the loss, not at a moment inside it.)"""
    _done(flights, "lossy")
    job = flights["lossy"]
    job.outcome("settled", timeout_s=150.0)
    f = job.facts
    assert f["relay"]["lost"] > 50, f["relay"]
    events = [e for e in f["summary"]["events"] if EXTERNAL in e.get("maps", [])]
    history = f"MAP {EXTERNAL}: {events}; the vehicle: {f['vehicle_events']}"
    assert f["settled_s"] <= 6.0, f"OFFBOARD again only {f['settled_s']:.1f} s on: {f['said']}"
    flown = [e for e in f["vehicle_events"] if e["t_s"] <= f["t_vehicle_settled"]]
    late = _handbacks_retaken(flown, 6.0)
    assert not late, f"offboard lost and not retaken within 6 s: {late}; {history}"
    ext = f["summary"]["stats"]["external_vehicles"][str(EXTERNAL)]
    assert ext["armed"] and ext["custom_mode"] == OFFBOARD, f"{ext}; {history}"  # its HEARTBEAT
    for cmd in (mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE):
        assert 1 <= ext.get(f"sent {cmd}", 0) <= 15, ext  # an ACK lost: asked again, not spammed
    fails = sum(e["kind"] == "failure" for e in events)
    revives = sum(e["kind"] == "revived" for e in events)
    assert revives == fails + 1, f"first connection then one revival per failure: {events}"
    assert f["metrics"][-1]["alive_maps"] == 8, f["metrics"][-1]
