"""The flags several entry points share (`cosim` and `python -m cosim.sweep`), defined once."""

from __future__ import annotations

import argparse

from cosim.app.modes import DEFAULT_MODE, MODES

OVERRIDES_HELP = "override a scenario key (value in TOML syntax); repeatable"


def add_overrides(parser: argparse.ArgumentParser, help_text: str = OVERRIDES_HELP) -> None:
    """The repeatable `--set KEY=VALUE` of every command that loads a scenario."""
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help=help_text)  # fmt: skip


def add_mode(parser: argparse.ArgumentParser) -> None:
    """`--mode`, the co-simulation by default, as every entry point has it."""
    parser.add_argument(
        "--mode", choices=sorted(MODES), default=DEFAULT_MODE,
        help="cosim: MAVLink vehicles, radio and controllers on one simpy clock (default); "
        "kernel: the paper's bare synchronous loop",
    )  # fmt: skip


THREADS_HELP = (
    "threads for one run's compiled loops (default: every CPU this process may use; "
    "1: serial); outputs are the same bytes for any N"
)


SWEEP_THREADS_HELP = (
    "threads per run (default: the CPUs divided among the workers, at least 1; "
    "workers × threads above the CPUs is refused without --force)"
)


def add_threads(parser: argparse.ArgumentParser, help_text: str = THREADS_HELP) -> None:
    """`--threads N` of every command that runs the simulation."""
    parser.add_argument("--threads", type=_whole, default=None, metavar="N", help=help_text)


def _whole(text: str) -> int:
    """A --threads value: a whole number (its range is checked with the machine's)."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: not a whole number") from None


def apply_threads(n: int | None, flag: str = "--threads") -> int:
    """Set the run's thread count (`cosim.core.threads.set_threads`); a bad value is a
    `ScenarioError` naming the flag. The count in force."""
    from cosim.core.errors import ScenarioError
    from cosim.core.threads import set_threads

    try:
        return set_threads(n)
    except ValueError as exc:
        raise ScenarioError(f"{flag} {str(exc).removeprefix('threads ')}") from None
