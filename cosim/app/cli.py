"""The `cosim` command line: run scenarios, replay tlogs, plot runs, list scenarios and keys.

Exit codes: 0 done, 1 internal error, 2 bad input (scenario, flag, value or file),
130 interrupted by SIGINT (Ctrl-C), 143 by SIGTERM. Bad input is one line on stderr,
never a traceback; so is a run whose memory estimate exceeds the memory available,
or a sweep or reproduction whose largest run's does times its workers (`--force` runs it
anyway). Every command runs the co-simulation unless told `--mode kernel` (sweep files:
`mode`); a sweep's first line says its mode, seeds, runs and workers. An interrupted
run keeps every output written so far, closed and valid (.rrd with its footer,
metrics.csv, tlog, a summary.json marked "interrupted"); a killed one (SIGKILL) keeps
all but its last simulated second, and `cosim repair DIR` gives its .rrd the footer
back and marks its summary "killed".
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from pathlib import Path

from cosim.app.options import SWEEP_THREADS_HELP, add_mode, add_overrides, add_threads
from cosim.app.progress import Progress
from cosim.app.signals import EXIT_INTERRUPTED, EXIT_TERMINATED, Terminated, raise_terminated
from cosim.core.errors import ScenarioError

log = logging.getLogger("cosim")

EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2
__all__ = ["EXIT_INTERRUPTED", "EXIT_TERMINATED", "Progress", "build_parser", "main"]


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
    add_overrides(run)
    add_mode(run)
    add_threads(run)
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
    run.add_argument("--rrd-period-s", default=None, metavar="S", help=RRD_PERIOD_HELP)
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
    add_overrides(rep, "parameter for links (r, d, eps, gamma, n_max, h…); repeatable")
    _serve_parser(sub)
    pl = sub.add_parser("place", help="place MAPs by proposed, p-median or circle-packing")
    pl.add_argument("method", help="proposed, p-median or circle-packing")
    pl.add_argument("scenario", help="a scenario file (.toml) or a built-in name")
    pl.add_argument("--seed", type=int, default=None, help="seed (default: scenario's or 0)")
    pl.add_argument("--out", type=Path, default=None, help="output dir (out/place-METHOD-L)")
    add_overrides(pl, "override a scenario key (value in TOML syntax), e.g. --set L=40; repeatable")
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
RRD_PERIOD_HELP = (
    "rerun: record one sample every S simulated seconds (default: every sample), the "
    "MSDs every 10·S; for long sessions (README: Long sessions), e.g. 1"
)
SWEEP_FORCE_HELP = (
    "run even if the memory estimate (per run × workers) exceeds the memory available"
)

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
    ("--rrd-period-s", {"default": None, "metavar": "S", "help": RRD_PERIOD_HELP}),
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
    add_overrides(s)
    for flag, kwargs in SERVE_FLAGS:
        s.add_argument(flag, **kwargs)
    add_threads(s)


def _sweep_parser(sub) -> None:
    """`cosim sweep`'s flags."""
    sw = sub.add_parser("sweep", help="run a sweep file (grid × modes × seeds) in parallel")
    sw.add_argument("file", type=Path,
                    help="a sweep file (.toml); without mode or modes it runs cosim")  # fmt: skip
    sw.add_argument("--workers", type=int, default=2, help="parallel runs (default 2)")
    add_threads(sw, SWEEP_THREADS_HELP)
    where = sw.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="a dask.distributed scheduler, e.g. tcp://host:8786")  # fmt: skip
    where.add_argument("--local-cluster", action="store_true",
                       help="run on a dask LocalCluster started in process")  # fmt: skip
    sw.add_argument("--out", type=Path, default=None, help="output dir (default out/sweep-NAME)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    sw.add_argument("--force", action="store_true", help=SWEEP_FORCE_HELP)


def _reproduce_parser(sub) -> None:
    """`cosim reproduce`'s flags."""
    rp = sub.add_parser("reproduce", help="the paper's figures and claims table → REPRODUCTION.md")
    rp.add_argument("--out", type=Path, default=Path("out/reproduce"),
                    help="output dir (default out/reproduce)")  # fmt: skip
    rp.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 (default 10; quick 2)")
    rp.add_argument("--quick", action="store_true", help="test-sized: 2 seeds, L = 10, 40, 80")
    rp.add_argument("--workers", type=int, default=2, help="parallel runs (default 2)")
    add_threads(rp, SWEEP_THREADS_HELP)
    where = rp.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run the sweeps on a dask.distributed scheduler")  # fmt: skip
    where.add_argument("--local-cluster", action="store_true",
                       help="run the sweeps on a dask LocalCluster started in process")  # fmt: skip
    rp.add_argument("--force", action="store_true", help=SWEEP_FORCE_HELP)


def main(argv: list[str] | None = None) -> int:
    """Entry point of `cosim` and `python -m cosim`."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING,
        format="cosim: %(levelname)s: %(message)s",
    )
    previous = _install_sigterm()
    try:
        from cosim.app.commands import COMMANDS  # the heavy imports start here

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
    except BrokenPipeError:  # `cosim keys | head`: the reader has had enough, no error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush is quiet
        return EXIT_OK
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
        return signal.signal(signal.SIGTERM, raise_terminated)
    except ValueError:  # not the main thread (e.g. called from a test worker)
        return None
