"""Helpers for the `cosim serve` socket tests (tests/test_serve.py): a served scenario as a
subprocess on private loopback ports, and pymavlink clients that talk to it.

Not a conftest: imported by the tests that need it. Every wait is bounded; every
subprocess is ended by `Server.stop` (called by a fixture's teardown or a `Job`'s end).

- `Server`: the subprocess, its ports, readiness (endpoints JSON + first HEARTBEAT),
  SIGINT stop, summary.json and metrics.csv.
- `Client`: a pymavlink connection that speaks first (`udpout`) or listens on a push
  port (`udpin`), with bounded receive helpers; `Streamer`: setpoints at 20 Hz.
- `Job`: a slow client script in a background thread whose parts the tests re-raise.
- `udp_socket_stats`: a socket's queue and kernel drops from /proc/net/udp.

Ports: each `Server` takes a block of `BLOCK` consecutive UDP ports in 26000–31999 (below
Linux's ephemeral range, away from the defaults 14540/14550/15540), checked free and
held with an advisory lock file while this process lives, so tests of one run, and two
runs of these tests at once, never share a port.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: MAVLink 2 clients

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.px4modes import (
    MAIN_AUTO,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    SUB_LAND,
    SUB_LOITER,
    SUB_RTL,
    SUB_TAKEOFF,
    custom_mode,
    main_mode,
    sub_mode,
)
from cosim.mavlink.px4modes import mode_name as px4_mode_name

mavutil.set_dialect("common")

REPO = Path(__file__).resolve().parents[1]
BLOCK = 130  # ports per server: vehicles at +0, push ports at +30, the GCS at +60, spares
#: at +70, radio ports at +100 (L ≤ 30 per server)
API_OFFSET, GCS_OFFSET, SPARE_OFFSET, RADIO_OFFSET = 30, 60, 70, 100
PORT_LO, PORT_HI = 26000, 32000
LOCK_DIR = Path(tempfile.gettempdir()) / "cosim-test-serve-ports"
_held_locks: list = []  # lock files kept open (locked) for this process's life

# PX4 custom_mode words of the modes the tests watch for (`cosim.mavlink.px4modes`;
# test_serve.py pins them to PX4's own words)
OFFBOARD = int(custom_mode(MAIN_OFFBOARD))
POSCTL = int(custom_mode(MAIN_POSCTL))
AUTO_TAKEOFF = int(custom_mode(MAIN_AUTO, SUB_TAKEOFF))
AUTO_LOITER = int(custom_mode(MAIN_AUTO, SUB_LOITER))
AUTO_RTL = int(custom_mode(MAIN_AUTO, SUB_RTL))
AUTO_LAND = int(custom_mode(MAIN_AUTO, SUB_LAND))
MODES = (OFFBOARD, POSCTL, AUTO_TAKEOFF, AUTO_LOITER, AUTO_RTL, AUTO_LAND)
POSITION_ONLY = 0x9F8  # MAVSDK's type masks
VELOCITY_ONLY = 0x9C7


def mode_name(word: int) -> str:
    """PX4's name of the mode of a custom_mode word (hex for a word of none of MODES)."""
    if word not in MODES:
        return f"0x{word:08X}"
    return px4_mode_name(main_mode(word), sub_mode(word))


# ----------------------------------------------------------------------------- ports


