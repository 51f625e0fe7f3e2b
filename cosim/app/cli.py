"""The `cosim` command line: run scenarios, replay tlogs, plot runs, list scenarios and keys.

Exit codes: 0 done, 1 internal error, 2 bad input (scenario, flag, value or file),
130 interrupted by SIGINT (Ctrl-C), 143 by SIGTERM. Bad input is one line on stderr,
never a traceback; so is a run whose memory estimate exceeds the memory available
(`--force` runs it anyway). An interrupted run keeps every output written so far,
closed and valid (.rrd with its footer, metrics.csv, tlog, a summary.json marked
"interrupted"); a killed one (SIGKILL) keeps all but its last simulated second, and
`cosim repair DIR` gives its .rrd the footer back and marks its summary "killed".
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import time
from pathlib import Path

from cosim.app.runner import MODES, check_resources, run_scenario
from cosim.core.errors import ScenarioError
from cosim.scenarios import builtin_names, describe_keys, load

log = logging.getLogger("cosim")

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 130, 143


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so every `finally` closes its outputs."""

    reason = "SIGTERM"


def _raise_terminated(_signum: int, _frame: object) -> None:
    raise Terminated()


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors in one line with exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"cosim: error: {message} (see cosim --help)\n")
        raise SystemExit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    p = _Parser(prog="cosim", description=__doc__.splitlines()[0])
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run a scenario and write its outputs")
    run.add_argument("scenario", help="a scenario file (.toml) or a built-in name")
    run.add_argument("--seed", type=int, default=None, help="run seed (default: scenario's or 0)")
    run.add_argument("--out", type=Path, default=None, help="output directory (default: out/NAME)")
    run.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key (value in TOML syntax); repeatable",
    )
    run.add_argument(
        "--mode",
        choices=sorted(MODES),
        default="cosim",
        help="cosim: MAVLink vehicles, radio and controllers on one simpy clock (default); "
        "kernel: the paper's bare synchronous loop",
    )
    run.add_argument(
        "--tlog", type=Path, default=None, help="record every MAVLink frame to this tlog (cosim)"
    )
    run.add_argument(
        "--rrd", type=Path, default=None, help="write a rerun recording (.rrd) of the run"
    )
    run.add_argument("--spawn", action="store_true", help="show the run live in a rerun viewer")
    run.add_argument(
        "--rings", action="store_true", help="rerun: draw each MAP's coverage ring of radius r"
    )
    run.add_argument(
        "--rrd-msds",
        type=int,
        default=None,
        metavar="N",
        help="rerun: show at most N MSDs (a fixed 1-in-k subset; default 20000, 0: none); "
        "the metrics always count every MSD",
    )
    run.add_argument(
        "--no-figures",
        dest="figures",
        action="store_false",
        help="skip metrics.png / snapshots.png in the output directory",
    )
    run.add_argument("--quiet", action="store_true", help="no progress, no summary")
    for flag in ("--companion", "--vehicle"):  # refused: outside parts need cosim serve
        run.add_argument(flag, action="append", default=[], help=argparse.SUPPRESS)
    run.add_argument("--force", action="store_true", help=FORCE_HELP)
    rep = sub.add_parser(
        "replay", help="rebuild the MAP topology timeline of a tlog as a rerun recording"
    )
    rep.add_argument(
        "tlog", type=Path, nargs="+",
        help="a MAVLink telemetry log (.tlog); a run's network logs beside it (run.net1.tlog, "
        "…) are read with it",
    )  # fmt: skip
    rep.add_argument("--rrd", type=Path, default=None, help="write the recording to this file")
    rep.add_argument("--spawn", action="store_true", help="show it in a rerun viewer")
    rep.add_argument(
        "--sample-period",
        type=float,
        default=0.1,
        metavar="S",
        help="sim_time grid of the recording [s] (default 0.1)",
    )
    rep.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="parameter for links (r, d, eps, gamma, n_max, h…); repeatable",
    )
    _serve_parser(sub)
    pl = sub.add_parser("place", help="place MAPs by proposed, p-median or circle-packing")
    pl.add_argument("method", help="proposed, p-median or circle-packing")
    pl.add_argument("scenario", help="a scenario file (.toml) or a built-in name")
    pl.add_argument("--seed", type=int, default=None, help="seed (default: scenario's or 0)")
    pl.add_argument("--out", type=Path, default=None, help="output dir (out/place-METHOD-L)")
    pl.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a scenario key (value in TOML syntax), e.g. --set L=40; repeatable",
    )  # fmt: skip
    _sweep_parser(sub)
    _reproduce_parser(sub)
    fix = sub.add_parser(
        "repair", help="give a killed run's .rrd its footer back; mark its summary 'killed'"
    )
    fix.add_argument("path", type=Path, help="a run's output directory, or an .rrd file")
    plot = sub.add_parser("plot", help="(re)draw metrics.png and snapshots.png of a run directory")
    plot.add_argument("dir", type=Path, help="a run's output directory")
    sub.add_parser("scenarios", help="list the built-in scenarios")
    sub.add_parser("keys", help="list every scenario key with its default and unit")
    return p