def udp_port_free(port: int, host: str = "127.0.0.1") -> bool:
    """True if a UDP socket can bind host:port right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def allocate_block(size: int = BLOCK) -> int:
    """The first port of `size` free consecutive UDP ports, locked for this process."""
    LOCK_DIR.mkdir(exist_ok=True)
    n_blocks = (PORT_HI - PORT_LO) // size
    start = os.getpid() % n_blocks  # two concurrent runs start their search apart
    for k in range(n_blocks):
        base = PORT_LO + ((start + k) % n_blocks) * size
        lock = open(LOCK_DIR / f"{base}.lock", "w")  # noqa: SIM115 (kept open: the lock)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            continue
        if all(udp_port_free(p) for p in range(base, base + size)):
            _held_locks.append(lock)
            return base
        lock.close()
    raise RuntimeError(f"no block of {size} free UDP ports in {PORT_LO}-{PORT_HI}")


# ----------------------------------------------------------------------------- server


class Server:
    """`python -m cosim serve SCENARIO ...` on a private port block, as a subprocess."""

    def __init__(
        self,
        scenario: str,
        out: Path,
        *,
        sets: tuple[str, ...] = (),
        duration_s: float = 300.0,
        speed: float | None = None,
        gcs: bool = False,
        signing_key: Path | None = None,
        extra: tuple[str, ...] = (),
    ) -> None:
        self.base = allocate_block()
        self.vehicle_base = self.base
        self.api_base = self.base + API_OFFSET
        self.gcs_port = self.base + GCS_OFFSET if gcs else None
        self.spare = self.base + SPARE_OFFSET  # free ports of this block for the test's use
        self.radio_base = self.base + RADIO_OFFSET
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.endpoints_json = self.out / "endpoints.json"
        self.duration_s = duration_s
        self.cmd = [
            sys.executable, "-m", "cosim", "serve", scenario,
            *[a for s in sets for a in ("--set", s)],
            "--duration-s", repr(float(duration_s)),
            "--vehicle-base-port", str(self.vehicle_base),
            "--api-base-port", str(self.api_base),
            "--radio-base-port", str(self.radio_base),
            "--gcs", "none" if self.gcs_port is None else f"127.0.0.1:{self.gcs_port}",
            "--out", str(self.out / "run"),
            "--no-figures",
            "--endpoints-json", str(self.endpoints_json),
            *(["--speed", repr(float(speed))] if speed is not None else []),
            *(["--signing-key", str(signing_key)] if signing_key is not None else []),
            *extra,
        ]  # fmt: skip
        self.stdout_path = self.out / "stdout.txt"
        self.stderr_path = self.out / "stderr.txt"
        self._stdout = open(self.stdout_path, "wb")  # noqa: SIM115
        self._stderr = open(self.stderr_path, "wb")  # noqa: SIM115
        self.proc = subprocess.Popen(
            self.cmd, cwd=REPO, stdout=self._stdout, stderr=self._stderr, stdin=subprocess.DEVNULL
        )
        self.t_start = time.monotonic()
        self.endpoints: dict | None = None

    # -- lifecycle

    def output(self) -> str:
        """The subprocess's stderr and stdout so far (for failure messages)."""
        parts = []
        for name, path in (("stderr", self.stderr_path), ("stdout", self.stdout_path)):
            with contextlib.suppress(OSError):
                text = path.read_text(errors="replace").strip()
                if text:
                    parts.append(f"--- {name}:\n{text[-3000:]}")
        return "\n".join(parts) or "(no output)"

    def wait_ready(self, timeout_s: float = 90.0, key: bytes | None = None) -> dict:
        """The endpoints JSON once written and a first HEARTBEAT of vehicle 0 heard on its
        push port (verified with `key` when the server signs).

        Long timeout: the first run after a source change recompiles numba's cache.
        """
        deadline = time.monotonic() + timeout_s
        while self.endpoints is None:
            self._check_alive("before it was ready")
            if self.endpoints_json.exists():
                with contextlib.suppress(ValueError):
                    self.endpoints = json.loads(self.endpoints_json.read_text())
            if time.monotonic() > deadline:
                raise AssertionError(f"no endpoints JSON after {timeout_s} s\n{self.output()}")
            time.sleep(0.05)
        with Client.listen(self.api_port(0)) as c:
            if key is not None:
                c.conn.setup_signing(key, sign_outgoing=True)
            while c.recv("HEARTBEAT", timeout_s=0.5) is None:
                self._check_alive("before its first HEARTBEAT")
                if time.monotonic() > deadline:
                    raise AssertionError(f"no HEARTBEAT on the push port\n{self.output()}")
        return self.endpoints

    def _check_alive(self, when: str) -> None:
        if self.proc.poll() is not None:
            raise AssertionError(
                f"cosim serve exited with {self.proc.returncode} {when}\n"
                f"{' '.join(self.cmd)}\n{self.output()}"
            )

    def vehicle_port(self, i: int) -> int:
        return self.vehicle_base + i

    def api_port(self, i: int) -> int:
        return self.api_base + i

    def radio_port(self, i: int) -> int:
        return self.radio_base + i

    def wait_exit(self, timeout_s: float) -> int:
        """The exit code once the run ends by itself (its --duration-s)."""
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"cosim serve still running {timeout_s} s after it should have ended\n"
                f"{self.output()}"
            ) from None

    def stop(self) -> int | None:
        """End the subprocess (SIGINT, then SIGKILL); its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        for f in (self._stdout, self._stderr):
            f.close()
        return self.proc.returncode

    # -- outputs

    def summary(self) -> dict:
        return json.loads((self.out / "run" / "summary.json").read_text())

    def metrics(self) -> list[dict[str, float]]:
        with open(self.out / "run" / "metrics.csv", newline="") as f:
            return [
                {k: (float(v) if v not in ("", None) else math.nan) for k, v in row.items()}
                for row in csv.DictReader(f)
            ]


# ----------------------------------------------------------------------------- client


@dataclass
class Received:
    t: float  # time.monotonic() at reception
    msg: object



@contextlib.contextmanager
def running(*args, **kwargs):
    """A `Server` started and ready for the block, stopped after it (a fixture's body)."""
    server = Server(*args, **kwargs)
    try:
        server.wait_ready()
        yield server
    finally:
        server.stop()

class Client:
    """A pymavlink connection as a ground station or companion (system 255)."""

    def __init__(self, url: str, source_system: int = 255, source_component: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(
            url, source_system=source_system, source_component=source_component, dialect="common"
        )
        self.conn.mav.robust_parsing = True
        self.lock = threading.Lock()  # sends from a streaming thread and the test thread
        self.target_system = 0

    @classmethod
    def speak_first(cls, vehicle_port: int, **kw) -> Client:
        """A client that sends first to the vehicle's port (`udpout`)."""
        return cls(f"udpout:127.0.0.1:{vehicle_port}", **kw)

    @classmethod
    def listen(cls, push_port: int, **kw) -> Client:
        """A client listening on a push port (`udpin`), as MAVSDK does on 14540."""
        return cls(f"udpin:127.0.0.1:{push_port}", **kw)

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- in

    def recv(self, types=None, timeout_s: float = 1.0, cond=None):
        """The next message of `types` (a name or a list; None: any) satisfying `cond`."""
        if isinstance(types, str):
            types = [types]
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.1))
            if m is None or m.get_type() == "BAD_DATA":
                continue
            if types is not None and m.get_type() not in types:
                continue
            if cond is not None and not cond(m):
                continue
            return m

    def capture(self, duration_s: float, types=None) -> list[Received]:
        """Every message (of `types`) received during duration_s of wall time."""
        if isinstance(types, str):
            types = [types]
        out: list[Received] = []
        deadline = time.monotonic() + duration_s
        while (left := deadline - time.monotonic()) > 0:
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.1))
            if m is None or m.get_type() == "BAD_DATA":
                continue
            if types is None or m.get_type() in types:
                out.append(Received(time.monotonic(), m))
        return out

    def drain(self) -> None:
        """Forget what is queued on the socket."""
        while self.conn.recv_match(blocking=False) is not None:
            pass

    # -- out

    def send(self, msg) -> None:
        with self.lock:
            self.conn.mav.send(msg)

    def send_heartbeat(self) -> None:
        self.send(
            mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3
            )
        )

    def command_long(self, target: int, command: int, *params: float, confirmation: int = 0):
        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(mav.MAVLink_command_long_message(target, 1, command, confirmation, *p))

    def command_int(
        self, target: int, command: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0,
        frame: int = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    ):  # fmt: skip
        self.send(
            mav.MAVLink_command_int_message(
                target, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z
            )
        )

    def acks(self, command: int, window_s: float) -> list[Received]:
        """COMMAND_ACKs of `command` received during window_s."""
        return [r for r in self.capture(window_s, "COMMAND_ACK") if r.msg.command == command]

    def command(self, target: int, command: int, *params: float, timeout_s: float = 1.0):
        """COMMAND_LONG, then the first COMMAND_ACK of that command (None if none)."""
        self.drain()
        self.command_long(target, command, *params)
        return self.recv("COMMAND_ACK", timeout_s, cond=lambda m: m.command == command)

    def set_mode(self, target: int, main: int, sub: int = 0, timeout_s: float = 1.0):
        return self.command(
            target, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
            timeout_s=timeout_s,
        )  # fmt: skip

    def offboard(self, target: int, timeout_s: float = 1.0):
        """DO_SET_MODE OFFBOARD, then its COMMAND_ACK (None if none)."""
        return self.set_mode(target, MAIN_OFFBOARD, timeout_s=timeout_s)

    def arm(self, target: int, arm: bool = True, timeout_s: float = 1.0):
        return self.command(
            target, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, timeout_s=timeout_s
        )

    def setpoint(
        self, target: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), type_mask=POSITION_ONLY,
        frame: int = mav.MAV_FRAME_LOCAL_NED, yaw: float = 0.0,
    ) -> None:  # fmt: skip
        self.send(
            mav.MAVLink_set_position_target_local_ned_message(
                0, target, 1, frame, type_mask, *pos, *vel, 0.0, 0.0, 0.0, yaw, 0.0
            )
        )

    def last(self, kind: str, timeout_s: float = 1.0, cond=None):
        """The newest message of `kind` after draining what was queued."""
        self.drain()
        return self.recv(kind, timeout_s, cond)