FORCE_HELP = "run even if the memory estimate exceeds the memory available"

SERVE_FLAGS: tuple[tuple[str, dict], ...] = (
    ("--speed", {"type": float, "default": 1.0, "help": "factor of real time (default 1)"}),
    ("--seed", {"type": int, "default": None, "help": "run seed (default: scenario's or 0)"}),
    ("--vehicle-base-port", {"type": int, "default": 15540, "metavar": "P",
                             "help": "vehicle i binds P + i (default 15540)"}),
    ("--api-base-port", {"type": int, "default": 14540, "metavar": "Q",
                         "help": "vehicle i pushes to Q + i, where MAVSDK listens (14540)"}),
    ("--gcs", {"default": "127.0.0.1:14550", "metavar": "HOST:PORT",
               "help": "every vehicle's ground-station link (≤ 10 Hz streams); none: off"}),
    ("--bind", {"default": "127.0.0.1", "metavar": "ADDR", "help": "address to bind"}),
    ("--radio-base-port", {"type": int, "default": 16540, "metavar": "R",
                           "help": "MAP i's radio port (its companion's window onto the "
                                   "simulated D2D radio) is R + i (default 16540)"}),
    ("--companion", {"action": "append", "default": [], "metavar": "[IDS=]external",
                     "help": "external: no built-in controller on any MAP, their vehicle and "
                             "radio ports wait for your companion programs; 0,3,5=external: "
                             "on those MAPs only; repeatable"}),
    ("--vehicle", {"action": "append", "default": [], "metavar": "I=URL[,origin=N,E]",
                   "help": "MAP I's vehicle is the MAVLink autopilot at URL (a pymavlink "
                           "connection string: PX4 or ArduPilot SITL, or hardware), its local "
                           "frame's origin at N m north, E m east in the swarm frame (default: "
                           "the MAP's start); e.g. 3=udpin:127.0.0.1:14560,origin=10,-5; "
                           "repeatable"}),
    ("--duration-s", {"type": float, "default": None, "metavar": "T",
                      "help": "stop after T simulated seconds (default: run until Ctrl-C)"}),
    ("--out", {"type": Path, "default": None, "help": "output directory (default out/NAME-serve)"}),
    ("--tlog", {"type": Path, "default": None, "help": "record every MAVLink frame, UDP too"}),
    ("--rrd", {"type": Path, "default": None, "help": "write a rerun recording (.rrd)"}),
    ("--spawn", {"action": "store_true", "help": "show the run live in a rerun viewer"}),
    ("--endpoints-json", {"type": Path, "default": None, "metavar": "FILE",
                          "help": "also write the endpoint table as JSON"}),
    ("--signing-key", {"type": Path, "default": None, "metavar": "FILE",
                       "help": "MAVLink 2 signing: a 32-byte secret, or a passphrase (SHA-256)"}),
    ("--no-figures", {"dest": "figures", "action": "store_false", "help": "skip the PNGs"}),
    ("--force", {"action": "store_true", "help": FORCE_HELP}),
)  # fmt: skip


def _serve_parser(sub) -> None:
    """`cosim serve`'s flags."""
    s = sub.add_parser("serve", help="run the swarm live on UDP, each drone a PX4-like autopilot")
    s.add_argument("scenario", help="a scenario file (.toml) or a built-in name (paper, single…)")
    s.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a scenario key (value in TOML syntax); repeatable",
    )  # fmt: skip
    for flag, kwargs in SERVE_FLAGS:
        s.add_argument(flag, **kwargs)


def _sweep_parser(sub) -> None:
    """`cosim sweep`'s flags."""
    sw = sub.add_parser("sweep", help="run a sweep file (grid × modes × seeds) in parallel")
    sw.add_argument("file", type=Path, help="a sweep file (.toml)")
    sw.add_argument("--workers", type=int, default=2, help="parallel runs (default 2)")
    where = sw.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="a dask.distributed scheduler, e.g. tcp://host:8786")  # fmt: skip
    where.add_argument("--local-cluster", action="store_true",
                       help="run on a dask LocalCluster started in process")  # fmt: skip
    sw.add_argument("--out", type=Path, default=None, help="output dir (default out/sweep-NAME)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar, no summary")


def _reproduce_parser(sub) -> None:
    """`cosim reproduce`'s flags."""
    rp = sub.add_parser("reproduce", help="the paper's figures and claims table → REPRODUCTION.md")
    rp.add_argument("--out", type=Path, default=Path("out/reproduce"),
                    help="output dir (default out/reproduce)")  # fmt: skip
    rp.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 (default 10; quick 2)")
    rp.add_argument("--quick", action="store_true", help="test-sized: 2 seeds, L = 10, 40, 80")
    rp.add_argument("--workers", type=int, default=2, help="parallel runs (default 2)")
    where = rp.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run the sweeps on a dask.distributed scheduler")  # fmt: skip
    where.add_argument("--local-cluster", action="store_true",
                       help="run the sweeps on a dask LocalCluster started in process")  # fmt: skip


class Progress:
    """A one-line progress bar on a terminal's stderr; elsewhere (a pipe, a log file)
    one line every `every_s` of wall time, so a long run is never silent."""

    def __init__(self, label: str, enabled: bool, every_s: float = 30.0) -> None:
        self.label = label
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.every_s = every_s
        self.t0 = self._last = time.perf_counter()

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        elapsed = now - self.t0
        if self.tty:
            bar = "#" * int(30 * fraction)
            sys.stderr.write(f"\r{self.label} [{bar:<30}] {100 * fraction:5.1f}% {elapsed:6.1f}s")
        elif now - self._last >= self.every_s:
            self._last = now
            left = elapsed * (1 - fraction) / fraction if fraction > 0 else math.nan
            sys.stderr.write(f"cosim: {self.label}: {100 * fraction:.1f} % after "
                             f"{elapsed:.0f} s, about {left:.0f} s left\n")  # fmt: skip
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\r" + " " * 70 + "\r")


def _cmd_scenarios() -> int:
    for name in builtin_names():
        sys.stdout.write(f"{name:22s} {load(name).description}\n")
    return EXIT_OK


def _cmd_keys() -> int:
    sys.stdout.write("\n".join(describe_keys()) + "\n")
    return EXIT_OK