@dataclass
class Streamer:
    """Sends one client's setpoints at `hz` from a thread until stopped (a `with` block)."""

    client: Client
    target: int
    hz: float = 20.0
    pos: tuple = (0.0, 0.0, 0.0)
    vel: tuple = (0.0, 0.0, 0.0)
    type_mask: int = POSITION_ONLY
    sent: int = 0
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> Streamer:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        period = 1.0 / self.hz
        nxt = time.monotonic()
        while not self._stop.is_set():
            self.client.setpoint(self.target, self.pos, self.vel, self.type_mask)
            self.sent += 1
            nxt += period
            self._stop.wait(max(0.0, nxt - time.monotonic()))

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)

    def __enter__(self) -> Streamer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def rate_hz(received: list[Received]) -> float:
    """Messages per second of wall time between the first and the last received."""
    if len(received) < 2:
        return 0.0
    return (len(received) - 1) / (received[-1].t - received[0].t)


def wait_for(client: Client, kind: str, cond, timeout_s: float, what: str):
    """The first message of `kind` satisfying cond within timeout_s, else AssertionError
    naming `what` and the last such message seen."""
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        m = client.recv(kind, timeout_s=max(0.0, deadline - time.monotonic()))
        if m is None:
            break
        last = m
        if cond(m):
            return m
    raise AssertionError(f"{what}: not seen within {timeout_s} s; last {kind}: {last}")