def _cmd_run(args: argparse.Namespace) -> int:
    outside = [f"{flag} {v}" for flag, vs in (("--companion", args.companion),
               ("--vehicle", args.vehicle)) for v in vs]  # fmt: skip
    if outside:
        raise ScenarioError(
            f"cosim run: {outside[0]}: outside companions and vehicles run only in real time, "
            "with cosim serve (no lockstep with outside processes)"
        )
    scenario = load(args.scenario, args.overrides)
    seed = _seed(args, scenario)
    if args.rrd is not None and args.rrd.is_dir():
        raise ScenarioError(f"--rrd {args.rrd}: is a directory; give a file name")
    out = args.out if args.out is not None else Path("out") / scenario.name
    resources = check_resources(  # before any output is opened
        scenario.params, args.mode, recording=args.rrd is not None or args.spawn,
        figures=args.figures, force=args.force,
    )  # fmt: skip
    observers = _recording(args, scenario, seed, args.mode)
    progress = Progress(f"{scenario.name} seed {seed}", not args.quiet)
    try:
        summary = run_scenario(
            scenario,
            seed,
            out,
            args.mode,
            observers=observers,
            progress=progress,
            tlog=args.tlog,
            figures=args.figures,
            resources=resources,
            rrd=args.rrd,
        )
    finally:
        progress.done()
        for o in observers:  # already closed by run_scenario unless it never started
            o.close()
    if not args.quiet:
        _print_summary(summary, out)
        if args.rrd is not None:
            sys.stdout.write(f"  rerun recording: {args.rrd}\n")
    return EXIT_OK


def _seed(args: argparse.Namespace, scenario) -> int:
    """--seed, else the scenario's own seed, else 0 (negative: one line, exit 2)."""
    seed = args.seed if args.seed is not None else (scenario.seed or 0)
    if seed < 0:
        raise ScenarioError(f"--seed {seed}: must be ≥ 0")
    return seed


def _recording(args: argparse.Namespace, scenario, seed: int, mode: str) -> list:
    """The rerun observer `--rrd`/`--spawn` ask for (none otherwise)."""
    if args.rrd is None and not args.spawn:
        return []
    if args.rrd is not None and args.rrd.is_dir():
        raise ScenarioError(f"--rrd {args.rrd}: is a directory; give a file name")
    from cosim.observe.record import (  # rerun only when asked for
        MSD_DISPLAY_MAX,
        RecordingError,
        RerunObserver,
    )

    title = f"{scenario.name} · seed {seed} · {mode}"
    rings = getattr(args, "rings", False)
    msds = getattr(args, "rrd_msds", None)
    msds = MSD_DISPLAY_MAX if msds is None else msds
    if msds < 0:
        raise ScenarioError(f"--rrd-msds {msds}: must be 0 (no MSDs) or more")
    per_second = max(1, round(1.0 / scenario.params.sample_period_s))  # a kill loses ≤ 1 s
    try:
        return [
            RerunObserver(
                args.rrd, scenario.params, spawn=args.spawn, cosim=mode != "kernel",
                rings=rings, title=title, flush_every=per_second, msd_display_max=msds,
            )
        ]  # fmt: skip
    except RecordingError as exc:
        raise ScenarioError(str(exc)) from None


SERVE_MAX_DURATION_S = 1.0e6  # "until Ctrl-C": the longest run the parameters allow


def _serve_scenario(args: argparse.Namespace):
    overrides = list(args.overrides)
    scenario = load(args.scenario, overrides)
    duration = args.duration_s if args.duration_s is not None else min(
        SERVE_MAX_DURATION_S, 1e8 * scenario.params.ts)  # fmt: skip
    if not duration > 0:
        raise ScenarioError(f"--duration-s {args.duration_s}: must be > 0")
    return load(args.scenario, [*overrides, f"duration_s={duration!r}"])


SERVE_MEMORY_HORIZON_S = 86400.0  # an open-ended serve's samples are counted for a day


def _serve_resources(args: argparse.Namespace, scenario):
    """The memory check of a served run (paced: no time estimate); an open-ended one
    counts the samples of its first day (they grow by ~300 B each)."""
    params = scenario.params
    if args.duration_s is None:
        horizon = min(params.duration_s, SERVE_MEMORY_HORIZON_S)
        params = params.model_copy(update={"duration_s": horizon})
    return check_resources(
        params, "serve", recording=args.rrd is not None or args.spawn,
        figures=args.figures, force=args.force, paced=True,
    )  # fmt: skip


def _cmd_serve(args: argparse.Namespace) -> int:
    from cosim.live.served import (
        Served,
        ServeOptions,
        parse_companions,
        parse_gcs,
        parse_vehicles,
    )

    scenario = _serve_scenario(args)
    seed = _seed(args, scenario)
    key = None
    if args.signing_key is not None:
        from cosim.mavlink.signing import SigningError, load_key

        try:
            key = load_key(args.signing_key)
        except SigningError as exc:
            raise ScenarioError(str(exc)) from None
    last = scenario.params.L - 1
    for flag, port in (("--vehicle-base-port", args.vehicle_base_port),
                       ("--api-base-port", args.api_base_port),
                       ("--radio-base-port", args.radio_base_port)):  # fmt: skip
        if not (port > 0 and port + last <= 65535):
            raise ScenarioError(f"{flag} {port}: ports {port}…{port + last} are not all valid")
    options = ServeOptions(
        speed=args.speed, vehicle_base_port=args.vehicle_base_port,
        api_base_port=args.api_base_port, gcs=parse_gcs(args.gcs), bind=args.bind,
        signing_key=key, radio_base_port=args.radio_base_port,
        external_companions=parse_companions(args.companion, scenario.params.L),
        vehicles=parse_vehicles(args.vehicle, scenario.params.L),
    )  # fmt: skip
    out = args.out if args.out is not None else Path("out") / f"{scenario.name}-serve"

    def factory(params, seed_, taps):
        served = Served(params, seed_, taps, options)
        sys.stdout.write(served.endpoint_table() + "\n")
        sys.stdout.flush()
        if args.endpoints_json is not None:
            served.write_endpoints_json(args.endpoints_json)
        return served

    resources = _serve_resources(args, scenario)
    observers = _recording(args, scenario, seed, "serve")
    try:
        summary = run_scenario(scenario, seed, out, "serve", observers=observers,
                               tlog=args.tlog, figures=args.figures, factory=factory,
                               resources=resources, rrd=args.rrd)  # fmt: skip
    finally:
        for o in observers:
            o.close()
    f = summary["final"]
    sys.stdout.write(
        f"{summary['scenario']} served for {f.get('t_s', 0):g} s: coverage "
        f"{f.get('coverage', float('nan')):.3f}, {f.get('components', '?')} component(s); "
        f"outputs in {out}/\n"
    )
    return EXIT_OK


def _cmd_place(args: argparse.Namespace) -> int:
    from cosim.app.place import METHODS, write_placement

    if args.method not in METHODS:
        raise ScenarioError(f"place: method {args.method!r}: one of {', '.join(METHODS)}")
    scenario = load(args.scenario, args.overrides)
    seed = _seed(args, scenario)
    out = args.out or Path("out") / f"place-{args.method}-{scenario.params.L}"
    d = write_placement(out, args.method, scenario.params, seed)
    sys.stdout.write(
        f"{args.method}, L = {d['L']}: coverage {d['coverage']:.3f}, information penetration "
        f"{d['info_penetration']:.3f}, Fiedler {d['fiedler']:.4f}, {d['components']} "
        f"component(s); {out}/placement.json, placement.png\n"
    )
    return EXIT_OK


def _cmd_sweep(args: argparse.Namespace) -> int:
    from cosim.app.sweep import sweep_file_main

    return sweep_file_main(args.file, args.out, args.workers, args.scheduler,
                           args.local_cluster, args.quiet)  # fmt: skip


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from cosim.app.reproduce import Config, ReproduceError, reproduce

    if args.seeds is not None and args.seeds < 2:
        raise ScenarioError(f"--seeds {args.seeds}: must be ≥ 2 (for a confidence interval)")
    if args.workers < 1:
        raise ScenarioError(f"--workers {args.workers}: must be ≥ 1")
    cfg = Config.quick(args.seeds) if args.quick else Config(seeds=args.seeds or 10)
    try:
        rep = reproduce(args.out, cfg, args.workers, args.scheduler, args.local_cluster)
    except ReproduceError as exc:
        sys.stderr.write(f"cosim reproduce: error: {exc}\n")
        return 1
    for row in rep["claims"]:
        sys.stdout.write(f"{row['verdict']:>10}  {row['claim']}: {row['measured']}\n")
    sys.stdout.write(f"{len(rep['figures'])} figures and {rep['markdown']} in "
                     f"{rep['wall_s']:.1f} s\n")  # fmt: skip
    return EXIT_OK