# ----------------------------------------------------------------------------- jobs


def cpu_busy_fraction(interval_s: float = 0.5) -> float:
    """The share of all cores' time spent busy over interval_s (Linux /proc/stat); 0 when
    it cannot be read."""

    def totals() -> tuple[int, int] | None:
        try:
            fields = [int(v) for v in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
        except (OSError, ValueError):
            return None
        idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
        return sum(fields), idle

    a = totals()
    time.sleep(interval_s)
    b = totals()
    if a is None or b is None or b[0] == a[0]:
        return 0.0
    return 1.0 - (b[1] - a[1]) / (b[0] - a[0])


def wait_for_quiet_cpu(max_busy: float = 0.6, timeout_s: float = 60.0) -> float:
    """Wait until the machine is mostly idle (busy ≤ max_busy of all cores over half a
    second) or timeout_s passes; the last busy share. Wall-clock measurements (pacing,
    heartbeat gaps, floods) taken while other servers start up measure the contention."""
    deadline = time.monotonic() + timeout_s
    busy = cpu_busy_fraction()
    while busy > max_busy and time.monotonic() < deadline:
        busy = cpu_busy_fraction()
    return busy


class Job(threading.Thread):
    """A slow client script (flights, floods, pacing) run in a background thread, so that
    scripts bound by the simulated clock overlap. Its `part`s record their outcome; the
    tests re-raise them (`outcome`), with the script's own traceback.

    A `quiet` job measures the wall clock (pacing, a flood's heartbeat gaps): it runs
    alone, after the other jobs, on a mostly idle machine (`run_jobs`)."""

    def __init__(self, name: str, fn, root: Path, quiet: bool = False) -> None:
        super().__init__(name=f"job-{name}", daemon=True)
        self.fn, self.root = fn, Path(root)
        self.quiet = quiet
        self.done = threading.Event()
        self.parts: dict[str, BaseException | None] = {}
        self.error: BaseException | None = None
        self.servers: list[Server] = []
        self.abort = threading.Event()
        self.t0 = self.t1 = None

    def server(self, scenario: str, name: str = "server", **kw) -> Server:
        s = Server(scenario, self.root / name, **kw)
        self.servers.append(s)
        return s

    @contextlib.contextmanager
    def part(self, name: str):
        try:
            yield
        except Exception as exc:
            self.parts[name] = exc
        else:
            self.parts[name] = None

    def run(self) -> None:
        self.t0 = time.monotonic()
        try:
            self.fn(self)
        except BaseException as exc:
            self.error = exc
        finally:
            for s in self.servers:
                s.stop()
            self.t1 = time.monotonic()
            self.done.set()

    def outcome(self, part: str = "main", timeout_s: float | None = None) -> None:
        """Wait for the job; raise what its `part` raised (or what stopped the job).
        A quiet job waits for the others first, so it is given longer."""
        timeout_s = timeout_s or (300.0 if self.quiet else 120.0)
        if not self.done.wait(timeout_s):
            state = "still running" if self.is_alive() else "not started"
            raise AssertionError(f"{self.name} {state} after {timeout_s} s")
        if part in self.parts:
            if self.parts[part] is not None:
                raise self.parts[part]
            return
        if self.error is not None:
            raise self.error
        raise AssertionError(f"{self.name}: part {part!r} never ran")

    def stop(self, timeout_s: float = 30.0) -> None:
        self.abort.set()
        if self.is_alive():
            self.join(timeout_s)
        for s in self.servers:
            s.stop()


def run_jobs(jobs: list[Job]) -> threading.Thread:
    """Start every job that is not quiet at once; then, once they have all ended, each
    quiet job alone on a quiet machine. The thread that sequences the quiet ones."""
    loud = [j for j in jobs if not j.quiet]
    for j in loud:
        j.start()

    def quiet_lane() -> None:
        for j in loud:
            j.join()
        for j in (j for j in jobs if j.quiet):
            if j.abort.is_set():
                j.done.set()
                continue
            wait_for_quiet_cpu()
            j.start()
            j.join()

    lane = threading.Thread(target=quiet_lane, name="quiet-jobs", daemon=True)
    lane.start()
    return lane


def udp_socket_stats(port: int, host: str = "127.0.0.1") -> tuple[int, int] | None:
    """(bytes queued, datagrams the kernel dropped) of the UDP socket bound to host:port,
    from /proc/net/udp (Linux); None if not found."""
    want = f"{socket.inet_aton(host)[::-1].hex().upper()}:{port:04X}"
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    for line in lines:
        f = line.split()
        if f[1] == want:
            return int(f[4].split(":")[1], 16), int(f[-1])
    return None