def _cmd_replay(args: argparse.Namespace) -> int:
    from cosim.observe.record import RecordingError
    from cosim.observe.replay import ReplayError, replay

    if args.rrd is None and not args.spawn:
        raise ScenarioError("replay: give --rrd OUT.rrd, --spawn or both")
    if not args.sample_period > 0:
        raise ScenarioError(f"--sample-period {args.sample_period}: must be > 0")
    try:
        stats = replay(args.tlog, args.rrd, args.spawn, args.sample_period, args.overrides)
    except (ReplayError, RecordingError) as exc:
        raise ScenarioError(str(exc)) from None
    networks = stats["networks"]
    sys.stdout.write(
        f"{args.tlog[0]}: {stats['maps']} MAPs, {stats['samples']} samples over "
        f"{stats['duration_s']:.1f} s from {networks} MAVLink network{'s' if networks > 1 else ''}"
        + (f"; recording in {args.rrd}" if args.rrd else "")
        + "\n"
    )
    return EXIT_OK


def _cmd_repair(args: argparse.Namespace) -> int:
    from cosim.app.repair import RepairError, repair

    try:
        lines = repair(args.path)
    except RepairError as exc:
        raise ScenarioError(str(exc)) from None
    sys.stdout.write("".join(f"{line}\n" for line in lines))
    return EXIT_OK


def _cmd_plot(args: argparse.Namespace) -> int:
    from cosim.observe.figures import FigureError, render

    if not args.dir.is_dir():
        raise ScenarioError(f"plot: {args.dir}: no such directory")
    try:
        paths = render(args.dir)
    except FigureError as exc:
        raise ScenarioError(str(exc)) from None
    sys.stdout.write("wrote " + ", ".join(str(p) for p in paths) + "\n")
    return EXIT_OK


def _print_summary(summary: dict, out: Path) -> None:
    f = summary["final"]
    sys.stdout.write(
        f"{summary['scenario']} (seed {summary['seed']}, {summary['mode']}): "
        f"t = {f['t_s']:g} s, coverage {f['coverage']:.3f}, "
        f"information penetration {f['info_penetration']:.3f}, "
        f"Fiedler {f['fiedler']:.4f}, alive MAPs {f['alive_maps']}, "
        f"{f['components']} component(s)\n"
        f"  {summary['steps']} steps in {summary['wall_time_s']:.2f} s "
        f"({summary['steps_per_s']:.0f} steps/s, {summary['realtime_factor']:.1f}x real time; "
        f"{summary['load_s']:.1f} s loading compiled code before); outputs in {out}/\n"
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point of `cosim` and `python -m cosim`."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING,
        format="cosim: %(levelname)s: %(message)s",
    )
    previous = _install_sigterm()
    try:
        if args.command == "scenarios":
            return _cmd_scenarios()
        if args.command == "keys":
            return _cmd_keys()
        return COMMANDS[args.command](args)
    except ScenarioError as exc:
        sys.stderr.write(f"cosim: error: {exc}\n")
        return EXIT_USAGE
    except Terminated:
        sys.stderr.write("cosim: terminated (SIGTERM); outputs written so far are kept\n")
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        sys.stderr.write("cosim: interrupted; outputs written so far are kept\n")
        return EXIT_INTERRUPTED
    except OSError as exc:
        sys.stderr.write(f"cosim: error: {exc}\n")
        return EXIT_ERROR
    except MemoryError as exc:  # past the estimate (--force, or an estimate too low)
        sys.stderr.write(f"cosim: error: out of memory: {exc}\n")
        return EXIT_ERROR
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _install_sigterm():
    """Make SIGTERM raise `Terminated` (main thread only); returns the previous handler."""
    try:
        return signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread (e.g. called from a test worker)
        return None


COMMANDS = {
    "run": _cmd_run, "serve": _cmd_serve, "place": _cmd_place, "replay": _cmd_replay,
    "plot": _cmd_plot, "sweep": _cmd_sweep, "repair": _cmd_repair,
    "reproduce": _cmd_reproduce,
}  # fmt: skip
